"""Sweep files: the schema, and their expansion into validated cases.

A sweep names a base scenario and the fields it varies, either as a grid (a list of values per
field; every combination) or as a seeded random sample (a range per field and a count)::

    name: goal_grid
    base: ../paper_static_obstacles.yaml        # relative to the sweep file
    backends: [ddp]                             # each case runs with each backend
    set: [solver.ddp.max_iter=500]              # fixed overrides of every case (optional)
    grid:
      task.goal.payload[0]: {linspace: [-6.0, -3.0, 10]}
      task.goal.payload[1]: [7.0, 7.5, 8.0]
    # or:
    sample:
      count: 50
      seed: 1
      fields:
        crane.overrides.payload.mass: [800.0, 1200.0]          # uniform in the range
        obstacles.spheres[0].center[0]: {offset: [-0.3, 0.3]}  # added to the base value
        bounds.phi_max_deg: {scale: [0.9, 1.1]}                # times the base value
    invalid: error                              # or record: a case the loader refuses is a row

A case is the base scenario with the varied values applied by the same mechanism as
``kbplan solve --set`` (:func:`kbplan.ocp.scenario.apply_overrides`), each value written as
JSON (exact for floats), so every case can be rerun alone with ``kbplan solve BASE --set ...``.
Every case is validated by the scenario loader before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from kbplan.errors import KbplanError, ScenarioError
from kbplan.ocp.scenario import (
    Scenario,
    _pydantic_problems,
    apply_overrides,
    get_field,
    parse_field_path,
    read_yaml,
    scenario_from_data,
)
from kbplan.solvers import parse_backend

MAX_CASES = 100_000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Linspace(_Strict):
    linspace: tuple[float, float, Annotated[int, Field(ge=1, le=10_000)]] = Field(
        description="[first, last, count]: evenly spaced values")


class Offset(_Strict):
    offset: tuple[float, float] = Field(description="uniform in [lo, hi], added to the base value")


class Scale(_Strict):
    scale: tuple[float, float] = Field(description="uniform in [lo, hi], times the base value")


class Sample(_Strict):
    count: Annotated[int, Field(ge=1, le=MAX_CASES)]
    seed: int = Field(0, description="the same seed gives the same cases")
    fields: dict[str, tuple[float, float] | Offset | Scale] = Field(min_length=1)


class SweepFile(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,79}$")]
    description: str = ""
    base: str = Field(description="the base scenario, relative to the sweep file")
    backends: list[str] = Field(default_factory=lambda: ["ddp"], min_length=1)
    set: list[str] = Field(default_factory=list, description="overrides of every case")
    grid: dict[str, list[Any] | Linspace] | None = None
    sample: Sample | None = None
    invalid: str = Field("error", pattern="^(error|record)$",
                         description="error: any invalid case stops the sweep before it "
                         "starts; record: it becomes a row with the loader's message")

    @model_validator(mode="after")
    def _one_kind(self) -> SweepFile:
        if (self.grid is None) == (self.sample is None):
            raise ValueError("give exactly one of 'grid' or 'sample'")
        return self


@dataclass
class Case:
    """One expanded case: its varied values, the overrides that make it, and its scenario."""

    index: int
    values: dict[str, Any]  # varied field -> value
    overrides: list[str]  # key=value, as kbplan solve --set takes them (fixed ones first)
    scenario_yaml: str = ""  # the fully resolved scenario ("" when invalid)
    hash: str = ""  # of scenario_yaml (of the overrides when invalid)
    error: str = ""  # the loader's message when the case is invalid


@dataclass
class Sweep:
    name: str
    source: Path
    base: Path
    backends: list[str]
    fields: list[str]  # the varied fields, in order
    cases: list[Case]
    description: str = ""
    invalid: list[Case] = field(default_factory=list)

    @property
    def valid(self) -> list[Case]:
        return [c for c in self.cases if not c.error]


def scenario_hash(scenario_yaml: str) -> str:
    """Identity of a case's problem: SHA-256 of the resolved scenario text (first 16 hex)."""
    return hashlib.sha256(scenario_yaml.encode()).hexdigest()[:16]


def _override(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"


def _grid_values(spec: list[Any] | Linspace) -> list[Any]:
    if isinstance(spec, Linspace):
        a, b, n = spec.linspace
        return [float(v) for v in np.linspace(a, b, n)] if n > 1 else [float(a)]
    return list(spec)


def _base_value(key: str, raw: dict, base: Scenario) -> float:
    """The base scenario's value of a field: as given in the file, else the resolved default
    (``crane.overrides.*`` from the resolved crane)."""
    for src, k in ((raw, key), (base.model_dump(mode="json"), key)):
        try:
            return get_field(src, k)
        except KeyError:
            pass
    if key.startswith("crane.overrides."):
        try:
            return get_field(base.crane_params.model_dump(mode="json"),
                             key[len("crane.overrides."):])
        except KeyError:
            pass
    raise KeyError(key)


def _expand(spec: SweepFile, raw: dict, base: Scenario, source: str) -> list[dict[str, Any]]:
    problems: list[str] = []
    if spec.grid is not None:
        fields = list(spec.grid)
        axes = [_grid_values(v) for v in spec.grid.values()]
        for f, ax in zip(fields, axes, strict=True):
            if not ax:
                problems.append(f"grid.{f}: an empty list of values")
        n = math.prod(len(a) for a in axes)
        if n > MAX_CASES:
            problems.append(f"grid: {n} cases, more than the {MAX_CASES} allowed")
        if problems:
            raise ScenarioError(source, problems)
        return [dict(zip(fields, combo, strict=True)) for combo in itertools.product(*axes)]
    s = spec.sample
    assert s is not None
    rng = np.random.default_rng(s.seed)
    draws: dict[str, np.ndarray] = {}
    for key, r in s.fields.items():
        lo, hi = r if isinstance(r, tuple) else (r.offset if isinstance(r, Offset) else r.scale)
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            problems.append(f"sample.fields.{key}: range [{lo}, {hi}] must be finite with "
                            "lower <= upper")
            continue
        u = rng.uniform(lo, hi, s.count)
        if not isinstance(r, tuple):
            try:
                b = _base_value(key, raw, base)
            except KeyError:
                problems.append(f"sample.fields.{key}: the base scenario has no value here to "
                                f"{'offset' if isinstance(r, Offset) else 'scale'}")
                continue
            if not isinstance(b, int | float) or isinstance(b, bool):
                problems.append(f"sample.fields.{key}: the base value {b!r} is not a number")
                continue
            u = b + u if isinstance(r, Offset) else b * u
        draws[key] = u
    if problems:
        raise ScenarioError(source, problems)
    return [{k: float(v[i]) for k, v in draws.items()} for i in range(s.count)]


def _read_spec(path: Path) -> SweepFile:
    """The sweep file's fields, validated (ScenarioError with every problem)."""
    data = read_yaml(path)
    source = str(path)
    if not isinstance(data, dict):
        raise ScenarioError(source, ["(top level): a sweep file is a mapping (name, base, "
                                     "grid or sample, ...)"])
    try:
        return SweepFile.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(source, _pydantic_problems(err)) from None


def _spec_problems(spec: SweepFile, varied: list[str]) -> list[str]:
    """Unknown backends and keys that are no field path (varied ones and ``set``'s)."""
    problems = []
    for b in spec.backends:
        try:
            parse_backend(b)
        except KbplanError as err:
            problems.append(f"backends: {err}")
    for key in [*varied, *(s.partition("=")[0] for s in spec.set)]:
        if parse_field_path(key) is None:
            problems.append(f"{key!r}: not a field path (names joined by '.', list entries as "
                            "name[0])")
    return problems


def _cases(spec: SweepFile, combos: list[dict], fixed: dict, source: str,
           folder: Path) -> tuple[list[Case], list[str]]:
    """One case per combination of varied values, each validated by the scenario loader;
    returns the cases and the problems of the invalid ones."""
    cases = []
    bad: list[str] = []
    for i, values in enumerate(combos):
        ovr = [_override(k, v) for k, v in values.items()]
        case = Case(i, values, [*spec.set, *ovr])
        try:
            sc = scenario_from_data(apply_overrides(fixed, ovr, source="sweep"), source, folder)
        except ScenarioError as err:
            case.error = "; ".join(err.problems)
            case.hash = scenario_hash("\n".join(case.overrides))
            bad.extend(f"case {i} ({', '.join(ovr)}): {p}" for p in err.problems)
        else:
            case.scenario_yaml = sc.to_yaml()
            case.hash = scenario_hash(case.scenario_yaml)
        cases.append(case)
    return cases, bad


def load_sweep(path: str | Path, sets: list[str] | None = None) -> Sweep:
    """Read a sweep file, expand its cases and validate every one with the scenario loader.

    Raises ScenarioError listing every problem (the sweep file's fields, then each invalid
    case with its varied values and the loader's field path and value), unless the file says
    ``invalid: record``: then invalid cases are kept, with their message, as ``Sweep.invalid``.
    ``sets`` (``key.path=value``, the command line's ``--set``) apply to every case after the
    file's own ``set``.
    """
    from kbplan.shipped import resolve_sweep

    path = resolve_sweep(path)  # a shipped sweep by name, or by its path in the repository
    source = str(path)
    spec = _read_spec(path)
    varied = list(spec.grid or {}) or list(spec.sample.fields if spec.sample else {})
    spec.set = [*spec.set, *(sets or [])]  # the command line's --set after the file's own
    problems = _spec_problems(spec, varied)
    base_path = Path(spec.base)
    base_path = base_path if base_path.is_absolute() else path.parent / base_path
    if problems:
        raise ScenarioError(source, problems)
    raw = read_yaml(base_path)
    if not isinstance(raw, dict):
        raise ScenarioError(str(base_path), ["(top level): the file must hold a mapping"])
    fixed = apply_overrides(raw, spec.set, source=f"{source}: set")
    base_sc = scenario_from_data(fixed, f"{base_path} (with the sweep's set)", base_path.parent)
    combos = _expand(spec, fixed, base_sc, source)
    cases, bad = _cases(spec, combos, fixed, source, base_path.parent)
    if bad and spec.invalid == "error":
        more = len(bad) - 50
        raise ScenarioError(source, bad[:50] + ([f"... and {more} more"] if more > 0 else []))
    return Sweep(spec.name, path, base_path, [b.strip().lower() for b in spec.backends], varied,
                 cases, spec.description, [c for c in cases if c.error])
