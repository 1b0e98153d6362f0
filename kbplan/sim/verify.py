"""Verification of a plan by execution: the scenario's ``verify:`` cases, the per-step model
error, and the status rule (solved = the plan and every verify case keep every hard
constraint)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem
from kbplan.sim.execute import (
    SimSettings,
    Simulation,
    plant_intervals,
    plant_parameters,
    points,
)


def verify_settings(problem: Problem) -> list[SimSettings]:
    """The scenario's verify cases as simulation settings."""
    return [SimSettings(feedback=c.feedback, mass_scale=c.mass_scale, cable_scale=c.cable_scale,
                        delay_s=c.delay_s, dt=c.dt, saturate=c.saturate, predict=c.predict,
                        goal_tolerance=c.goal_tolerance, name=c.name or "")
            for c in problem.scenario.verify]


def run_verify(run: Run, problem: Problem) -> list[Simulation]:
    """Execute ``run`` under every verify case of its scenario (each feedback law designed
    once about the plan, for every case that uses it)."""
    from kbplan.sim.execute import simulate

    laws: dict = {}
    return [simulate(run, problem, s, laws) for s in verify_settings(problem)]


def _no_time() -> float:
    """The clock of a verify case's closed loop: every cycle takes no time, so none overruns
    its period and the case is the same on any machine under any load (the controller's
    latency is the case's delay; its real-time budget is ``kbplan mpc``'s to measure)."""
    return 0.0


def run_verify_mpc(run: Run, problem: Problem, first: tuple[str, ...] = (),
                   stop_at_failure: bool = False, goal: str = "plan") -> list[Simulation]:
    """Execute ``run`` under every verify case of its scenario with the closed loop of
    ``kbplan mpc`` instead of the case's feedback (``kbplan.sim.mpc.run_mpc``, its default
    settings: one DDP iteration every 0.1 s from the measured state, predicted over the
    case's delay; timed by ``_no_time``): the case's payload mass, cable length, delay, plant
    step, saturation, end stops and goal tolerance; each simulation named as its case, in the cases'
    order. The cases named in ``first`` run first (each closed loop is independent of the
    others: the order changes no number); ``stop_at_failure``: none runs after the first that
    breaks a constraint (its list is then shorter, that case among them). ``goal``: how the
    controller holds the goal (``kbplan.sim.mpc.GOALS``)."""
    from kbplan.sim.mpc import MPCSettings, run_mpc

    cases = verify_settings(problem)
    done: dict[int, Simulation] = {}
    for i in sorted(range(len(cases)), key=lambda i: cases[i].name not in first):
        c = cases[i]
        ms = MPCSettings(mass_scale=c.mass_scale, cable_scale=c.cable_scale,
                         delay_s=c.delay_s, dt=c.dt, saturate=c.saturate, stop=c.stop,
                         goal_tolerance=c.goal_tolerance, name=c.name, goal=goal)
        sim = run_mpc(problem, run, ms, clock=_no_time).sim  # named by ms, as the case
        sim.settings = replace(c, feedback="mpc", predict=c.delay_s > 0)  # as executed
        if goal == "soft":  # how the closed loop held the goal (``kbplan mpc --goal soft``)
            sim.metrics["mpc_soft_goal"] = 1.0
        done[i] = sim
        if stop_at_failure and not sim.feasible:
            break
    return [done[i] for i in sorted(done)]


def verified(run: Run, sims: list[Simulation]) -> bool:
    """Solved: the plan converged and keeps every hard constraint, and so does every executed
    verify case."""
    return run.ok and all(s.feasible for s in sims)


#: the reference step of the per-step model error, s: RK4 at 20 ms (5 steps per 0.1 s interval,
#: the controls held or linear over it as the plan applies them) agrees with RK4 at 1 ms far
#: below the errors it measures, at a fraction of the cost, so every plan gets it, a sweep
#: once per case (the comparison: docs/execution.md, the model error per step)
MODEL_ERROR_DT = 2e-2


def model_error_step(plan_dt: float) -> float:
    """The reference step of the model error for a plan of step ``plan_dt``, s: the largest
    step <= ``MODEL_ERROR_DT`` that divides it."""
    return plan_dt / max(1, math.ceil(plan_dt / MODEL_ERROR_DT - 1e-9))


def model_error(problem: Problem, run: Run, dt: float | None = None) -> np.ndarray:
    """Per-step model error (N,), m: from each planned state x_k, the continuous crane (RK4 at
    ``dt``; default the largest step <= ``MODEL_ERROR_DT`` that divides the plan's dt) under
    the plan's controls over the step (u_k held, or with first-order hold linear from u_k to
    u_{k+1}), against the planned payload at k + 1."""
    n = round(problem.dt / (model_error_step(problem.dt) if dt is None else dt))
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
    pay = points("payload", ends[:, sym.Q_PART], p)
    return np.linalg.norm(pay - run.payload[1:], axis=1)
