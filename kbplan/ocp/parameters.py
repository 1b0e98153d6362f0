"""Typed edits of a problem's runtime parameter vector w.

w holds every number the compiled code reads at run time (the crane's parameters, the goal,
the weights, the barrier, the obstacles' shapes and motions, ...) in named slots of the
problem's layout. A caller that changes numbers between solves (the closed loop of
``kbplan.sim.mpc``) edits w through these methods of ``Problem``, never by slot names or
offsets of its own: the layout is the problem's.

An obstacle's slot holds its shape's numbers (``Shape.params``): the anchor (3), the shape's
own numbers (``n_own``: a sphere's radius, ...), then its motion's: a velocity (3), or a
path's times and then its waypoints (3 each); the parts' radii follow.
"""

from __future__ import annotations

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.params import PARAM_INDEX
from kbplan.ocp.constraints import Obstacle, SwayBound


class ParameterEdits:
    """The setters of ``Problem`` (a mixin: it reads the problem's layout, constraints and
    model). Each writes into the given w in place."""

    def _slot(self, name: str) -> slice:
        return self.layout.slots[name]  # type: ignore[attr-defined]

    def has_slot(self, name: str) -> bool:
        """Does w have the slot ``name`` (the smooth preset's and the goal rows' are optional)?"""
        return name in self.layout.slots  # type: ignore[attr-defined]

    # -- barrier, crane, goal ------------------------------------------------------------------
    def set_barrier(self, w: np.ndarray, omega: float, delta: float) -> None:
        """The relaxed barrier's omega and delta."""
        w[self._slot("omega")] = omega
        w[self._slot("delta")] = delta

    def barrier(self, w: np.ndarray) -> tuple[float, float]:
        """(omega, delta) of w."""
        return float(w[self._slot("omega")][0]), float(w[self._slot("delta")][0])

    def crane_params(self, w: np.ndarray) -> np.ndarray:
        """The crane's parameters in w (a view)."""
        return w[self._slot("p")]

    def goal_multipliers(self, w: np.ndarray) -> tuple[np.ndarray, float]:
        """(lam, rho) of the augmented Lagrangian of the goal rows (``task.goal_constraint``)."""
        return w[self._slot("goal_lam")].copy(), float(w[self._slot("goal_rho")][0])

    def set_goal_multipliers(self, w: np.ndarray, lam: np.ndarray | None = None,
                             rho: float | None = None) -> None:
        """The goal rows' multipliers ``lam`` and penalty ``rho`` (those given)."""
        if lam is not None:
            w[self._slot("goal_lam")] = lam
        if rho is not None:
            w[self._slot("goal_rho")] = rho

    def set_param(self, w: np.ndarray, name: str, value: float) -> None:
        """The crane parameter ``name`` (``kbplan.crane.params.PARAM_INDEX``) set to ``value``
        in the problem's model (what its holding forces are computed with) and in w (what
        the compiled steps read)."""
        p = self.model.p  # type: ignore[attr-defined]
        p[PARAM_INDEX[name]] = value
        w[self._slot("p")] = p

    def goal(self, w: np.ndarray) -> np.ndarray:
        """The goal state of w (a copy)."""
        return w[self._slot("xd")].copy()

    def set_goal(self, w: np.ndarray, x_goal: np.ndarray) -> None:
        """The goal state, and the holding forces there on the problem's crane, which the
        cost ends on (and, with the smooth preset, measures effort from)."""
        w[self._slot("xd")] = x_goal
        if self.has_slot("u_goal"):
            u = self.model.holding_controls(x_goal) / self.u_scale  # type: ignore[attr-defined]
            w[self._slot("u_goal")] = u
            if self.scenario.weights.preset == "smooth":  # type: ignore[attr-defined]
                w[self._slot("v_ref")] = u

    def set_rest_goal(self, w: np.ndarray, x: np.ndarray) -> None:
        """The goal: at rest where the crane is in state ``x`` (its velocities zero)."""
        self.set_goal(w, np.concatenate([x[:sym.NQ], np.zeros(sym.NX - sym.NQ)]))

    # -- bounds and clearance ------------------------------------------------------------------
    def add_clearance_margin(self, w: np.ndarray, margin: float) -> None:
        """Every obstacle kept ``margin`` m farther (the planned rows' d_safe and d_plan)."""
        w[self._slot("d_safe")] += margin
        w[self._slot("d_plan")] += margin

    def sway_bounds(self) -> list[SwayBound]:
        """The sway bounds among the constraints."""
        return [c for c in self.constraints if isinstance(c, SwayBound)]  # type: ignore

    def set_sway_bound(self, w: np.ndarray, bound: SwayBound, phi: float) -> None:
        """The planned bound of ``bound``'s sway angles: |phi_i| <= ``phi`` (rad)."""
        i = next(j for j, c in enumerate(self.constraints)  # type: ignore[attr-defined]
                 if c is bound)
        w[self._slot(f"c{i}")] = [v for _ in bound.indices for v in (-phi, phi)]

    # -- obstacles -----------------------------------------------------------------------------
    def obstacle_slot(self, k: int) -> slice:
        """Where obstacle ``k``'s shape numbers (``Shape.params``) sit in w."""
        i, ob = [(i, c) for i, c in enumerate(self.constraints)  # type: ignore[attr-defined]
                 if isinstance(c, Obstacle)][k]
        start = self._slot(f"c{i}").start
        return slice(start, start + ob.shape.params().size)

    def obstacle_anchor(self, w: np.ndarray, k: int) -> np.ndarray:
        """Obstacle ``k``'s anchor in w (a view)."""
        start = self.obstacle_slot(k).start
        return w[start:start + 3]

    def point_offsets(self, k: int) -> list[int]:
        """The offsets of obstacle ``k``'s points in its slot: the anchor's and each
        waypoint's of a path."""
        shape = self.obstacles[k].shape  # type: ignore[attr-defined]
        out = [0]
        path = shape.motion.path
        if path is not None:
            first = 3 + shape.n_own + len(path)
            out += [first + 3 * j for j in range(len(path))]
        return out

    def set_obstacle(self, w: np.ndarray, k: int, anchor: np.ndarray | None = None,
                     own: list[float] | None = None, times: np.ndarray | None = None,
                     points: np.ndarray | None = None) -> None:
        """Obstacle ``k``'s numbers in w: its ``anchor`` (3), its shape's ``own`` numbers
        (a sphere: [radius]) and its path's waypoint ``times`` and ``points`` (n, 3)
        (those given; a path keeps its number of waypoints: the code is compiled for it)."""
        shape = self.obstacles[k].shape  # type: ignore[attr-defined]
        start = self.obstacle_slot(k).start
        if anchor is not None:
            w[start:start + 3] = anchor
        if own is not None:
            w[start + 3:start + 3 + shape.n_own] = own
        motion = start + 3 + shape.n_own
        n = 0 if shape.motion.path is None else len(shape.motion.path)
        if times is not None:
            w[motion:motion + n] = times
        if points is not None:
            w[motion + n:motion + 4 * n] = np.ravel(points)

    def move_obstacle(self, w: np.ndarray, k: int, d: np.ndarray) -> None:
        """Obstacle ``k`` displaced by ``d`` (3): its anchor and every waypoint."""
        start = self.obstacle_slot(k).start
        for j in self.point_offsets(k):
            w[start + j:start + j + 3] += d
