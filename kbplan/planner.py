"""The planning API: one problem, any backend, a Result.

    from kbplan import load_scenario, plan
    result = plan(load_scenario("scenarios/paper_static_obstacles.yaml"), backend="ddp")

A backend is named ``ddp`` or ``ipopt``, optionally with a variant after a colon:
``ddp:fixed`` / ``ddp:shrink`` (barrier schedule) and ``ipopt:dae`` / ``ipopt:dae_index1`` /
``ipopt:baumgarte`` (transcription). Without a variant the scenario's setting is used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from kbplan.crane.model import CraneModel
from kbplan.io.result import Result, make_result
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Scenario, crane_model
from kbplan.solvers import BACKENDS, parse_backend, run_backend

if TYPE_CHECKING:
    from kbplan.sim.execute import Simulation

__all__ = ["BACKENDS", "build_model", "compare", "execute", "parse_backend", "plan",
           "run_backend"]


def build_model(scenario: Scenario) -> CraneModel:
    """The crane model of a scenario (dynamics, kinematics, constraints): a CraneModel."""
    return crane_model(scenario)


def plan(scenario: Scenario, backend: str = "ddp",
         progress: Callable[[dict], None] | None = None) -> Result:
    """Plan with one backend; the Result the CLI writes to HDF5."""
    problem = build_problem(scenario)
    return make_result(problem, [run_backend(problem, backend, progress)])


def compare(scenario: Scenario, backends: list[str],
            progress: Callable[[str, dict], None] | None = None) -> Result:
    """Run several backends on one problem (built once); one Result with a run each."""
    for b in backends:
        parse_backend(b)
    problem = build_problem(scenario)
    runs = []
    for b in backends:
        cb = (lambda row, b=b: progress(b, row)) if progress else None
        runs.append(run_backend(problem, b, cb))
    return make_result(problem, runs)


def execute(result: Result, problem: Problem,
            executed: dict[str, list[Simulation]] | None = None) -> dict[str, list[Simulation]]:
    """Execute every run of ``result`` on the continuous crane, as ``kbplan solve`` does after
    planning: the per-step model error (``metric_model_error_max_m``, added to the run) and
    the scenario's verify cases (``executed``: those already run, by run name). Returns run
    name -> its simulations (for :func:`kbplan.io.result.write_simulations`)."""
    from kbplan.sim.verify import model_error, run_verify

    sims: dict[str, list[Simulation]] = {}
    for r in result.runs:
        if np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u)):
            r.metrics["model_error_max_m"] = float(model_error(problem, r).max())
        done = (executed or {}).get(r.name)
        sims[r.name] = done if done is not None else run_verify(r, problem)
    return sims
