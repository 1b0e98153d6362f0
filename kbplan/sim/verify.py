"""Verification of a plan by execution: the scenario's ``verify:`` cases, the per-step model
error, and the status rule (solved = the plan and every verify case keep every hard
constraint)."""

from __future__ import annotations

import math

import numpy as np

from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem
from kbplan.sim.execute import (
    SimSettings,
    Simulation,
    _points,
    plant_intervals,
    plant_parameters,
)


def verify_settings(problem: Problem) -> list[SimSettings]:
    """The scenario's verify cases as simulation settings."""
    return [SimSettings(feedback=c.feedback, mass_scale=c.mass_scale, cable_scale=c.cable_scale,
                        delay_s=c.delay_s, dt=c.dt, saturate=c.saturate, predict=c.predict,
                        goal_tolerance=c.goal_tolerance, name=c.name or "")
            for c in problem.scenario.verify]


def run_verify(run: Run, problem: Problem) -> list[Simulation]:
    """Execute ``run`` under every verify case of its scenario."""
    from kbplan.sim.execute import simulate

    return [simulate(run, problem, s) for s in verify_settings(problem)]


def verified(run: Run, sims: list[Simulation]) -> bool:
    """Solved: the plan converged and keeps every hard constraint, and so does every executed
    verify case."""
    return run.ok and all(s.feasible for s in sims)


#: the reference step of the per-step model error, s: RK4 at 5 ms is the continuous crane to
#: within 6e-9 m of payload position after one planning step on three shipped plans (against RK4
#: at 1 ms and at 0.5 ms; measured: Euler Sec. 4.2 2.8e-10 m, the executable plan 5.3e-9 m,
#: Ipopt Sec. 4.3 4.2e-10 m, while the errors measured are 0.6-62 mm), at a fifth of the cost
MODEL_ERROR_DT = 5e-3


def model_error(problem: Problem, run: Run, dt: float | None = None) -> np.ndarray:
    """Per-step model error (N,), m: from each planned state x_k, the continuous crane (RK4 at
    ``dt``; default the largest step <= ``MODEL_ERROR_DT`` that divides the plan's dt) under
    the plan's controls over the step (u_k held, or with first-order hold linear from u_k to
    u_{k+1}), against the planned payload at k + 1."""
    if dt is None:
        n = max(1, math.ceil(problem.dt / MODEL_ERROR_DT - 1e-9))
    else:
        n = int(round(problem.dt / dt))
    p = plant_parameters(problem)
    c = np.array([problem.dt / n, *problem.model.xi])
    N = problem.N
    ua = np.asarray(run.u[:N], dtype=float)[:, None, :]
    ub = np.asarray(run.u[1:N + 1], dtype=float)[:, None, :] if run.hold == "foh" else ua
    i = np.arange(n)[None, :, None]
    # the controls at the start and end of each fine step, as a loop over i would make them
    Ua = ua + (ub - ua) * i / n
    Ub = ua + (ub - ua) * (i + 1) / n
    ends = plant_intervals(run.x[:N], Ua, Ub, p, c)[:, -1]
    pay = _points("payload", ends[:, :10], p)
    return np.linalg.norm(pay - run.payload[1:], axis=1)
