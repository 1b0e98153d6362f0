"""A DDP iterate and the receding-horizon iteration on it: what a caller that replans (the
closed loop of ``kbplan.sim.mpc``) needs of the solver, on its public API.

``DDPSolver.step`` makes one backward pass and line search from an iterate; ``receding``
repeats it within a ``Budget`` (a number of steps, a deadline, one try or until the stage
converges) with the Levenberg-Marquardt schedule of ``kbplan.solvers.rules``; ``shift_plan``
moves a plan ahead for the next start.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kbplan.ocp.scenario import DDPSettings
from kbplan.solvers.rules import reg_after_step, reg_increase, stage_converged, undamp


class NotPositiveDefinite(Exception):
    """Q_uu is not positive definite (or not finite) at some step."""


@dataclass
class Iterate:
    X: np.ndarray
    V: np.ndarray
    metrics: tuple[float, ...]  # (cost, cost without barrier, max violation, max ||Phi||)
    gmin: float = math.inf  # the least barrier row (normalized; < 0: a planning bound crossed)

    @property
    def cost(self) -> float:
        """The cost with barrier terms."""
        return self.metrics[0]


@dataclass
class Step:
    """One backward pass and line search from an iterate: the gains ``K`` (flattened,
    (N, 4 nx); None when Q_uu was not positive definite), the feedforward ``d``, the
    expected-decrease terms, and the accepted step (``trial`` None: none found)."""

    K: np.ndarray | None
    d: np.ndarray | None = None
    dv1: float = 0.0
    dv2: float = 0.0
    alpha: float = 0.0
    trial: Iterate | None = None
    trials: int = 0


def _never() -> bool:
    return False


@dataclass
class Budget:
    """How far ``receding`` iterates: at most ``steps`` accepted steps; ``converge`` False
    (real-time iteration): stop at the first line search that finds no step, True: also stop
    when the stage converges; ``deadline()`` True stops it (checked after a failed backward
    pass, and with ``converge`` after every step and failed line search)."""

    steps: int
    converge: bool = True
    deadline: Callable[[], bool] = field(default=_never)


@dataclass
class Iteration:
    """What ``receding`` ends with: the iterate, the last gains, the regularization,
    the accepted steps and why it stopped (step | no_step | indefinite | converged | budget |
    max_iter)."""

    cur: Iterate
    K: np.ndarray
    mu: float
    steps: int
    status: str


def receding(step: Callable[[Iterate, float], Step], cur: Iterate, K: np.ndarray, mu: float,
             s: DDPSettings, budget: Budget) -> Iteration:
    """DDP iterations from ``cur`` (gains ``K``, regularization ``mu``) by ``step(cur, mu)``
    within ``budget``; the barrier stays where ``step`` has it."""
    its, status = 0, "no_step"
    while its < budget.steps:
        st = step(cur, mu)
        if st.K is None:
            mu = reg_increase(mu, s)
            status = "indefinite"
            if mu > s.reg_max or budget.deadline():
                mu = min(mu, s.reg_max)
                break
            continue
        mu_used = mu
        K = st.K
        if st.trial is None:
            mu = reg_increase(mu, s)
            status = "no_step"
            if mu > s.reg_max or not budget.converge or budget.deadline():
                mu = min(mu, s.reg_max)
                break
            continue
        rel = (cur.cost - st.trial.cost) / max(1e-12, abs(cur.cost))
        done = stage_converged(st.dv1, cur.cost, rel, s)
        cur, its = st.trial, its + 1
        mu = reg_after_step(mu, st.alpha, s)
        status = "step"
        if budget.converge:
            if done:
                lower = undamp(mu_used, s)
                if lower is None:
                    status = "converged"
                    break
                mu = lower
            if budget.deadline():
                status = "budget"
                break
            if its >= budget.steps:
                status = "max_iter"
    return Iteration(cur, K, mu, its, status)


def shift_plan(X: np.ndarray, V: np.ndarray, Kf: np.ndarray,
               k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plan moved ``k`` nodes ahead: node j of the result is node j + k of the plan; nodes
    past the end repeat the last state, control and gain."""
    N = len(V)
    k = max(0, k)
    ix = np.minimum(np.arange(N + 1) + k, N)
    iu = np.minimum(np.arange(N) + k, N - 1)
    return X[ix].copy(), V[iu].copy(), Kf[iu].copy()
