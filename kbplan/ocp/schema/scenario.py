"""The whole scenario: every block, the resolved crane, its YAML text."""

from __future__ import annotations

from typing import Annotated, Literal

import yaml
from pydantic import Field

from kbplan.crane.params import CraneParams
from kbplan.ocp.profiles import DEFAULT_PROFILE, Uncertainty
from kbplan.ocp.schema.base import Strict
from kbplan.ocp.schema.obstacles import Obstacles
from kbplan.ocp.schema.settings import (
    Barrier,
    Baumgarte,
    Bounds,
    Margins,
    Robust,
    Solver,
    VerifyCase,
    Weights,
)
from kbplan.ocp.schema.task import CraneRef, Task
from kbplan.ocp.yamltext import DUMPER


class Scenario(Strict):
    # starts with a letter or digit: the name becomes a folder (results/<name>/), never ".."
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,79}$")]
    description: str = ""
    profile: Literal["executable", "paper"] = Field(
        DEFAULT_PROFILE, description="the settings laid under this file's (kbplan/ocp/"
        "profiles.py): executable (RK4, first-order hold, margins, verify cases for the "
        "uncertainty; the default) or paper (the paper's Sec. 4 settings, the schema's "
        "defaults); the file's own fields win")
    uncertainty: Uncertainty | None = Field(
        None, description="what the plan is verified against (payload mass and cable length "
        "ranges, a control delay): writes the verify cases unless the file lists its own")
    crane: CraneRef = Field(default_factory=lambda: CraneRef(preset="default"))
    task: Task
    obstacles: Obstacles = Field(default_factory=Obstacles)
    bounds: Bounds = Field(default_factory=Bounds)
    margins: Margins = Field(default_factory=Margins)
    weights: Weights = Field(default_factory=Weights)
    baumgarte: Baumgarte = Field(default_factory=Baumgarte)
    barrier: Barrier = Field(default_factory=Barrier)
    solver: Solver = Field(default_factory=Solver)
    robust: Robust = Field(default_factory=Robust)
    verify: list[VerifyCase] = Field(
        default_factory=list, description="execution cases on the continuous crane; 'solved' "
        "then needs the plan and every case to keep every hard constraint")

    # filled by load_scenario: the resolved crane and where the file came from
    _crane: CraneParams | None = None
    _source: str = "<scenario>"
    _horizon_auto: bool = False  # task.horizon: auto (kbplan solve searches it)

    @property
    def crane_params(self) -> CraneParams:
        assert self._crane is not None, "scenario not loaded through load_scenario"
        return self._crane

    @property
    def source(self) -> str:
        return self._source

    def to_yaml(self) -> str:
        """The fully resolved scenario (the crane written out in full) as YAML text."""
        data = self.model_dump(mode="json")
        data["crane"] = {"inline": self.crane_params.model_dump(mode="json")}
        return yaml.dump(data, Dumper=DUMPER, sort_keys=False)
