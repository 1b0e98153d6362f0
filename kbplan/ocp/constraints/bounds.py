"""Box bounds on states and controls as constraints.

Rows (z - lo) / (hi - lo) and (hi - z) / (hi - lo), z a state or a physical control.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from kbplan.ocp.constraints.base import Constraint, SymContext, Trajectory

#: the bounded state coordinates and their index in x
BOUNDED_STATES = {"d4": 3, "d6": 5, "d8": 7, "phi1": 8, "phi2": 9}


class StateBound(Constraint):
    """lo <= x[index] <= hi for every stage and the terminal state (a stroke, m). The
    planner keeps ``margin`` (m) inside both ends; reports judge against lo, hi."""

    terminal = True

    def __init__(self, name: str, index: int, lo: float, hi: float, unit: str = "m",
                 margin: float = 0.0) -> None:
        self.name, self.index, self.lo, self.hi, self.unit = name, index, lo, hi, unit
        self.margin = margin

    def params(self) -> np.ndarray:
        if not self.margin:
            return np.array([self.lo, self.hi], dtype=float)
        return np.array([self.lo + self.margin, self.hi - self.margin], dtype=float)

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        lo, hi = prm[0], prm[1]
        z = ctx.x[self.index]
        return [(z - lo) / (hi - lo), (hi - z) / (hi - lo)]

    def structure(self) -> str:
        return f"x{self.index}"

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        z = traj.X[:, self.index]
        if z.min() < self.lo - tol or z.max() > self.hi + tol:
            return [f"{self.name} leaves [{self.lo}, {self.hi}] {self.unit}: range "
                    f"{z.min():.4g} .. {z.max():.4g}"]
        return []


#: rad past an end of a branch interval before a sample counts as on the far side
ANGLE_TOL = 1e-3


class BranchBound(StateBound):
    """A boom angle (theta2 or theta3, rad) kept within [lo, hi] at each end named in ``ends``,
    for every stage and the terminal state: the interval within which a cylinder's stroke
    stays in its bounds on the side of its dead point the crane starts on
    (``kbplan.crane.strokes.stroke_angle_range``). The stroke's own rows hold it at the nodes, but a
    stroke is not monotone in its angle: a plan can fold a knuckle through the cylinder's dead
    point between two nodes with the stroke in its bounds at both. A row on the angle itself
    cannot be jumped that way, so it keeps the plan on its side."""

    #: the rows are the angle's distance from each end in units of SCALE (rad), saturated:
    #: the barrier acts near an end and flattens beyond (its pull falls as the distance
    #: cubed), so a plan that stays far from the ends (the stroke's own rows bound it well
    #: inside) hardly feels them (with a cap that made it exactly flat, two workspace tasks
    #: were still planning after 7 minutes: docs/robust.md)
    saturate = True
    SCALE = math.radians(1.0)

    def __init__(self, name: str, index: int, lo: float, hi: float, stroke: str,
                 stroke_lo: float, stroke_hi: float,
                 ends: tuple[str, ...] = ("lo", "hi")) -> None:
        super().__init__(name, index, lo, hi, unit="rad")
        self.stroke, self.stroke_lo, self.stroke_hi = stroke, stroke_lo, stroke_hi
        self.ends = ends  # the ends that get a row

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        z = ctx.x[self.index]
        dist = {"lo": z - prm[0], "hi": prm[1] - z}
        return [dist[e] / self.SCALE for e in self.ends]

    def structure(self) -> str:
        return f"branch{self.index}_{'_'.join(self.ends)}"

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        """The samples past the interval with the stroke within its bounds: the far side of
        the dead point (a stroke out of its bounds is the stroke row's to report)."""
        z = traj.X[:, self.index]
        d = traj.X[:, BOUNDED_STATES[self.stroke]]
        # an angle just past an end has its stroke at that bound: the stroke row's to report
        far = ((z < self.lo - ANGLE_TOL) | (z > self.hi + ANGLE_TOL)) & \
            (d >= self.stroke_lo - tol) & (d <= self.stroke_hi + tol)
        if far.any():
            past = z[far]
            a = past.max() if past.max() > self.hi else past.min()
            end = self.hi if a > self.hi else self.lo
            return [f"{self.name} passes the dead point of {self.stroke}: {math.degrees(a):.4g} "
                    f"deg, where [{math.degrees(self.lo):.4g}, {math.degrees(self.hi):.4g}] deg "
                    f"keeps {self.stroke} in [{self.stroke_lo:g}, {self.stroke_hi:g}] m "
                    f"({abs(math.degrees(a - end)):.3g} deg past it)"]
        return []


class SwayBound(Constraint):
    """|phi1|, |phi2| <= phi_max (rad) for every stage and the terminal state, reported as one
    bound on the sway."""

    terminal = True
    name = "sway"

    def __init__(self, indices: tuple[int, ...], phi_max_deg: float,
                 margin_deg: float = 0.0) -> None:
        self.indices = indices
        self.phi_max_deg = phi_max_deg
        self.phi_max = math.radians(phi_max_deg)
        self.margin_deg = margin_deg
        self.phi_plan = math.radians(phi_max_deg - margin_deg)  # what the planner keeps

    def params(self) -> np.ndarray:
        return np.array([v for _ in self.indices for v in (-self.phi_plan, self.phi_plan)])

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        out = []
        for j, i in enumerate(self.indices):
            lo, hi = prm[2 * j], prm[2 * j + 1]
            out += [(ctx.x[i] - lo) / (hi - lo), (hi - ctx.x[i]) / (hi - lo)]
        return out

    def structure(self) -> str:
        return "sway" + "_".join(map(str, self.indices))

    def max_sway(self, X: np.ndarray) -> float:
        return float(np.abs(X[:, list(self.indices)]).max())

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        sway = self.max_sway(traj.X)
        if sway > self.phi_max + tol:
            return [f"sway {math.degrees(sway):.4f} deg exceeds {self.phi_max_deg} deg"]
        return []


class ControlBound(Constraint):
    """lo <= u[index] <= hi (physical units) on every stage 0..N-1 (and at N when the controls
    are states: first-order hold). The planner keeps the bounds shrunk by ``margin`` (a
    fraction); reports judge against lo, hi."""

    def __init__(self, name: str, index: int, lo: float, hi: float, margin: float = 0.0,
                 terminal: bool = False) -> None:
        self.name, self.index, self.lo, self.hi = name, index, lo, hi
        self.margin, self.terminal = margin, terminal

    def params(self) -> np.ndarray:
        return np.array([self.lo, self.hi], dtype=float) * (1 - self.margin)

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        assert ctx.u is not None
        lo, hi = prm[0], prm[1]
        z = ctx.u[self.index]
        return [(z - lo) / (hi - lo), (hi - z) / (hi - lo)]

    def structure(self) -> str:
        return f"u{self.index}"

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        z = traj.U[:, self.index]
        if z.min() < self.lo - tol * max(1, abs(self.lo)) or \
                z.max() > self.hi + tol * max(1, abs(self.hi)):
            return [f"{self.name} leaves [{self.lo:g}, {self.hi:g}]"]
        return []


class RateBound(Constraint):
    """|du[index]/dt| <= limit (N/s or N m/s) on every interval: with first-order hold the
    rate r_k = (u_{k+1} - u_k) / dt is the decision of stage k. The planner keeps the limit
    shrunk by ``margin`` (a fraction). Reports differentiate the controls over the samples'
    times (the executed motion: on the fine grid)."""

    def __init__(self, name: str, index: int, limit: float, margin: float = 0.0) -> None:
        self.name, self.index, self.limit, self.margin = name, index, limit, margin

    def params(self) -> np.ndarray:
        return np.array([self.limit * (1 - self.margin)])

    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        assert ctx.rate is not None, "a rate bound needs first-order hold"
        r, lim = ctx.rate[self.index], prm[0]
        return [(r + lim) / (2 * lim), (lim - r) / (2 * lim)]

    def structure(self) -> str:
        return f"r{self.index}"

    def max_rate(self, traj: Trajectory) -> float:
        dt = np.diff(traj.t[:len(traj.U)])
        if len(dt) == 0:
            return 0.0
        return float(np.nanmax(np.abs(np.diff(traj.U[:, self.index]) / dt)))

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        rate = self.max_rate(traj)
        if rate > self.limit * (1 + tol):
            return [f"{self.name} rate {rate:.4g} exceeds u_rate_max {self.limit:g}"]
        return []
