"""The barrier schedule of DDP: ``last_stage`` / ``shrink_barrier`` (stages before the last
converge to ``tol_stage``; the ``interior`` schedule drives omega to ``omega_final``, each
stage ending on ``centered``: its plan meets the KKT conditions of the hard-constrained
problem, measured by ``kbplan.ocp.kkt``) and ``goal_update`` (the augmented Lagrangian of the
goal rows of ``task.goal_constraint``, updated at each stage's end)."""

from __future__ import annotations

import numpy as np

from kbplan.ocp.scenario import Barrier, DDPSettings


def last_stage(omega: float, b: Barrier) -> bool:
    """True when no further barrier stage follows one at ``omega``: always for the fixed
    (paper) schedule; for ``shrink`` when the next omega would fall below ``omega_min``; for
    ``interior`` once omega has reached ``omega_final``."""
    if b.schedule == "interior":
        return omega <= b.omega_final * (1 + 1e-9)
    return b.schedule != "shrink" or omega * b.shrink_factor < b.omega_min * (1 - 1e-9)


def centered(expected: float, omega: float, b: Barrier, last: bool = False) -> bool:
    """An interior stage is done when the plan is near the central path of its omega: the
    Newton decrement of the barrier problem scaled by 1 / omega, -dv1 / omega (``expected``
    = dv1 = sum d^T Q_u), is below ``center_tol`` (``center_tol_final`` for the ``last``
    stage, whose plan is the result). Stopping on a cost change instead leaves the plan far from the
    path, and the next, smaller omega then crawls (ill-conditioned)."""
    return -expected <= (b.center_tol_final if last else b.center_tol) * omega


def shrink_barrier(omega: float, delta: float, b: Barrier) -> tuple[float, float]:
    """(omega, delta) of the next stage. ``shrink``: both times ``shrink_factor`` (delta at
    least 1e-6). ``interior``: the monotone rule omega <- max(omega_final, k omega) with
    k = ``shrink_factor``, delta in proportion (so the relaxed region, where a row's dual
    estimate would exceed 2 omega / delta, shrinks with omega: the barrier tends to the exact
    log barrier). Ipopt's superlinear min(k omega, omega^1.5) took 116 iterations on the
    executable scenario against 69 (a primal barrier recentres slowly after a large cut)."""
    if b.schedule == "interior":
        nxt = max(b.omega_final, omega * b.shrink_factor)
        return nxt, max(delta * nxt / omega, 1e-300)
    return omega * b.shrink_factor, max(delta * b.shrink_factor, 1e-6)


def goal_update(lam: np.ndarray, rho: float, c: np.ndarray, prev: float,
                s: DDPSettings) -> tuple[np.ndarray, float]:
    """The augmented Lagrangian's update after a stage whose goal rows are ``c`` (the last
    stage's were ``prev`` in the max norm): lam <- lam + rho c (the first-order multiplier
    update), and rho times ``goal_rho_factor`` (at most ``goal_rho_max``) when |c| fell by
    less than ``goal_decrease`` times ``prev``."""
    lam = lam + rho * c
    if float(np.max(np.abs(c))) > s.goal_decrease * prev:
        rho = min(rho * s.goal_rho_factor, s.goal_rho_max)
    return lam, rho



def final_stage(b: Barrier) -> tuple[float, float]:
    """(omega, delta) of the last stage of the barrier schedule ``b``."""
    omega, delta = b.omega, b.delta
    while not last_stage(omega, b):
        omega, delta = shrink_barrier(omega, delta, b)
    return omega, delta
