"""Crane parameters: a pydantic schema, the shipped presets, and the flat vector the model takes.

The CasADi model takes the crane as a parameter vector ``p`` (``CraneParams.vector()``), so one
compiled model serves every crane of this topology.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from pydantic_core import PydanticCustomError


def _not_bool(value: object) -> object:
    """A number field refuses true / false: pydantic's lax mode read them as 1 and 0, so
    ``horizon: yes`` planned 1 s and ``max_iter: true`` one iteration without a word. Numeric
    strings stay accepted (PyYAML reads ``1.0e6``, without the exponent's sign, as a string)."""
    if isinstance(value, bool):
        raise PydanticCustomError("bool_not_number", "Input should be a number, not a boolean")
    return value


NOT_BOOL = BeforeValidator(_not_bool)


def Number(**bounds: float) -> Any:  # noqa: N802  (a type, as pydantic's constr)
    """The field type of a finite real number, not a boolean, within ``bounds`` (pydantic's
    ge, gt, le, lt)."""
    return Annotated[float, Field(allow_inf_nan=False, **bounds), NOT_BOOL]


def Count(**bounds: int) -> Any:  # noqa: N802
    """The field type of an integer, not a boolean, within ``bounds`` (ge, le)."""
    return Annotated[int, Field(**bounds), NOT_BOOL]


Pos = Number(gt=0)
NonNeg = Number(ge=0)
Real = Number()
Vec2 = tuple[Real, Real]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Column(_Strict):
    pivot: Vec2 = Field(description="inner boom pivot A (r, z) on the column, m")
    mass: Pos
    slew_inertia: Pos = Field(description="column inertia about the vertical axis, kg m^2")
    com_height: NonNeg


class InnerBoom(_Strict):
    length: Pos
    mass: Pos
    com: Vec2
    inertia: Pos


class OuterBoom(_Strict):
    length: Pos
    mass: Pos
    com: Vec2
    inertia: Pos


class Extension(_Strict):
    length: Pos
    mass: Pos
    inertia: Pos


class Cylinder(_Strict):
    base_pin: Vec2
    rod_pin: Vec2
    length_closed: Pos
    barrel_mass: Pos
    barrel_com: NonNeg
    barrel_inertia: Pos
    rod_mass: Pos
    rod_com: NonNeg
    rod_inertia: Pos


class Payload(_Strict):
    mass: Pos
    cable_length: Pos
    radius: NonNeg = 0.0


class Collision(_Strict):
    """Collision radii of the crane's parts, m: each part is a capsule (the segment between two
    crane points, ``kbplan.crane.collision.PARTS``, swept by this radius); the payload is a
    ball of ``payload.radius``. The defaults are the default crane's (see its preset)."""

    column: NonNeg = 0.30
    inner_boom: NonNeg = 0.20
    outer_boom: NonNeg = 0.15
    inner_cylinder: NonNeg = 0.10
    outer_cylinder: NonNeg = 0.08
    cable: NonNeg = 0.02


class CraneLimits(_Strict):
    """Ranges of the crane itself that no scenario may leave."""

    slew_range_deg: tuple[Real, Real] | None = Field(
        None, description="the slew angle theta1's range, deg, e.g. [-360, 360] (a slewing "
        "ring with stops or a hose drum); none: the column turns without end")


class CraneParams(_Strict):
    """Geometry, masses and inertias of a knuckle boom crane (SI units)."""

    name: str = "custom"
    gravity: Pos = 9.81
    column: Column
    inner_boom: InnerBoom
    outer_boom: OuterBoom
    extension: Extension
    inner_cylinder: Cylinder
    outer_cylinder: Cylinder
    payload: Payload
    collision: Collision = Collision()
    limits: CraneLimits = CraneLimits()

    def vector(self) -> np.ndarray:
        """The flat parameter vector, in the order of ``PARAM_NAMES``."""
        return np.array([_get(self, n) for n in PARAM_NAMES], dtype=float)


def _get(obj: object, dotted: str) -> float:
    name, _, idx = dotted.partition("#")
    for part in name.split("."):
        obj = getattr(obj, part)
    return float(obj[int(idx)]) if idx else float(obj)  # type: ignore[index]


PARAM_NAMES: tuple[str, ...] = (
    "gravity",
    "column.pivot#0", "column.pivot#1", "column.mass", "column.slew_inertia", "column.com_height",
    "inner_boom.length", "inner_boom.mass", "inner_boom.com#0", "inner_boom.com#1",
    "inner_boom.inertia",
    "outer_boom.length", "outer_boom.mass", "outer_boom.com#0", "outer_boom.com#1",
    "outer_boom.inertia",
    "extension.length", "extension.mass", "extension.inertia",
    *(
        f"{c}.{f}"
        for c in ("inner_cylinder", "outer_cylinder")
        for f in (
            "base_pin#0", "base_pin#1", "rod_pin#0", "rod_pin#1", "length_closed",
            "barrel_mass", "barrel_com", "barrel_inertia", "rod_mass", "rod_com", "rod_inertia",
        )
    ),
    "payload.mass", "payload.cable_length",
)
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}


def preset_names() -> list[str]:
    """Names of the shipped crane presets."""
    files = (resources.files("kbplan.crane") / "presets").iterdir()
    return sorted(Path(str(f)).stem for f in files if str(f).endswith(".yaml"))


def preset_data(name: str) -> dict:
    """The raw mapping of a shipped preset."""
    text = (resources.files("kbplan.crane") / "presets" / f"{name}.yaml").read_text()
    return yaml.safe_load(text)


def default_crane() -> CraneParams:
    return CraneParams.model_validate(preset_data("default"))


@dataclass(frozen=True)
class JointLimits:
    """Stroke bounds the inverse kinematics must respect, m (the scenario defaults
    ``bounds`` to these)."""

    d4: tuple[float, float] = (0.0, 5.0)
    d6: tuple[float, float] = (0.0, 2.0)
    d8: tuple[float, float] = (0.0, 1.6)
