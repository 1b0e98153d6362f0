"""The task's start and goal as crane states: the model of a scenario, the slew to the goal,
and the checks that both poses are reachable and clear of every obstacle."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.params import CraneParams, JointLimits
from kbplan.errors import UnreachableError
from kbplan.ocp.schema import Pose, Scenario
from kbplan.ocp.schema.base import short_repr

if TYPE_CHECKING:
    from kbplan.crane.model import CraneModel


def crane_model(sc: Scenario) -> CraneModel:
    """The crane model of a validated scenario: its crane, dt, Baumgarte gains, integrator,
    stroke bounds and inverse-kinematics rule."""
    from kbplan.crane.model import CraneModel  # lazy: casadi import

    b = sc.bounds
    return CraneModel(sc.crane_params, dt=sc.task.dt, xi=(sc.baumgarte.xi1, sc.baumgarte.xi2),
                      integrator=sc.task.integrator, limits=JointLimits(b.d4, b.d6, b.d8),
                      outer_angle=math.radians(sc.task.outer_boom_angle_deg),
                      substeps=sc.task.substeps)


def check_poses(sc: Scenario, problems: list[str]) -> None:
    b = sc.bounds
    if any(p.startswith("bounds.") for p in problems):
        return
    model = crane_model(sc)
    n_before = len(problems)
    states = {}
    for which in ("start", "goal"):
        pose: Pose = getattr(sc.task, which)
        field = "payload" if pose.payload is not None else "joints"
        try:
            x = states[which] = pose_state(model, pose)
        except UnreachableError as err:
            hint = (f"; try task.{which}.outer_boom_angle_deg (this pose's outer boom angle, "
                    f"now {_outer_deg(sc, pose):g}) or give the pose as joints: {{theta1_deg, "
                    "theta2_deg, theta3_deg, d4}" if field == "payload" else "")
            problems.append(f"task.{which}.{field}: unreachable: {err}{hint}")
            continue
        except ArithmeticError as err:  # e.g. a coordinate of 1e200 m overflows the IK
            value = pose.payload if pose.payload is not None else pose.joints
            problems.append(f"task.{which}.{field}: unreachable: {short_repr(value)} cannot "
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
        problems.extend(_branch_problems(sc, model, states["start"], states["goal"]))
    if len(problems) == n_before:
        problems.extend(_slew_problems(sc, model))


def _branch_problems(sc: Scenario, model: CraneModel, x0: np.ndarray,
                     xg: np.ndarray) -> list[str]:
    """With bounds.keep_branch: a goal whose boom angle lies on the other side of a
    cylinder's dead point than the start's (no motion within the stroke bounds joins them)."""
    from kbplan.crane.strokes import stroke_angle_range
    from kbplan.ocp.constraints import BRANCH_ANGLES

    out = []
    if not sc.bounds.keep_branch:
        return out
    for stroke, angle, i in BRANCH_ANGLES:
        lo, hi = getattr(sc.bounds, stroke)
        r = stroke_angle_range(model, stroke, lo, hi, float(x0[i]))
        if r is not None and not r[0] - 1e-9 <= xg[i] <= r[1] + 1e-9:
            out.append(
                f"task.goal: {angle} = {math.degrees(xg[i]):.1f} deg is on the other side of "
                f"the dead point of {stroke} from the start's {math.degrees(x0[i]):.1f} deg: "
                f"with {stroke} in [{lo:g}, {hi:g}] m the crane moves {angle} within "
                f"[{math.degrees(r[0]):.1f}, {math.degrees(r[1]):.1f}] deg; give the goal on "
                "the start's side (task.goal.joints), or bounds.keep_branch: false")
    return out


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

    P = np.array(list(model.crane_points(x[sym.Q_PART]).values()))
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
