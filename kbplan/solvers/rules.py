"""The rules of a DDP iteration: pure functions of numbers and the options (each tested on
its own).

``reg_increase`` / ``reg_after_step`` are the Levenberg-Marquardt schedule of mu: 0 while Q_uu
is positive definite, the paper's eps = ``reg_init`` at the first failure, times 10 on every
further failure; after an accepted step divided by 10, or, when the step was short (alpha <
``short_step``: the quadratic model overreached), raised to at least ``reg_step``; clamped to
[reg_min, reg_max]. ``stage_converged`` and ``undamp``: a stage converges only on a step taken
with mu <= eps. The line search's rules are in ``kbplan.solvers.line_search``, the barrier
schedule's in ``kbplan.solvers.barrier``.
"""

from __future__ import annotations

from kbplan.ocp.scenario import DDPSettings


def reg_increase(mu: float, s: DDPSettings) -> float:
    """The regularization after a failure (Q_uu not positive definite, or no step found):
    times 10, at least ``reg_init`` and ``reg_min``. The caller gives up above ``reg_max``."""
    return max(mu * 10, s.reg_init, s.reg_min)


def reg_after_step(mu: float, alpha: float, s: DDPSettings) -> float:
    """The regularization after an accepted step of length ``alpha``: a short step (the
    quadratic model overreached) raises it to at least ``reg_step`` (at most ``reg_max``); a
    full one lowers it tenfold, to 0 below ``reg_min``."""
    if alpha < s.short_step:
        return min(max(mu * 10, s.reg_step), s.reg_max)
    return mu / 10 if mu / 10 >= s.reg_min else 0.0


def stage_converged(expected: float, cost: float, rel_change: float | None,
                    s: DDPSettings, last: bool = True) -> bool:
    """A barrier stage is done when the first-order expected change ``expected`` (sum d^T Q_u,
    <= 0) is below the tolerance relative to the cost (at least 1), or the relative cost
    change of an accepted step (None: no step) is below it. The tolerance is ``tol`` for the
    last stage (``last``), ``tol_stage`` (when set) for the stages before it: their solution
    is only the next stage's start."""
    tol = s.tol if last or s.tol_stage is None else s.tol_stage
    return -expected < tol * max(1.0, abs(cost)) or (
        rel_change is not None and rel_change < tol)


def undamp(mu_used: float, s: DDPSettings) -> float | None:
    """A converged-looking step taken with mu above ``reg_init`` proves nothing (a damped
    model takes small steps anywhere): the lower regularization to judge again with, or None
    when the step was undamped enough to count."""
    return mu_used / 10 if mu_used > s.reg_init else None
