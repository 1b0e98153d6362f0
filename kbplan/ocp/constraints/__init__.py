"""Constraints as objects: bounds and obstacles, each giving its planner rows, its report and its
drawing (see ``base``). ``build_constraints`` makes a scenario's list in the row order of every
backend: state bounds, sway, control bounds, obstacles.
"""

from __future__ import annotations

import math
from typing import Any

from kbplan.crane import symbolic as sym
from kbplan.crane.collision import GROUND_EXEMPT, PART_NAMES, crane_parts
from kbplan.crane.strokes import stroke_angle_range, stroke_reenters
from kbplan.ocp.constraints.base import Constraint, SymContext, Trajectory
from kbplan.ocp.constraints.bounds import (
    BOUNDED_STATES,
    BranchBound,
    ControlBound,
    RateBound,
    StateBound,
    SwayBound,
)
from kbplan.ocp.constraints.obstacles import Obstacle
from kbplan.ocp.constraints.shapes import (
    CA,
    NP,
    Box,
    HalfSpace,
    Motion,
    Shape,
    Sphere,
    VerticalCylinder,
)

__all__ = ["BOUNDED_STATES", "CA", "NP", "Box", "BranchBound", "Constraint", "ControlBound",
           "HalfSpace", "Motion", "Obstacle", "RateBound", "Shape", "Sphere", "StateBound",
           "SwayBound", "SymContext", "Trajectory", "VerticalCylinder", "branch_bounds",
           "build_constraints", "obstacle_shapes", "obstacles", "part_lengths", "rate_limits"]


def _motion(o: Any) -> Motion:
    path = None if o.path is None else [(w.t, w.at) for w in o.path]
    return Motion(o.velocity, path)


def obstacle_shapes(obs: Any) -> list[tuple[str, Shape, Any, str]]:
    """(name, shape, spec, field) of every obstacle of a scenario's ``obstacles`` section, in
    order: spheres, boxes, cylinders, half-spaces, the ground. ``spec`` is the schema object
    (the ground's spec is ``obs.ground``), ``field`` its path in the scenario."""
    out: list[tuple[str, Shape, Any, str]] = []
    for kind, key, items in (("sphere", "spheres", obs.spheres), ("box", "boxes", obs.boxes),
                             ("cylinder", "cylinders", obs.cylinders),
                             ("half-space", "half_spaces", obs.half_spaces)):
        for i, o in enumerate(items):
            m = _motion(o)
            if kind == "sphere":
                shape: Shape = Sphere(o.center, o.radius, m)
                name = o.name or str(len(out) + 1)
            elif kind == "box":
                shape = Box(o.center, o.size, math.radians(o.yaw_deg), m)
                name = o.name or f"box {i + 1}"
            elif kind == "cylinder":
                shape = VerticalCylinder(o.center, o.radius, o.height, m)
                name = o.name or f"cylinder {i + 1}"
            else:
                shape = HalfSpace(o.point, o.normal, m)
                name = o.name or f"half-space {i + 1}"
            out.append((name, shape, o, f"obstacles.{key}[{i}]"))
    if obs.ground is not None:
        out.append(("ground", HalfSpace((0.0, 0.0, obs.ground.z), (0.0, 0.0, 1.0),
                                        name="ground"), obs.ground, "obstacles.ground"))
    return out


def part_lengths(sc: Any) -> dict[str, float]:
    """The longest each capsule part gets, m (for the sampling of box and cylinder rows)."""
    c = sc.crane_params
    return {"column": c.column.pivot[1], "inner_boom": c.inner_boom.length,
            "outer_boom": c.outer_boom.length + sc.bounds.d4[1],
            "inner_cylinder": c.inner_cylinder.length_closed + sc.bounds.d6[1],
            "outer_cylinder": c.outer_cylinder.length_closed + sc.bounds.d8[1],
            "cable": c.payload.cable_length}


def obstacles(sc: Any) -> list[Obstacle]:
    """The obstacles of a scenario as constraints (planned or only reported)."""
    o = sc.obstacles
    parts = crane_parts(sc.crane_params)
    lengths = part_lengths(sc)
    out = []
    for name, shape, spec, field in obstacle_shapes(o):
        if spec is o.ground:
            kept = spec.parts if spec.parts is not None else [
                n for n in PART_NAMES if n not in GROUND_EXEMPT]
            avoid = spec.avoid
        else:
            kept = spec.parts if spec.parts is not None else (
                o.parts if o.parts is not None else list(PART_NAMES))
            avoid = o.avoid if spec.avoid is None else spec.avoid
        ob = Obstacle(name, shape, parts, list(kept), avoid, o.d_safe, lengths)
        ob.field = field
        out.append(ob)
    return out


def rate_limits(sc: Any) -> tuple[float, ...] | None:
    """A scenario's bounds.u_rate_max as numbers ('valve': the documented default), or None."""
    r = sc.bounds.u_rate_max
    if r is None:
        return None
    if r == "valve":
        from kbplan.ocp.hydraulics import VALVE_RATE_MAX

        return VALVE_RATE_MAX
    return tuple(float(v) for v in r)


#: the boom angle each cylinder's stroke is a function of: (stroke, angle, index in x)
BRANCH_ANGLES = (("d6", "theta2", 1), ("d8", "theta3", 2))


#: an end of a boom angle's interval gets a row when the stroke is back within its bounds
#: this near past it (rad): a gap a plan can jump between two nodes (the outer cylinder's
#: dead point on the default crane: 23 deg; its other gaps are 75 deg and more)
BRANCH_GAP = math.radians(60.0)


def branch_bounds(sc: Any, model: Any, x0: Any) -> list[BranchBound]:
    """With ``bounds.keep_branch``: for each cylinder whose stroke bounds split its boom angle
    into intervals (``kbplan.crane.strokes.stroke_angle_range``), the interval the start
    state ``x0`` is in, as rows on the angle at each end with another interval within
    ``BRANCH_GAP``."""
    out: list[BranchBound] = []
    if not sc.bounds.keep_branch or x0 is None:
        return out
    for stroke, angle, index in BRANCH_ANGLES:
        lo, hi = getattr(sc.bounds, stroke)
        r = stroke_angle_range(model, stroke, lo, hi, float(x0[index]))
        if r is None:
            continue
        ends = tuple(e for e, a, sign in (("lo", r[0], -1.0), ("hi", r[1], 1.0))
                     if stroke_reenters(model, stroke, lo, hi, a, sign, BRANCH_GAP))
        if ends:
            out.append(BranchBound(angle, index, r[0], r[1], stroke, lo, hi, ends))
    return out


def build_constraints(sc: Any, model: Any = None, x0: Any = None) -> list[Constraint]:
    """Every constraint of a scenario, in row order (the branch rows, ``branch_bounds``, need
    the crane ``model`` and the start state ``x0``)."""
    b = sc.bounds
    mg = sc.margins
    out: list[Constraint] = [StateBound(n, BOUNDED_STATES[n], *getattr(b, n),
                                        margin=mg.stroke_m) for n in ("d4", "d6", "d8")]
    out += branch_bounds(sc, model, x0)
    foh = sc.task.hold == "foh"
    out.append(SwayBound((BOUNDED_STATES["phi1"], BOUNDED_STATES["phi2"]), b.phi_max_deg,
                         mg.sway_deg))
    out += [ControlBound(sym.U_NAMES[j], j, b.u_min[j], b.u_max[j], mg.force_fraction,
                         terminal=foh) for j in range(sym.NU)]
    rates = rate_limits(sc)
    if rates is not None:
        out += [RateBound(sym.U_NAMES[j], j, rates[j], mg.rate_fraction)
                for j in range(sym.NU)]
    out += obstacles(sc)
    return out
