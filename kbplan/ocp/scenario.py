"""Scenario files: schema, loading, and validation that lists every problem at once.

A scenario describes one planning problem (docs/scenario.md). Validation runs in
three stages, all before anything expensive: YAML syntax (safe loader only: a tag that would
construct a Python object is an error), the schema (types, ranges, unknown keys; pydantic), and
the meaning (bounds ordered, horizon a multiple of dt, start and goal reachable and outside every
obstacle). Each problem names the field path, the bad value and what is allowed.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
import types
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from kbplan.crane.params import (
    Count,
    CraneParams,
    JointLimits,
    NonNeg,
    Number,
    Pos,
    Real,
    preset_data,
    preset_names,
)
from kbplan.errors import KbplanError, OverrideSyntaxError, ScenarioError, UnreachableError
from kbplan.ocp.profiles import (
    DEFAULT_PROFILE,
    Uncertainty,
    apply_profile,
    deep_merge,
    profile_note,
    take_auto_horizon,
)

if TYPE_CHECKING:
    from kbplan.crane.model import CraneModel

MAX_FILE_BYTES = 1_000_000
MAX_YAML_NODES = 1_000_000  # after expanding aliases: a "billion laughs" file is refused

Vec3 = tuple[Real, Real, Real]
Range = tuple[Real, Real]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CraneRef(_Strict):
    preset: str | None = Field(None, description="a shipped crane preset (kbplan/crane/presets/)")
    path: str | None = Field(None, description="a crane YAML file, relative to the scenario")
    overrides: dict[str, Any] = Field(default_factory=dict,
                                      description="partial mapping merged over the crane")

    @model_validator(mode="after")
    def _one_source(self) -> CraneRef:
        if (self.preset is None) == (self.path is None):
            raise ValueError("give exactly one of 'preset' or 'path'")
        return self


class Joints(_Strict):
    theta1_deg: Real
    theta2_deg: Real
    theta3_deg: Real
    d4: Real


BoomAngle = Number(ge=-80, le=80)  # deg


class Pose(_Strict):
    """A rest pose: a payload position (inverse kinematics) or boom joint values."""

    payload: Vec3 | None = Field(None, description="payload position in the world frame, m")
    joints: Joints | None = None
    outer_boom_angle_deg: BoomAngle | None = \
        Field(None, description="this pose's inverse-kinematics rule (with payload); default "
              "task.outer_boom_angle_deg")

    @model_validator(mode="after")
    def _one(self) -> Pose:
        if (self.payload is None) == (self.joints is None):
            raise ValueError("give exactly one of 'payload' or 'joints'")
        if self.joints is not None and self.outer_boom_angle_deg is not None:
            raise ValueError("outer_boom_angle_deg goes with 'payload' (the joints fix the "
                             "outer boom already)")
        return self


SLEW_WORDS = ("shortest", "positive", "negative")


def _slew_value(value: Any) -> Any:
    """task.slew: one of SLEW_WORDS or a finite number of degrees (not a boolean)."""
    if isinstance(value, str) and value.strip().lower() in SLEW_WORDS:
        return value.strip().lower()
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    raise ValueError("expected shortest, positive, negative, or the goal's slew angle in "
                     "degrees (a number, e.g. 200 or -160)")


Slew = Annotated[str | float, BeforeValidator(_slew_value)]


class Task(_Strict):
    start: Pose
    goal: Pose
    slew: Slew = Field(
        "shortest", description="which way the column turns to a payload goal: shortest "
        "(at most 180 deg either way), positive (counter-clockwise seen from above, theta1 "
        "increasing), negative, or the goal's slew angle theta1 in degrees (within 1 deg of "
        "the goal's bearing plus a multiple of 360), all within the crane's limits.slew_range_deg")
    horizon: Pos = Field(5.0, description="s; auto: kbplan solve plans the shortest horizon "
                         "(to dt) whose plan verifies")
    dt: Pos = Field(0.1, description="s")
    integrator: Literal["euler", "rk4"] = "euler"
    substeps: Count(ge=1, le=20) = Field(
        1, description="integrator steps per planning interval dt (1: the paper's one step)")
    hold: Literal["zoh", "foh"] = Field(
        "zoh", description="controls between samples: zoh (held, the paper's) or foh (linear "
        "from node to node; the forces become states and their rates the decisions)")
    coordinates: Literal["full", "reduced"] = Field(
        "full", description="the planner's crane state: full (q, q'), 20, on the Baumgarte "
        "ODE (the paper's), or reduced (the independent coordinates theta1, theta2, theta3, "
        "d4, phi1, phi2 and their rates, 12) on the exact constrained dynamics, the cylinder "
        "coordinates in closed form from the loop closures; ipopt then needs formulation: "
        "baumgarte")
    outer_boom_angle_deg: BoomAngle = Field(
        0.0, description="inverse-kinematics rule: the outer boom's absolute angle at rest, "
        "for start and goal unless a pose gives its own")
    goal_tolerance: Pos = Field(0.02, description="m: the largest terminal payload error of a "
                                "solved plan")
    final_sway_deg: Pos = Field(1.0, description="deg: the largest sway at the end of a solved "
                                "plan")
    goal_constraint: bool = Field(
        False, description="the goal as a constraint: the payload at the goal and the crane at "
        "rest (sway angles and independent rates zero) at the end, by an augmented Lagrangian "
        "(DDP) or as equalities (Ipopt), whatever the weights")

    @property
    def N(self) -> int:
        return int(round(self.horizon / self.dt))


PartName = Literal["column", "inner_boom", "outer_boom", "inner_cylinder", "outer_cylinder",
                   "cable", "payload"]
PART_NAMES: tuple[str, ...] = PartName.__args__  # type: ignore[attr-defined]


class Waypoint(_Strict):
    t: NonNeg = Field(description="s from the start of the motion")
    at: Vec3 = Field(description="where the obstacle's anchor (centre, point) is then, m")


class _Obstacle(_Strict):
    """Fields every obstacle has: a name, the parts it is kept from, avoided or only reported,
    and an optional motion of its anchor (constant velocity, or a piecewise-linear path)."""

    name: str | None = None
    parts: list[PartName] | None = Field(
        None, description="crane parts kept d_safe away (default: obstacles.parts)")
    avoid: bool | None = Field(None, description="false: only reported (default: "
                               "obstacles.avoid)")
    velocity: Vec3 | None = Field(None, description="m/s, from the anchor at t = 0")
    path: list[Waypoint] | None = Field(
        None, description="piecewise-linear anchor path (held before the first and after the "
        "last time)")

    @model_validator(mode="after")
    def _motion(self) -> _Obstacle:
        if self.velocity is not None and self.path is not None:
            raise ValueError("give at most one of 'velocity' or 'path'")
        if self.path is not None:
            if len(self.path) < 2:
                raise ValueError("a path needs at least 2 waypoints")
            ts = [w.t for w in self.path]
            if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
                raise ValueError(f"path times must increase (got {ts})")
        return self


class Sphere(_Obstacle):
    center: Vec3
    radius: Pos


class Box(_Obstacle):
    center: Vec3
    size: tuple[Pos, Pos, Pos] = Field(description="full side lengths (x, y, z) before the yaw, m")
    yaw_deg: Real = Field(0.0, description="rotation about the vertical axis, deg")


class Cylinder(_Obstacle):
    center: Vec3 = Field(description="a point on the vertical axis at mid-height, m")
    radius: Pos
    height: Pos


class HalfSpace(_Obstacle):
    point: Vec3 = Field(description="a point on the boundary plane, m")
    normal: Vec3 = Field(description="points out of the solid, into free space")

    @model_validator(mode="after")
    def _normal(self) -> HalfSpace:
        if math.hypot(*self.normal) < 1e-9:
            raise ValueError("normal must not be zero")
        return self


class Ground(_Strict):
    z: Real = Field(0.0, description="height of the ground plane, m")
    avoid: bool = True
    parts: list[PartName] | None = Field(
        None, description="default: every part but the column, which stands on the ground")


class Obstacles(_Strict):
    d_safe: NonNeg = Field(0.1, description="required clearance of every kept part from every "
                           "avoided obstacle, m")
    plan_margin: NonNeg = Field(
        0.005, description="m added to d_safe in the planner's rows only: the clearance may "
        "dip between the instants the planner constrains (nodes and mid-steps); the verified "
        "clearance must still be >= d_safe")
    avoid: bool = Field(True, description="default of every obstacle's avoid: false reports "
                        "the obstacles only (the paper's comparison run without obstacle terms)")
    parts: list[PartName] | None = Field(
        None, description="default parts every obstacle is kept from (default: all)")
    ground: Ground | None = Field(default_factory=Ground,
                                  description="the ground plane; null: none")
    spheres: list[Sphere] = Field(default_factory=list)
    boxes: list[Box] = Field(default_factory=list)
    cylinders: list[Cylinder] = Field(default_factory=list)
    half_spaces: list[HalfSpace] = Field(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _old_keys(cls, data: Any) -> Any:
        if isinstance(data, dict) and "cable_points" in data:
            data = dict(data)
            n = data.pop("cable_points")
            if n not in (0, None):
                raise ValueError(
                    f"obstacles.cable_points ({n!r}) was replaced by parts: the cable is a "
                    "capsule now; write 'parts: [payload, cable]' on the obstacles (or "
                    "obstacles.parts) to keep the cable clear")
        return data


_STROKES = JointLimits()


class Bounds(_Strict):
    d4: Range = _STROKES.d4
    d6: Range = _STROKES.d6
    d8: Range = _STROKES.d8
    phi_max_deg: Number(gt=0, le=60) = 10.0
    u_min: tuple[Real, Real, Real, Real] = (-1e6, -1e6, -1e6, -1e6)
    u_max: tuple[Real, Real, Real, Real] = (1e6, 1e6, 1e6, 1e6)
    u_rate_max: tuple[Pos, Pos, Pos, Pos] | Literal["valve"] | None = Field(
        None, description="bound on |du/dt| per control, N m/s and N/s (needs task.hold: "
        "foh); 'valve': the default from hydraulic valve dynamics (docs/execution.md); none: "
        "no bound")


Weight = Pos | list[NonNeg]


class Weights(_Strict):
    preset: Literal["paper", "smooth"] = Field(
        "paper", description="paper: eq. (10), a sum over the nodes; smooth: the stage terms "
        "as a time integral (times dt), effort measured from the goal's holding forces")
    Q: Weight = Field(1.0, description="stage state weight: a scalar times I, or 20 diagonal")
    Qf: Weight = 1000.0
    R: Weight = Field(1e-5, description="on controls normalized by their bounds (u / u_max)")
    R_rate: NonNeg | list[NonNeg] = Field(
        0.0, description="on control rates normalized by u_rate_max (task.hold: foh only)")
    Qf_u: NonNeg = Field(0.0, description="task.hold: foh: terminal weight on the controls "
                         "from the goal's holding forces (normalized), so the crane ends at rest")


class Margins(_Strict):
    """Planning-only tightening of the hard constraints, so the executed motion keeps them;
    every report judges against the untightened bounds."""

    clearance_m: NonNeg = Field(0.0, description="added to d_safe for planning, m")
    stroke_m: Number(ge=0, le=0.5) = Field(
        0.0, description="kept inside both ends of d4, d6 and d8 for planning, m")
    sway_deg: Number(ge=0, lt=60) = Field(
        0.0, description="subtracted from phi_max_deg for planning")
    force_fraction: Number(ge=0, lt=1) = Field(
        0.0, description="control bounds shrunk by this fraction for planning")
    rate_fraction: Number(ge=0, lt=1) = Field(
        0.0, description="u_rate_max shrunk by this fraction for planning")


class Baumgarte(_Strict):
    xi1: NonNeg = 10.0
    xi2: NonNeg = 20.0


class Barrier(_Strict):
    omega: Pos = 0.1
    delta: Number(gt=0, lt=1) = 0.01
    schedule: Literal["fixed", "paper", "shrink", "interior"] = Field(
        "fixed", description="fixed (also named paper): the paper's omega and delta throughout; "
        "shrink: both x shrink_factor per stage down to omega_min; interior: an interior-point "
        "schedule whose plan meets the KKT conditions of the hard-constrained problem: "
        "omega <- max(omega_final, shrink_factor omega) per stage (the monotone rule), delta "
        "in proportion, so the relaxed barrier tends to the exact one; stages end near the "
        "central path (center_tol)")
    shrink_factor: Number(gt=0, lt=1) = 0.2
    omega_min: Pos = Field(1e-3, description="the shrink schedule stops above this omega")
    omega_final: Pos = Field(
        1e-7, description="interior: the barrier parameter of the last stage (the "
        "complementarity the plan ends with)")
    center_tol: Pos = Field(
        10.0, description="interior: a stage before the last ends when the expected decrease "
        "is below center_tol x omega (the plan near the central path)")
    center_tol_final: Pos = Field(
        0.01, description="interior: the last stage (omega_final) ends when the expected "
        "decrease is below center_tol_final x omega_final")
    clearance_scale: Pos = Field(
        1.0, description="m; clearance is saturated as s(y) = y/sqrt(1+y^2)")
    hold: bool = Field(
        False, description="after the last stage, shrink delta alone (omega kept) by "
        "hold_factor per stage while a row is below delta: a plan whose every row is at "
        "least delta lies in the log region, where the relaxed barrier is the exact one, so "
        "it keeps every planning bound (bounds less margins) strictly, not by the few mm the "
        "relaxed barrier lets a plan ride past them")
    hold_factor: Number(gt=0, lt=1) = Field(0.1, description="hold: delta's factor per stage")
    hold_stages: int = Field(4, ge=0, le=20, description="hold: at most this many stages")


Fraction = Number(gt=0, le=1)


class DDPSettings(_Strict):
    """Every option of the DDP backend (kbplan.solvers.ddp reads them from here, nowhere else).

    The barrier schedule (``schedule``, ``shrink_factor``, ``omega_min``) lives in ``Barrier``.
    """

    max_iter: Count(ge=1, le=100000) = Field(
        2000, description="iterations (accepted steps), 1 .. 100000; the paper's limit")
    tol: Pos = Field(
        1e-6, description="stop when the relative cost change or expected decrease is below")
    line_search: Literal["backtracking", "paper"] = Field(
        "backtracking", description="backtracking: alpha = 1, 1/2, .. 2^-9 with the Armijo "
        "test; paper: the first of 1, 0.05, 0.0025 that lowers the cost")
    reg_init: NonNeg = Field(1e-5, description="the paper's eps: the first regularization of "
                             "Q_uu; a stage converges only on a step taken with mu <= reg_init")
    reg_min: Pos = Field(1e-9, description="a regularization below this is set to 0")
    reg_max: Pos = Field(1e9, description="give up when the regularization must exceed this")
    short_step: Fraction = Field(
        0.5, description="an accepted step alpha below this raises the regularization ...")
    reg_step: Pos = Field(1e-2, description="... to at least this (Levenberg-Marquardt)")
    armijo: Number(ge=0, lt=1) = Field(
        1e-4, description="backtracking accepts a decrease of at least armijo times the "
        "expected one, 0 <= armijo < 1")
    threads: Count(ge=1, le=64) = Field(
        1, description="threads evaluating the stages' derivatives, 1 .. 64 (the same "
        "numbers on any count; more than the free cores only costs; MPC cycles and sweep "
        "workers use one, docs/speed.md)")
    warm_start: bool = Field(
        True, description="with clearance kept for parts beside the payload: solve with the "
        "payload's clearance alone first and start from that solution")
    retry_warm: bool = Field(
        True, description="with warm_start false: when the plan violates a hard constraint, "
        "solve again from the payload-only warm start and keep that plan if it keeps every "
        "hard constraint (or violates fewer)")
    tol_stage: Pos | None = Field(
        None, description="tol of the barrier stages before the last (shrink schedule); "
        "the last stage converges to tol. Unset: tol")
    max_alpha: Number(ge=1, le=64) = Field(
        1.0, description="longest step, 1 .. 64: an accepted full step whose decrease beat "
        "the model's by extrapolate times is doubled while the cost falls, up to max_alpha "
        "(1: never)")
    extrapolate: Number(gt=1) = Field(
        1.3, description="> 1: how much a step's decrease must beat the expected one before "
        "a longer step is tried (with max_alpha > 1)")
    goal_rho: Pos = Field(
        100.0, description="task.goal_constraint: the augmented Lagrangian's first penalty "
        "on the goal rows (m, rad, rad/s, m/s)")
    goal_rho_factor: Number(gt=1) = Field(
        10.0, description="... times this after a stage that cut the rows' largest magnitude "
        "by less than goal_decrease")
    goal_decrease: Fraction = Field(0.25, description="see goal_rho_factor")
    goal_rho_max: Pos = Field(1e8, description="the largest penalty")
    goal_tol: Pos = Field(
        1e-4, description="task.goal_constraint: the solve ends when every goal row is below "
        "this in magnitude (m, rad, rad/s, m/s)")


class IpoptSettings(_Strict):
    formulation: Literal["dae", "dae_index1", "baumgarte"] = "dae"
    tol: Pos = 1e-6
    max_iter: Count(ge=1, le=100000) = 3000
    print_level: Count(ge=0, le=12) = 0
    linear_solver: Literal["mumps"] = "mumps"


class Solver(_Strict):
    ddp: DDPSettings = Field(default_factory=DDPSettings)
    ipopt: IpoptSettings = Field(default_factory=IpoptSettings)


class VerifyCase(_Strict):
    """One execution of the plan on the continuous crane, run after ``kbplan solve``."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,79}$")] | None = None
    feedback: Literal["none", "gains", "lqr", "track"] = "gains"
    mass_scale: Number(ge=0.1, le=10) = 1.0
    cable_scale: Number(ge=0.1, le=10) = 1.0
    delay_s: Number(ge=0, le=10) = 0.0
    dt: Number(gt=0, le=1) = 1e-3
    saturate: bool = True
    predict: bool = Field(False, description="with a delay: the feedback predicts the state "
                          "one delay ahead with the nominal model")
    goal_tolerance: Pos | None = Field(
        None, description="m: the terminal payload error this case may end with (default "
        "task.goal_tolerance), e.g. for a stability case under a delay")


class Robust(_Strict):
    """How the plan is made to keep its verify cases (kbplan.sim.robust, docs/robust.md)."""

    method: Literal["fixed", "tighten", "headroom"] = Field(
        "fixed", description="fixed: the margins as given; tighten: replan with the margins "
        "of what failed widened, up to `rounds` times; headroom: replan once with the force "
        "and rate margins the feedback used in the verify cases")
    rounds: Count(ge=0, le=10) = Field(3, description="tighten: at most this many replans")


class Scenario(_Strict):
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
        return yaml.dump(data, Dumper=_DUMPER, sort_keys=False)


def _fmt_value(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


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
        got = f" (got {_fmt_value(e.get('input'))})"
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


def read_yaml(path: Path) -> Any:
    """Read a YAML file with the safe loader, size-limited; errors say where."""
    try:
        size = path.stat().st_size
    except OSError as err:
        raise KbplanError(f"{path}: cannot read the file ({err.strerror})") from None
    if path.is_dir():
        raise KbplanError(f"{path}: is a folder, not a scenario file")
    if size > MAX_FILE_BYTES:
        raise ScenarioError(str(path), [
            f"(file): {size} bytes is larger than the {MAX_FILE_BYTES} bytes allowed"])
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(str(path), ["(file): not UTF-8 text"]) from None
    return parse_yaml(text, str(path))


class _NoDuplicateKeys:
    """Refuses duplicate keys (YAML would silently keep the last one)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.setdefault(key, key_node.start_mark)
            except TypeError:  # unhashable: the base class reports it
                continue
            if first is not key_node.start_mark:
                raise yaml.MarkedYAMLError(
                    "while constructing a mapping", node.start_mark,
                    f"duplicate key {key!r} (first given at line {first.line + 1})",
                    key_node.start_mark)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]


class _Loader(_NoDuplicateKeys, yaml.SafeLoader):
    """The safe loader, refusing duplicate keys."""


#: libyaml's emitter where PyYAML has it: the same text as the pure-Python safe dumper
#: (tested on every shipped scenario and sweep case; a sweep case's hash is of this text),
#: five times faster
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

#: the same with libyaml's parser (ten times faster) where PyYAML has it; a document it
#: refuses is read again by the pure-Python loader, whose messages the errors quote
_CLoader = (type("_CLoader", (_NoDuplicateKeys, yaml.CSafeLoader), {})
            if getattr(yaml, "__with_libyaml__", False) else None)


def _expanded_size(node: yaml.Node, memo: dict[int, int], active: set[int]) -> int:
    """Nodes in the document with every alias expanded (shared nodes counted each time)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in active:
        raise yaml.MarkedYAMLError(None, None, "an alias refers to its own anchor (a "
                                   "recursive structure)", node.start_mark)
    active.add(key)
    n = 1
    if isinstance(node, yaml.SequenceNode):
        n += sum(_expanded_size(v, memo, active) for v in node.value)
    elif isinstance(node, yaml.MappingNode):
        n += sum(_expanded_size(k, memo, active) + _expanded_size(v, memo, active)
                 for k, v in node.value)
    active.discard(key)
    memo[key] = n = min(n, MAX_YAML_NODES + 1)
    return n


def _load_yaml(text: str) -> Any:
    if _CLoader is not None:
        try:
            return _load_with(_CLoader, text)
        except (yaml.YAMLError, RecursionError):
            pass  # read again below, for the pure-Python loader's message
    return _load_with(_Loader, text)


def _load_with(loader_class: type, text: str) -> Any:
    loader = loader_class(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node, {}, set()) > MAX_YAML_NODES:
            raise yaml.MarkedYAMLError(None, None, f"the document expands to more than "
                                       f"{MAX_YAML_NODES} nodes through aliases (*name)",
                                       node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def parse_yaml(text: str, source: str) -> Any:
    try:
        return _load_yaml(text)
    except RecursionError:
        raise ScenarioError(source, ["(yaml): nested too deeply"]) from None
    except yaml.constructor.ConstructorError as err:
        mark = err.problem_mark
        where = f"line {mark.line + 1}" if mark else "somewhere"
        raise ScenarioError(source, [
            f"(yaml, {where}): {err.problem}; only plain YAML (mappings, lists, numbers, "
            "strings) is allowed"]) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown place"
        problem = getattr(err, "problem", None) or str(err)
        kind = "yaml" if type(err) is yaml.MarkedYAMLError else "yaml syntax"  # ours: not syntax
        raise ScenarioError(source, [f"({kind}, {where}): {problem}"]) from None


_PATH_PART = re.compile(r"^([^.\[\]]+)((?:\[\d+\])*)$")


def parse_field_path(key: str) -> list[str | int] | None:
    """'obstacles.spheres[0].center[1]' -> ['obstacles', 'spheres', 0, 'center', 1]; None when
    the path is malformed."""
    out: list[str | int] = []
    for part in key.strip().split("."):
        m = _PATH_PART.match(part)
        if m is None:
            return None
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def _path_text(parts: list[str | int]) -> str:
    s = ""
    for p in parts:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def get_field(data: Any, key: str) -> Any:
    """The value at a field path (as :func:`apply_overrides` takes it) of a raw mapping;
    KeyError naming the first missing part."""
    parts = parse_field_path(key)
    if parts is None:
        raise KeyError(key)
    node = data
    for i, part in enumerate(parts):
        if isinstance(part, int):
            ok = isinstance(node, list) and part < len(node)
        else:
            ok = isinstance(node, dict) and part in node
        if not ok:
            raise KeyError(_path_text(parts[:i + 1]))
        node = node[part]
    return node


def apply_overrides(data: dict, sets: list[str], source: str = "--set") -> dict:
    """Apply ``key.path=value`` overrides (value parsed as YAML) to a raw scenario mapping.

    A part of the path may index a list given in the scenario: ``obstacles.spheres[0].radius``,
    ``task.goal.payload[1]``. Missing mappings on the way are created; lists are not.
    """
    data = copy.deepcopy(data)
    problems = []
    syntax = []  # malformed --set: usage errors (exit 2)
    for item in sets:
        key, sep, raw = item.partition("=")
        parts = parse_field_path(key) if sep else None
        if not sep or not key.strip():
            syntax.append(f"--set {item!r}: expected key.path=value")
            continue
        if parts is None:
            syntax.append(f"--set {key}: not a field path (names joined by '.', list "
                          "entries as name[0])")
            continue
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            syntax.append(f"--set {key}: cannot parse the value {raw!r} as YAML")
            continue
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(part, int):
                if not isinstance(node, list):
                    problems.append(f"--set {key}: {_path_text(parts[:i])} is not a list given "
                                    "in the scenario (set the whole list instead)")
                    break
                if part >= len(node):
                    problems.append(f"--set {key}: {_path_text(parts[:i])} has {len(node)} "
                                    f"entries; index {part} is out of range")
                    break
            elif not isinstance(node, dict):
                hint = f" (a list: write {_path_text(parts[:i])}[0])" \
                    if isinstance(node, list) else ""
                problems.append(f"--set {key}: {_path_text(parts[:i])} is not a mapping{hint}")
                break
            if last:
                node[part] = value
                break
            nxt = node[part] if isinstance(part, int) else node.get(part)
            if nxt is None:
                if isinstance(parts[i + 1], int):
                    problems.append(f"--set {key}: {_path_text(parts[:i + 1])} is not a list "
                                    "given in the scenario (set the whole list instead)")
                    break
                nxt = {}
                node[part] = nxt
            node = nxt
    if syntax:
        raise OverrideSyntaxError(source, syntax + problems)
    if problems:
        raise ScenarioError(source, problems)
    return data


def _in_mapping(data: dict, key: str) -> bool:
    """Whether the field path ``key`` (``column.mass``, ``column.pivot[1]``) is set in
    ``data``."""
    node: Any = data
    for name in key.split("."):
        name = name.split("[", 1)[0]
        if not isinstance(node, dict) or name not in node:
            return False
        node = node[name]
    return True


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
            given = _in_mapping(ref.overrides, key)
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


def crane_model(sc: Scenario) -> CraneModel:
    """The crane model of a validated scenario: its crane, dt, Baumgarte gains, integrator,
    stroke bounds and inverse-kinematics rule."""
    from kbplan.crane.model import CraneModel  # lazy: casadi import

    b = sc.bounds
    return CraneModel(sc.crane_params, dt=sc.task.dt, xi=(sc.baumgarte.xi1, sc.baumgarte.xi2),
                      integrator=sc.task.integrator, limits=JointLimits(b.d4, b.d6, b.d8),
                      outer_angle=math.radians(sc.task.outer_boom_angle_deg),
                      substeps=sc.task.substeps)


def _check_poses(sc: Scenario, problems: list[str]) -> None:
    b = sc.bounds
    if any(p.startswith("bounds.") for p in problems):
        return
    model = crane_model(sc)
    n_before = len(problems)
    for which in ("start", "goal"):
        pose: Pose = getattr(sc.task, which)
        field = "payload" if pose.payload is not None else "joints"
        try:
            x = pose_state(model, pose)
        except UnreachableError as err:
            hint = (f"; try task.{which}.outer_boom_angle_deg (this pose's outer boom angle, "
                    f"now {_outer_deg(sc, pose):g}) or give the pose as joints: {{theta1_deg, "
                    "theta2_deg, theta3_deg, d4}" if field == "payload" else "")
            problems.append(f"task.{which}.{field}: unreachable: {err}{hint}")
            continue
        except ArithmeticError as err:  # e.g. a coordinate of 1e200 m overflows the IK
            value = pose.payload if pose.payload is not None else pose.joints
            problems.append(f"task.{which}.{field}: unreachable: {_fmt_value(value)} cannot "
                            f"be evaluated ({err})")
            continue
        u = model.holding_controls(x)
        if not np.all(np.isfinite(u)):
            problems.append(f"task.{which}: the crane cannot be held at rest in this pose (the "
                            "static forces are not finite); check the crane's geometry")
            continue
        for j, name in enumerate(("a slew torque", "an extension force", "an inner cylinder "
                                  "force", "an outer cylinder force")):
            if not b.u_min[j] <= u[j] <= b.u_max[j]:
                problems.append(f"task.{which}: holding the payload at rest needs {name} of "
                                f"{u[j]:.4g}, outside bounds.u_min/u_max[{j}] = "
                                f"[{b.u_min[j]:g}, {b.u_max[j]:g}]")
        problems.extend(_pose_clearance_problems(sc, model, x, which))
    if len(problems) == n_before:
        problems.extend(_slew_problems(sc, model))


def _slew_problems(sc: Scenario, model: CraneModel) -> list[str]:
    """task.slew against the goal and the crane's slew range (reachable poses only)."""
    t = sc.task
    lim = sc.crane_params.limits.slew_range_deg
    if t.goal.joints is not None and t.slew != "shortest":
        return [f"task.slew: {t.slew!r} turns to a payload goal; this goal is given as "
                "joints, whose theta1_deg is its slew angle already (leave task.slew out)"]
    try:
        task_states(model, sc)
    except ValueError as err:
        return [f"task.slew: {err}"]
    if lim is None:
        return []
    out = []
    for which in ("start", "goal"):
        j = getattr(t, which).joints
        if j is not None and not lim[0] <= j.theta1_deg <= lim[1]:
            out.append(f"task.{which}.joints.theta1_deg: {j.theta1_deg:g} deg is outside the "
                       f"crane's limits.slew_range_deg [{lim[0]:g}, {lim[1]:g}]")
    return out


def _pose_clearance_problems(sc: Scenario, model: CraneModel, x: np.ndarray,
                             which: str) -> list[str]:
    """Every kept part of the crane at rest in pose x must be d_safe clear of every avoided
    obstacle (at the pose's time: 0 for the start, the horizon for the goal)."""
    from kbplan.crane.model import POINT_NAMES
    from kbplan.ocp.constraints import obstacles  # lazy: casadi import

    P = np.array(list(model.crane_points(x[:10]).values()))
    pts = {n: P[None, i] for i, n in enumerate(POINT_NAMES)}
    t = np.array([0.0 if which == "start" else sc.task.horizon])
    out = []
    for o in obstacles(sc):
        if not o.avoided:
            continue
        for part in o.kept:
            gap = float(o.part_clearance(part, pts, t)[0])
            if gap < sc.obstacles.d_safe:
                where = ("the payload at (" + ", ".join(f"{v:g}" for v in P[POINT_NAMES.index(
                    "payload")]) + ")") if part == "payload" else f"the {part}"
                out.append(f"task.{which}: {where} is {gap:.3f} m from the surface of "
                           f"{o.field} ({o.name}); at least d_safe = {sc.obstacles.d_safe} m is "
                           "required (or leave the part out of the obstacle's parts)")
    return out


def _outer_deg(sc: Scenario, pose: Pose) -> float:
    return pose.outer_boom_angle_deg if pose.outer_boom_angle_deg is not None else \
        sc.task.outer_boom_angle_deg


def _angle_range(crane: CraneParams | None) -> tuple[float, float] | None:
    lim = None if crane is None else crane.limits.slew_range_deg
    return None if lim is None else (math.radians(lim[0]), math.radians(lim[1]))


def _turns(bearing: float, rng: tuple[float, float] | None) -> list[float]:
    """The slew angles (rad) that point along ``bearing``: bearing + 2 pi k for small k, those
    inside ``rng`` only (k = 0 gives the bearing itself, to the bit)."""
    out = [bearing + 2 * math.pi * k if k else bearing for k in range(-3, 4)]
    if rng is not None:
        out = [a for a in out if rng[0] - 1e-9 <= a <= rng[1] + 1e-9]
    return out


def _range_text(crane: CraneParams | None) -> str:
    lim = None if crane is None else crane.limits.slew_range_deg
    return "" if lim is None else \
        f" within the crane's limits.slew_range_deg [{lim[0]:g}, {lim[1]:g}]"


def start_slew(bearing: float, crane: CraneParams | None) -> float:
    """The start's slew angle (rad) for a payload start of this bearing: the bearing itself,
    or (when the crane's slew range excludes it) the turn of it the range holds; ValueError
    when none is."""
    turns = _turns(bearing, _angle_range(crane))
    if not turns:
        raise ValueError(f"the start's bearing {math.degrees(bearing):.2f} deg (or that "
                         f"+- 360 deg) is not{_range_text(crane)}")
    return min(turns, key=abs) if bearing not in turns else bearing


def goal_slew(theta_start: float, bearing: float, slew: str | float,
              crane: CraneParams | None = None) -> float:
    """The goal's slew angle theta1 (rad) for a payload goal of ``bearing`` (rad, any turn),
    from the start's ``theta_start`` (rad), as ``task.slew`` asks (see ``Task.slew``), within
    the crane's slew range. ValueError saying why when there is no such angle."""
    turns = _turns(bearing, _angle_range(crane))
    where = _range_text(crane)
    b = math.degrees(bearing)
    if isinstance(slew, float):
        goal = math.radians(slew)
        near = min(_turns(bearing, None), key=lambda a: abs(a - goal))
        if abs(near - goal) > math.radians(1.0):
            raise ValueError(f"{slew:g} deg does not point at the goal: its bearing is "
                             f"{b:.2f} deg (give that plus a multiple of 360)")
        if near not in turns:
            raise ValueError(f"{slew:g} deg is not{where}")
        return near
    d = {a: a - theta_start for a in turns}
    if slew == "positive":
        pick = [a for a in turns if d[a] >= -1e-12]
        pick = [min(pick, key=lambda a: d[a])] if pick else []
    elif slew == "negative":
        pick = [a for a in turns if d[a] <= 1e-12]
        pick = [max(pick, key=lambda a: d[a])] if pick else []
    else:  # shortest; of two equal ways, the positive one
        pick = [min(turns, key=lambda a: (round(abs(d[a]), 12), -d[a]))] if turns else []
    if not pick:
        raise ValueError(f"{slew}: no slew from theta1 = {math.degrees(theta_start):.2f} deg "
                         f"reaches the goal's bearing {b:.2f} deg{where}")
    return pick[0]


def task_states(model: Any, sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The start and goal rest states of a scenario's task, with the goal's slew angle as
    ``task.slew`` asks (a payload goal; a goal given as joints has its theta1 already) and a
    payload start turned into the crane's slew range. ValueError (the slew) or
    UnreachableError (a pose) saying why."""
    t = sc.task
    crane = sc._crane
    x0 = pose_state(model, t.start)
    xg = pose_state(model, t.goal)
    if t.start.payload is not None:
        x0[0] = start_slew(float(x0[0]), crane)
    if t.goal.payload is not None:
        xg[0] = goal_slew(float(x0[0]), float(xg[0]), t.slew, crane)
    return x0, xg


def pose_state(model: Any, pose: Pose) -> np.ndarray:
    """The rest state of a pose (payload position by inverse kinematics, with the pose's own
    outer boom angle if it gives one, or joints)."""
    if pose.payload is not None:
        if pose.outer_boom_angle_deg is not None:
            return model.rest_state(pose.payload, math.radians(pose.outer_boom_angle_deg))
        return model.rest_state(pose.payload)
    j = pose.joints
    assert j is not None
    return model.joint_state(math.radians(j.theta1_deg), math.radians(j.theta2_deg),
                             math.radians(j.theta3_deg), j.d4)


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
        _check_poses(sc, problems)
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
