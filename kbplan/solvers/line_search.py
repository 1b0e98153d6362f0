"""The line search of a DDP iteration: ``step_accepted`` (Armijo on the expected decrease, or
the paper's any decrease), ``extrapolate`` (an accepted full step whose decrease beat the
model's is doubled while the cost falls, up to ``max_alpha``: the Gauss-Newton model can be
too curved along d), and the searches on a rollout function."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

from kbplan.ocp.scenario import DDPSettings
from kbplan.solvers.iterate import Iterate

PAPER_ALPHAS = (1.0, 0.05, 0.0025)
BACKTRACK_ALPHAS = tuple(0.5**i for i in range(10))  # 1 .. 2^-9

#: a trial of step length alpha from an iterate along (K, d): rollout(cur, K, d, alpha)
Trial = Callable[[Iterate, np.ndarray, np.ndarray, float], Iterate]

LineSearch = Literal["backtracking", "paper"]

def step_accepted(actual: float, alpha: float, dv1: float, dv2: float, rule: LineSearch,
                  armijo: float) -> bool:
    """Does a finite trial with cost decrease ``actual`` pass? ``paper``: any decrease.
    ``backtracking`` (Armijo): at least ``armijo`` times the decrease the quadratic model
    expects for ``alpha``, -(alpha dv1 + alpha^2 dv2)."""
    if rule == "paper":
        return actual > 0
    return actual >= 0 and actual >= armijo * -(alpha * dv1 + alpha * alpha * dv2)


def extrapolate(alpha: float, actual: float, dv1: float, dv2: float,
                s: DDPSettings) -> float | None:
    """The longer step to try after an accepted one of length ``alpha`` >= 1 whose cost
    decrease ``actual`` beat the quadratic model's, -(alpha dv1 + alpha^2 dv2), by more than
    ``extrapolate`` times (the Gauss-Newton model's curvature is too high along d: the step
    stops short): 2 alpha, up to ``max_alpha``; None when no longer step is tried."""
    if alpha < 1.0 or 2 * alpha > s.max_alpha * (1 + 1e-12):
        return None
    expected = -(alpha * dv1 + alpha * alpha * dv2)
    return 2 * alpha if expected > 0 and actual > s.extrapolate * expected else None


def search(trial_of: Trial, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float,
           dv2: float, s: DDPSettings) -> tuple[float, Iterate | None, int]:
    """(alpha, the accepted trial or None, rollouts made): the first alpha whose rollout
    is finite and passes ``step_accepted``. ``paper``: alpha of (1, 0.05, 0.0025);
    ``backtracking``: alpha = 1, 1/2, 1/4, ... down to 2^-9."""
    alphas = PAPER_ALPHAS if s.line_search == "paper" else BACKTRACK_ALPHAS
    for n, a in enumerate(alphas, start=1):
        trial = trial_of(cur, K, d, a)
        if not np.isfinite(trial.cost):
            continue
        if step_accepted(cur.cost - trial.cost, a, dv1, dv2, s.line_search, s.armijo):
            return a, trial, n
    return 0.0, None, len(alphas)


def lengthen(trial_of: Trial, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float,
             dv2: float, s: DDPSettings, alpha: float,
             trial: Iterate) -> tuple[float, Iterate, int]:
    """(alpha, trial, extra rollouts): the accepted step lengthened while ``extrapolate``
    asks for a longer one and its rollout is finite with a lower cost."""
    n = 0
    while (a := extrapolate(alpha, cur.cost - trial.cost, dv1, dv2, s)):
        longer = trial_of(cur, K, d, a)
        n += 1
        if not longer.cost < trial.cost:  # also not finite
            break
        alpha, trial = a, longer
    return alpha, trial, n
