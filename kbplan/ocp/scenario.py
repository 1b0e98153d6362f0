"""Scenario files: loading, and validation that lists every problem at once.

A scenario describes one planning problem (docs/scenario.md). Validation runs in
three stages, all before anything expensive: YAML syntax (safe loader only: a tag that would
construct a Python object is an error), the schema (types, ranges, unknown keys; pydantic), and
the meaning (bounds ordered, horizon a multiple of dt, start and goal reachable and outside every
obstacle). Each problem names the field path, the bad value and what is allowed.

The schema's models are in ``kbplan.ocp.schema``, the YAML text and ``--set`` field paths in
``kbplan.ocp.yamltext``, the start and goal poses in ``kbplan.ocp.poses``; this module
re-exports their public names, so ``from kbplan.ocp.scenario import Scenario`` keeps working.
"""

from __future__ import annotations

import difflib
import types
import typing
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ValidationError

from kbplan.crane.params import CraneParams, preset_data, preset_names
from kbplan.errors import KbplanError, ScenarioError
from kbplan.ocp.poses import (
    check_poses,
    crane_model,
    goal_slew,
    pose_state,
    start_slew,
    task_states,
)
from kbplan.ocp.profiles import apply_profile, deep_merge, profile_note, take_auto_horizon
from kbplan.ocp.schema import (
    PART_NAMES,
    SLEW_WORDS,
    Barrier,
    Baumgarte,
    Bounds,
    Box,
    CraneRef,
    Cylinder,
    DDPSettings,
    Ground,
    HalfSpace,
    IpoptSettings,
    Joints,
    Margins,
    Obstacles,
    PartName,
    Pose,
    Robust,
    Scenario,
    Solver,
    Sphere,
    Task,
    VerifyCase,
    Waypoint,
    Weights,
)
from kbplan.ocp.schema.base import short_repr
from kbplan.ocp.yamltext import (
    MAX_FILE_BYTES,
    MAX_YAML_NODES,
    apply_overrides,
    get_field,
    in_mapping,
    parse_field_path,
    parse_yaml,
    read_yaml,
)


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (Optional, Annotated, list, union), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is None:
        return None
    args = typing.get_args(annotation)
    if origin is Annotated:
        args = args[:1]
    elif origin not in (list, tuple, typing.Union, types.UnionType):
        return None
    for a in args:
        m = _model_of(a)
        if m is not None:
            return m
    return None


def _valid_keys(root: type[BaseModel] | None, loc: tuple) -> list[str]:
    """The keys allowed in the mapping at ``loc`` (a pydantic error location) under ``root``."""
    model = root
    for part in loc:
        if model is None:
            return []
        if isinstance(part, int):
            continue  # an item of a list: the same model
        f = model.model_fields.get(str(part))
        if f is None:
            return []
        model = _model_of(f.annotation)
    return list(model.model_fields) if model is not None else []


def format_path(loc: tuple) -> str:
    """A field path written one way: ``obstacles.spheres[2].radius``."""
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _sphere_name(data: Any, loc: tuple) -> str | None:
    """The name the file gives the sphere an error location points into, if any."""
    if len(loc) >= 3 and loc[:2] == ("obstacles", "spheres") and isinstance(loc[2], int):
        try:
            name = data["obstacles"]["spheres"][loc[2]].get("name")
        except (KeyError, IndexError, TypeError, AttributeError):
            return None
        return name if isinstance(name, str) and name else None
    return None


def _pydantic_problems(err: ValidationError, prefix: str = "",
                       root: type[BaseModel] | None = None, data: Any = None) -> list[str]:
    out = []
    for e in err.errors():
        loc = e["loc"]
        # drop the tags pydantic adds for the members of a union (weights.Q.constrained-float)
        keep_last = e["type"] == "extra_forbidden"  # an unknown key is the user's own text
        loc = tuple(p for i, p in enumerate(loc) if not (
            isinstance(p, str) and ("[" in p or p.startswith(("constrained-", "function-")))
            and not (keep_last and i == len(loc) - 1)))
        got = f" (got {short_repr(e.get('input'))})"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            valid = _valid_keys(root, loc[:-1])
            close = difflib.get_close_matches(str(loc[-1]), valid, n=1, cutoff=0.6)
            msg = "unknown key" + (f" (did you mean '{close[0]}'?)" if close else "")
            msg += ("; allowed here: " + ", ".join(valid)) if valid else \
                " (check the spelling; see docs/scenario.md)"
        elif e["type"] == "missing" and loc and isinstance(loc[-1], int):
            # a tuple with too few values: pydantic reports each absent position
            loc, msg = loc[:-1], "too few values"
        elif e["type"] == "missing":
            msg, got = "required field is missing", ""
        path = format_path(loc)
        path = f"{prefix}{path}" if path else prefix.rstrip(".") or "(top level)"
        sphere = _sphere_name(data, loc)
        if sphere:
            path += f" ({sphere})"
        line = f"{path}: {msg}{got}"
        if line not in out:
            out.append(line)
    return out


def _resolve_crane(ref: CraneRef, base_dir: Path, problems: list[str]) -> CraneParams | None:
    if ref.preset is not None:
        if ref.preset not in preset_names():
            problems.append(f"crane.preset: unknown preset {ref.preset!r}; allowed: "
                            f"{', '.join(preset_names())}")
            return None
        data = preset_data(ref.preset)
        where = "crane.overrides."
    else:
        p = Path(ref.path)  # type: ignore[arg-type]
        p = p if p.is_absolute() else base_dir / p
        try:
            data = read_yaml(p)
        except ScenarioError as err:
            problems.extend(f"crane.path ({p}): {x}" for x in err.problems)
            return None
        except KbplanError as err:
            problems.append(f"crane.path: {err}")
            return None
        if not isinstance(data, dict):
            problems.append(f"crane.path ({p}): the file must hold a mapping")
            return None
        where = f"crane file {p}: "  # a key the overrides do not set is the file's own
    data = deep_merge(data, ref.overrides)
    try:
        crane = CraneParams.model_validate(data)
    except ValidationError as err:
        for line in _pydantic_problems(err, prefix="\0", root=CraneParams):
            key = line[1:].split(":", 1)[0].split(" ")[0]
            given = in_mapping(ref.overrides, key)
            problems.append(("crane.overrides." if given else where) + line[1:])
        return None
    problems.extend(crane_geometry_problems(crane))
    return crane


def crane_geometry_problems(c: CraneParams) -> list[str]:
    """Consistency of a crane's geometry that types and ranges alone cannot check."""
    out = []
    for cyl_name in ("inner_cylinder", "outer_cylinder"):
        cyl = getattr(c, cyl_name)
        if cyl.barrel_com > cyl.length_closed:
            out.append(f"crane.{cyl_name}.barrel_com: {cyl.barrel_com} m lies beyond the closed "
                       f"pin-to-pin length {cyl.length_closed} m")
    lim = c.limits.slew_range_deg
    if lim is not None and not lim[0] < lim[1]:
        out.append(f"crane.limits.slew_range_deg: the lower end {lim[0]:g} deg must be below the "
                   f"upper end {lim[1]:g} deg")
    if c.column.pivot[1] <= 0:
        out.append(f"crane.column.pivot: the pivot height {c.column.pivot[1]} m must be above "
                   "the base (> 0)")
    return out


def _check_semantics(sc: Scenario, problems: list[str]) -> None:
    t = sc.task
    n = t.horizon / t.dt
    if not n <= 5000.5:  # also an overflow to inf (a tiny dt)
        problems.append(f"task.horizon: {t.horizon} s / task.dt = {t.dt} s gives {n:.4g} "
                        "steps, more than the 5000 allowed")
    elif abs(n - round(n)) > 1e-9 * max(1.0, n):
        problems.append(f"task.horizon: {t.horizon} s is not a whole multiple of task.dt = "
                        f"{t.dt} s ({n:.4g} steps)")
    elif round(n) < 2:
        problems.append(f"task.horizon: {t.horizon} s gives {round(n)} step(s); at least 2 needed")
    b = sc.bounds
    for name in ("d4", "d6", "d8"):
        lo, hi = getattr(b, name)
        if lo >= hi:
            problems.append(f"bounds.{name}: lower {lo} must be below upper {hi}")
    for j in range(4):
        if b.u_min[j] >= b.u_max[j]:
            problems.append(f"bounds.u_min[{j}]: {b.u_min[j]} must be below bounds.u_max[{j}] = "
                            f"{b.u_max[j]}")
    for j in range(4):
        if b.u_min[j] > 0 or b.u_max[j] < 0:
            problems.append(f"bounds.u_min/u_max[{j}]: the range [{b.u_min[j]}, {b.u_max[j]}] "
                            "must contain 0")
    if sc.margins.sway_deg >= b.phi_max_deg:
        problems.append(f"margins.sway_deg: {sc.margins.sway_deg} deg must be below "
                        f"bounds.phi_max_deg = {b.phi_max_deg} deg (the planner keeps the sway "
                        "within their difference)")
    if b.u_rate_max is not None and t.hold != "foh":
        problems.append("bounds.u_rate_max: a rate bound needs task.hold: foh (the forces as "
                        f"states); got task.hold: {t.hold}")
    if t.coordinates == "reduced" and t.hold != "foh":
        problems.append("task.coordinates: reduced needs task.hold: foh (the planner's "
                        f"augmented state (x_r, u)); got task.hold: {t.hold}")
    R_rate = sc.weights.R_rate
    if (np.any(np.asarray(R_rate) > 0)) and t.hold != "foh":
        problems.append("weights.R_rate: a rate weight needs task.hold: foh")
    for wname in ("Q", "Qf", "R", "R_rate"):
        w = getattr(sc.weights, wname)
        size = 4 if wname in ("R", "R_rate") else 20
        if isinstance(w, list) and len(w) != size:
            problems.append(f"weights.{wname}: a list must have {size} entries (got {len(w)})")
    if sc.barrier.omega_min > sc.barrier.omega:
        problems.append(f"barrier.omega_min: {sc.barrier.omega_min} must not exceed barrier.omega "
                        f"= {sc.barrier.omega}")
    s = sc.solver.ddp
    if not s.reg_min <= s.reg_max:
        problems.append(f"solver.ddp.reg_min: {s.reg_min} must not exceed reg_max = {s.reg_max}")
    _check_verify_cases(sc, problems)


def plant_steps(dt_plan: float, dt: float, delay_s: float) -> tuple[int | None, int | None]:
    """(plant steps per planning step, plant steps of the delay) of an execution at RK4 step
    ``dt``: None where ``dt`` does not divide ``dt_plan``, or the delay is not a whole number
    of steps (the rules of ``kbplan.sim.execute.simulate``, one definition with the loader's
    check of the verify cases)."""
    n = round(dt_plan / dt)
    nd = round(delay_s / dt)
    return (n if n >= 1 and abs(n * dt - dt_plan) <= 1e-9 * dt_plan else None,
            nd if abs(nd * dt - delay_s) <= 1e-9 else None)


def _check_verify_cases(sc: Scenario, problems: list[str]) -> None:
    """Each verify case's plant step divides the plan's dt and its delay is a whole number of
    plant steps (the rules kbplan.sim.execute.simulate applies, with its tolerances: here they
    are found before the solve, not after it), and explicit names are unique (each names the
    case's group in the result file: a second case of one name would replace the first)."""
    dt_plan = sc.task.dt
    seen: dict[str, int] = {}
    for i, c in enumerate(sc.verify):
        n, nd = plant_steps(dt_plan, c.dt, c.delay_s)
        if n is None:
            problems.append(f"verify[{i}].dt: {c.dt} s must divide task.dt = {dt_plan} s "
                            f"(a whole number of plant steps per planning step)")
        if nd is None:
            problems.append(f"verify[{i}].delay_s: {c.delay_s} s must be a whole multiple of "
                            f"the case's dt = {c.dt} s")
        if c.name is not None:
            if c.name in seen:
                problems.append(f"verify[{i}].name: {c.name!r} is already the name of "
                                f"verify[{seen[c.name]}]; each case needs its own name")
            seen.setdefault(c.name, i)


def scenario_from_data(data: Any, source: str, base_dir: Path | None = None) -> Scenario:
    """Validate a raw mapping into a Scenario, or raise ScenarioError listing every problem."""
    if data is None:
        raise ScenarioError(source, ["(top level): the file is empty; a scenario is a mapping "
                                     "of fields (name, task, ...)"])
    if not isinstance(data, dict):
        raise ScenarioError(source, [f"(top level): the file must hold a mapping of fields "
                                     f"(got {type(data).__name__})"])
    crane_raw = data.get("crane")
    inline = None
    if isinstance(crane_raw, dict) and "inline" in crane_raw:
        # a resolved scenario (as stored in a result file) carries its crane inline
        inline = crane_raw["inline"]
        data = {**data, "crane": {"preset": "default"}}
        # written out in full: nothing to lay under it (a file older than profiles: paper)
        data.setdefault("profile", "paper")
    given = data
    data, problems = apply_profile(data)
    if problems:
        raise ScenarioError(source, problems)
    data, auto_horizon = take_auto_horizon(data)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(source, _pydantic_problems(err, root=Scenario, data=data)) from None
    if inline is not None:
        try:
            crane = CraneParams.model_validate(inline)
        except ValidationError as err:
            raise ScenarioError(source, _pydantic_problems(err, "crane.inline.",
                                                           root=CraneParams)) from None
    else:
        crane = _resolve_crane(sc.crane, base_dir or Path("."), problems)
    sc._crane = crane
    sc._source = source
    sc._horizon_auto = auto_horizon
    _check_semantics(sc, problems)
    if crane is not None and not problems:
        check_poses(sc, problems)
    if problems:
        raise ScenarioError(source, [profile_note(p, given, sc.profile) for p in problems])
    return sc


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load and fully validate a scenario file; ``overrides`` are ``key.path=value`` strings.

    A kbplan result file (``.h5``) stands for the scenario it was planned from (its
    ``scenario_yaml``, the crane written out in full), so a result can be rerun from itself.
    A path that does not exist may name a shipped scenario (``paper_static_obstacles``, or its
    path in the repository, ``scenarios/paper_static_obstacles.yaml``), as on the command line.
    """
    from kbplan.shipped import resolve_scenario

    path = resolve_scenario(path)
    data = _scenario_of_result(path) if path.suffix in (".h5", ".hdf5") else read_yaml(path)
    if overrides:
        if not isinstance(data, dict):
            raise ScenarioError(str(path), ["(top level): the file must hold a mapping"])
        data = apply_overrides(data, overrides)
    return scenario_from_data(data, str(path), path.parent)


def _scenario_of_result(path: Path) -> Any:
    import h5py  # lazy: only for result files

    from kbplan.formats import FORMAT

    if not path.is_file():
        raise KbplanError(f"{path}: no such file")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise KbplanError(f"{path}: not a kbplan result file")
            text = f.attrs.get("scenario_yaml")
            if text is None:
                raise KbplanError(f"{path}: a kbplan result file without its scenario (no "
                                  "'scenario_yaml' attribute): nothing to rerun")
            text = text.decode() if isinstance(text, bytes) else str(text)
    except OSError:
        raise KbplanError(f"{path}: not an HDF5 file") from None
    return parse_yaml(text, f"{path} (scenario_yaml)")


def loads_scenario(text: str, source: str = "<text>") -> Scenario:
    """Validate a scenario from YAML text (e.g. the ``scenario_yaml`` of a result file)."""
    return scenario_from_data(parse_yaml(text, source), source)


__all__ = ["MAX_FILE_BYTES", "MAX_YAML_NODES", "PART_NAMES", "SLEW_WORDS", "Barrier",
           "Baumgarte", "Bounds", "Box", "CraneRef", "Cylinder", "DDPSettings", "Ground",
           "HalfSpace", "IpoptSettings", "Joints", "Margins", "Obstacles", "PartName", "Pose",
           "Robust", "Scenario", "Solver", "Sphere", "Task", "VerifyCase", "Waypoint",
           "Weights", "apply_overrides", "crane_geometry_problems", "crane_model",
           "format_path", "get_field", "goal_slew", "load_scenario", "loads_scenario",
           "parse_field_path", "parse_yaml", "plant_steps", "pose_state", "read_yaml",
           "scenario_from_data", "start_slew", "task_states"]
