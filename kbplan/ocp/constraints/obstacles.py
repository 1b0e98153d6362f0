"""An obstacle as a constraint: a shape kept ``d_safe`` away from some crane parts.

Rows, for each kept part: (lower bound of the part's signed distance - d_safe - plan_margin) /
clearance_scale >= 0 (one row for a ball, exact; the shape's ``capsule_rows`` for a capsule),
saturated for the barrier, at stages 0..N-1 with the stage time (moving obstacles). The part
radii are numbers of w (after the shape's), so another crane reuses the compiled code.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from kbplan.crane.collision import Part
from kbplan.ocp.constraints.base import Constraint, SymContext, Trajectory
from kbplan.ocp.constraints.shapes import CA, NP, SAMPLE_SPACING, HalfSpace, Shape

REPORT_PIECES = 64  # pieces of a capsule for the planner-side numpy clearance of sampled shapes


def obstacle_label(name: str) -> str:
    """An obstacle as texts name it: 'obstacle NAME', or the name alone when it says so
    ('obstacle 1', not 'obstacle obstacle 1')."""
    return name if name.lower().startswith("obstacle") else f"obstacle {name}"


class Obstacle(Constraint):
    """A shape kept clear of the parts ``kept`` (``planned`` False: every part only reported).

    ``parts`` are all parts of the crane (for reports), ``kept`` the names of those it must be
    kept from; ``pieces[name]`` the sampling of a capsule against a sampled shape (box,
    cylinder)."""

    saturate = True
    subsampled = True

    def __init__(self, name: str, shape: Shape, parts: dict[str, Part], kept: list[str],
                 planned: bool, d_safe: float, lengths: dict[str, float]) -> None:
        self.name, self.shape, self.parts = name, shape, parts
        self.kept = [p for p in parts if p in kept]
        self.planned = planned and bool(self.kept)
        self.avoided = planned
        self.d_safe = d_safe
        self.field = name  # where the scenario defines it (set by the builder)
        self.pieces = {n: (max(1, math.ceil(lengths.get(n, 0.0) / SAMPLE_SPACING))
                           if shape.sampled else 1) for n in parts}

    @property
    def is_ground(self) -> bool:
        return isinstance(self.shape, HalfSpace) and self.shape.label == "ground"

    def params(self) -> np.ndarray:
        return np.concatenate([self.shape.params(), [self.parts[n].radius for n in self.kept]])

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        ns = self.shape.params().size
        out = []
        for j, n in enumerate(self.kept):
            part, r = self.parts[n], prm[ns + j]
            a = ctx.point(part.a)
            if part.b is None:
                dists = [self.shape.distance(CA, prm, ctx.t, a, r)]
            else:
                dists = self.shape.capsule_rows(CA, prm, ctx.t, a, ctx.point(part.b), r,
                                                self.pieces[n])
            out += [(d - ctx.shared("d_plan")) / ctx.shared("clr_scale") for d in dists]
        return out

    def structure(self) -> str:
        kept = "".join(f"{n[:2]}{self.pieces[n]}" for n in self.kept)
        return f"{self.shape.structure()}-{kept}"

    def part_clearance(self, name: str, points: dict[str, np.ndarray], t: np.ndarray
                       ) -> np.ndarray:
        """The planner-side clearance of part ``name`` at crane points (n, 3) by name and
        times t (n,): exact for balls, spheres and planes; for boxes and cylinders the
        sampled bound with REPORT_PIECES pieces (within L / 128 below the exact value)."""
        part = self.parts[name]
        a = points[part.a]
        if part.b is None:
            return self.shape.distance(NP, self.shape.params(), t, a, part.radius)
        m = REPORT_PIECES if self.shape.sampled else 1
        return self.shape.capsule_clearance(a, points[part.b], part.radius, t, m)

    def payload_clearance(self, payload: np.ndarray, t: np.ndarray | float = 0.0
                          ) -> np.ndarray:
        """Clearance of the payload ball at points (n, 3) and times t, m."""
        return self.shape.clearance(payload, self.parts["payload"].radius, t)

    def judge(self, part: str, min_clearance: float, tol: float) -> list[str]:
        """The violation of a kept part's least clearance, m (none if not kept or reported)."""
        if not self.avoided or part not in self.kept or min_clearance >= self.d_safe - tol:
            return []
        if self.is_ground:
            where = "below the ground" if min_clearance < 0 else "too close to the ground"
            return [f"{part} {where}: clearance {min_clearance:.4f} m < d_safe "
                    f"{self.d_safe} m ({obstacle_label(self.name)})"]
        inside = " (inside it)" if min_clearance < 0 else ""
        return [f"{obstacle_label(self.name)}: {part} clearance {min_clearance:.4f} m < d_safe "
                f"{self.d_safe} m{inside}"]

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        pts = {n: traj.point(n) for n in traj.point_names}
        out = []
        for n in self.kept:
            out += self.judge(n, float(np.min(self.part_clearance(n, pts, traj.t))), tol)
        return out
