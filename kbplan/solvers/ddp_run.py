"""What a DDP solve ends with and the Run the ``ddp`` backend makes of it
(``kbplan.solvers.ddp.solve``): the result, the payload-only warm start's barrier, two
solves chained into one history, the plan's goal rows and their multipliers, and the Run
itself (the plan in physical units, its gains, its KKT figures)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kbplan.ocp.evaluate import Run, make_run
from kbplan.ocp.kkt import kkt_residual
from kbplan.ocp.problem import Problem
from kbplan.ocp.scenario import Barrier


@dataclass
class DDPResult:
    """What one DDP solve ends with: the plan (planner coordinates), its gains, why it
    stopped, its counts and history, and the last stage's parameters."""

    X: np.ndarray
    V: np.ndarray
    K: np.ndarray | None
    status: str  # converged | max_iter | failed | interrupted
    message: str
    iterations: int
    solve_time_s: float
    history: dict[str, list[float]] = field(default_factory=dict)
    w: np.ndarray | None = None  # the runtime parameters of the last stage (barrier, goal rows)


def warm_barrier(barrier: Barrier) -> Barrier:
    """The barrier of a payload-only warm start: the solve's own, but ``shrink`` for the
    ``interior`` schedule (the warm start only gives the full solve its first trajectory;
    the full solve starts again at the first omega)."""
    if barrier.schedule == "interior":
        return barrier.model_copy(update={"schedule": "shrink"})
    return barrier


def chained(first: DDPResult, then: DDPResult, note: str) -> DDPResult:
    """``then`` as the continuation of ``first``: their iterations, solve times and histories
    (``first``'s, then ``then``'s after its start row) summed, ``note`` added to its
    message."""
    then.iterations += first.iterations
    then.solve_time_s += first.solve_time_s
    then.history = {k: first.history[k] + then.history[k][1:] for k in then.history}
    then.message += note
    return then


def goal_residual(problem: Problem, X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The goal rows c(x_N) of a trajectory of a problem with them (``task.goal_constraint``).
    They read no obstacle slot: the graph without obstacle rows (quick to build) on w's base
    part is the same function."""
    return np.asarray(problem.base_symbolic["goal"](X[-1], problem.base_part(w))).ravel()


def goal_multipliers(problem: Problem, X: np.ndarray, w: np.ndarray
                     ) -> tuple[np.ndarray, float] | None:
    """The goal rows' multipliers at a plan solved under ``w``: the augmented Lagrangian's
    first-order estimate lam + rho c(x_N) (at a solution of its subproblem the plan is
    stationary for cost + lam*^T c), and the penalty rho it was solved with. None without
    goal rows."""
    if not problem.has_slot("goal_lam"):
        return None
    lam, rho = problem.goal_multipliers(w)
    return lam + rho * goal_residual(problem, X, w), rho


def run_of(problem: Problem, res: DDPResult, setup: float, barrier: Barrier) -> Run:
    """The backend's Run of a DDP result (the plan in physical units, its gains, its checks)."""
    X, U = problem.controls(res.X, res.V)
    gains = None if res.K is None else problem.physical_gains(res.K)
    run = make_run(problem, "ddp", f"baumgarte-{problem.dynamics_tag}", X, U,
                   status=res.status, message=res.message, iterations=res.iterations,
                   solve_time_s=res.solve_time_s, setup_time_s=setup, history=res.history,
                   gains=gains)
    run.metrics["barrier_schedule_shrink"] = float(barrier.schedule == "shrink")
    if res.w is not None and np.all(np.isfinite(res.X)) and np.all(np.isfinite(res.V)):
        run.metrics.update(kkt_residual(problem, res.X, res.V, res.w).metrics())
        duals = goal_multipliers(problem, res.X, res.w)
        if duals is not None:
            run.goal_lam, run.goal_rho = duals
    return run
