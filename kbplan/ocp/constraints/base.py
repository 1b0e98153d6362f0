"""The constraint abstraction: one object per constraint or obstacle (cf. Crocoddyl's residual
models).

A ``Constraint`` gives

* its residual rows g(x, v, t; w) >= 0 for the planner (``rows``, CasADi SX), each normalized to
  order one; ``saturate`` says whether the barrier sees s(g) = g / sqrt(1 + g^2) instead of g
  (obstacle clearances: the barrier then repels near the obstacle but does not reward distance
  far from it); Ipopt always gets the unsaturated rows;
* the numbers it reads at run time (``params``): they live in the parameter vector w, so a
  change of a bound or of an obstacle's position needs no recompile; ``structure`` names what
  the compiled code depends on (the compile-cache tag);
* its exact check on a planned trajectory for reporting (``violations``, numpy, physical units);
* its drawing (obstacles: ``shape.draw``).

A constraint kind is one subclass; ``kbplan.ocp.constraints.build_constraints`` makes the list of
a scenario, in the row order every backend sees.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np


@dataclass
class SymContext:
    """What a constraint's rows may depend on, symbolically (one stage).

    ``x`` the state, ``v`` the normalized controls (None at the terminal stage), ``u`` the
    physical controls (with first-order hold: the controls at the node, part of the state, so
    also at the terminal stage), ``rate`` the physical control rates (foh only), ``t`` the
    stage time in s (k dt; moving obstacles use it), ``shared`` the named slots of w that
    several constraints read (d_safe, clearance scale, payload radius), ``point(name)`` a
    crane point (``kbplan.crane.symbolic.POINT_NAMES``) as SX.
    """

    x: ca.SX
    v: ca.SX | None
    u: ca.SX | None
    t: ca.SX
    shared: Callable[[str], ca.SX]
    point: Callable[[str], ca.SX]
    rate: ca.SX | None = None  # the physical control rates (task.hold: foh), else None


@dataclass
class Trajectory:
    """A planned motion in physical units, for reporting: times (n,), states (n, nx), controls
    (n-1, nu), crane points (n, n_points, 3) in ``POINT_NAMES`` order."""

    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    points: np.ndarray
    point_names: tuple[str, ...] = field(default_factory=tuple)

    def point(self, name: str) -> np.ndarray:
        return self.points[:, self.point_names.index(name)]


class Constraint(ABC):
    """One constraint (a bound, an obstacle): its rows for the planner, its report, its data."""

    #: short name used in messages and cache tags
    name: str = ""
    #: rows also at the terminal state x_N (state bounds); else stages 0..N-1 only
    terminal: bool = False
    #: the barrier sees the saturated rows s(g) = g / sqrt(1 + g^2)
    saturate: bool = False
    #: rows enter the planner (False: only reported, e.g. an obstacle with avoid: false)
    planned: bool = True
    #: rows also between the nodes (``kbplan.ocp.build.SUBSAMPLES``): obstacles
    subsampled: bool = False

    def params(self) -> np.ndarray:
        """The run-time numbers of this constraint (its slice of w)."""
        return np.zeros(0)

    @abstractmethod
    def rows(self, ctx: SymContext, prm: ca.SX) -> list[ca.SX]:
        """Normalized residual rows g >= 0 at one stage; ``prm`` is this constraint's slice of
        w (the symbols of ``params()``)."""

    @abstractmethod
    def structure(self) -> str:
        """What the generated code depends on (kind, row count), for the compile-cache tag."""

    def violations(self, traj: Trajectory, tol: float) -> list[str]:
        """The hard-constraint failures of a planned trajectory, in words (none: [])."""
        return []
