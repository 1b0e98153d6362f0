"""The planning API: one problem, any backend, a Result.

    from kbplan import load_scenario, plan
    result = plan(load_scenario("scenarios/paper_static_obstacles.yaml"), backend="ddp")

A backend is named ``ddp`` or ``ipopt``, optionally with a variant after a colon:
``ddp:fixed`` / ``ddp:shrink`` (barrier schedule) and ``ipopt:dae`` / ``ipopt:dae_index1`` /
``ipopt:baumgarte`` (transcription). Without a variant the scenario's setting is used.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from kbplan.crane.model import CraneModel
from kbplan.io.result import Result, make_result
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Scenario, crane_model
from kbplan.solvers import BACKENDS, parse_backend, run_backend

if TYPE_CHECKING:
    from kbplan.sim.execute import Simulation
    from kbplan.sim.robust import RobustRound
    from kbplan.verdict import Verdict

__all__ = ["BACKENDS", "Planned", "Verified", "build_model", "compare", "execute",
           "parse_backend", "plan", "plan_run", "plan_verified", "run_backend", "verify_runs"]


def build_model(scenario: Scenario) -> CraneModel:
    """The crane model of a scenario (dynamics, kinematics, constraints): a CraneModel."""
    return crane_model(scenario)


@dataclass
class Planned:
    """One plan as :func:`plan_run` made it: the run, the verify cases it already executed
    (run name -> simulations; None when none were run on the way) and the robust rounds."""

    run: Run
    executed: dict[str, list[Simulation]] | None = None
    rounds: list[RobustRound] = field(default_factory=list)
    fallback: str = ""  # what the ``robust.fallback`` execution found, in words ('' none)


def plan_run(problem: Problem, backend: str = "ddp",
             progress: Callable[[dict], None] | None = None) -> Planned:
    """Plan ``problem`` with one backend as the scenario's ``robust:`` block says: once
    (``method: fixed``, or no verify case), or plan -> verify -> widen the margins of what
    failed -> replan (``tighten``), or margins from the feedback's measured use
    (``headroom``). ``kbplan solve``, the sweep and :func:`plan` all plan through here."""
    sc = problem.scenario
    if sc.robust.method == "fixed" or not sc.verify:
        return Planned(run_backend(problem, backend, progress))
    from kbplan.sim.robust import STEPS, plan_headroom, plan_robust

    def solve(p: Problem) -> Run:
        return run_backend(p, backend, progress)

    run, planned, sims, rounds = (
        plan_robust(problem, solve, sc.robust.rounds)
        if sc.robust.method == "tighten" else plan_headroom(problem, solve))
    run.metrics["robust_rounds"] = float(len(rounds) - 1)
    run.metrics.update({f"robust_{k}": float(getattr(planned.scenario.margins, k))
                        for k in STEPS})  # the kept plan's margins
    sims, said = _fallback(problem, run, sims)
    return Planned(run, {run.name: sims}, rounds, said)


def _fallback(problem: Problem, run: Run, sims: list[Simulation]
              ) -> tuple[list[Simulation], str]:
    """``robust.fallback: mpc``: a plan that keeps its own constraints but whose tracking law
    fails a verify case is executed under every case with the closed loop of ``kbplan mpc``:
    its goal held as the plan holds it (``goal: plan``, when the plan has the goal rows'
    multipliers), then, if a case fails, by the terminal cost alone (``goal: soft``). The
    first controller that keeps every case gives the cases. Returns the cases that stand and
    what was found, in words ('' when nothing was tried)."""
    from kbplan.sim.mpc.settings import MPC_COMMAND
    from kbplan.sim.verify import run_verify_mpc, verified

    if problem.scenario.robust.fallback != "mpc" or not run.ok or verified(run, sims):
        return sims, ""
    t0 = time.perf_counter()
    failed = [s.name for s in sims if not s.feasible]
    goals = ("plan", "soft") if run.goal_lam is not None else ("soft",)
    tried = []
    for goal in goals:
        # the tracker's failures first (the likeliest to fail again), and no case after
        # MPC's first failure: then the tracker's cases stand, and only that failure is named
        mpc = run_verify_mpc(run, problem, first=tuple(failed), stop_at_failure=True,
                             goal=goal)
        how = MPC_COMMAND[goal]
        if all(s.feasible for s in mpc):
            run.metrics.update(mpc_fallback=1.0, mpc_fallback_kept=1.0,
                               mpc_fallback_soft_goal=float(goal == "soft"))
            took = f"({time.perf_counter() - t0:.2f} s)"
            return mpc, (f"the tracking law fails {', '.join(failed)}; executed with replanning "
                         f"every 0.1 s ({how}), every case holds: run the crane so {took}")
        bad = next(s for s in mpc if not s.feasible)
        tried.append(f"({how}) '{bad.name}' fails too: {bad.violations[0]}")
    run.metrics.update(mpc_fallback=1.0, mpc_fallback_kept=0.0)
    took = f"({time.perf_counter() - t0:.2f} s)"
    return sims, (f"the tracking law fails {', '.join(failed)}; executed with replanning "
                  f"{'; '.join(tried)} {took}")


def plan(scenario: Scenario, backend: str = "ddp",
         progress: Callable[[dict], None] | None = None) -> Result:
    """Plan with one backend (through :func:`plan_run`: the scenario's ``robust:`` loop
    included); the Result of the plan alone. :func:`plan_verified` also executes it on the
    continuous crane and judges it, as ``kbplan solve`` does."""
    problem = build_problem(scenario)
    return make_result(problem, [plan_run(problem, backend, progress).run])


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


@dataclass
class Verified:
    """Runs as planned, executed and judged: the Result (every run with its per-step model
    error), each run's executed verify cases (run name -> simulations), the robust rounds,
    and the seconds spent planning and executing."""

    result: Result
    sims: dict[str, list[Simulation]]
    rounds: list[RobustRound] = field(default_factory=list)
    plan_time_s: float = 0.0
    execute_time_s: float = 0.0
    problem: Problem | None = None  # what the runs were planned on
    fallback: str = ""  # what the robust.fallback execution found ('' nothing tried)

    def verdict(self, run: str | None = None) -> Verdict:
        """The verdict in words on one run (default: the first) and its verify cases: which
        case failed, which constraint, by how much, what to change (``kbplan.verdict``)."""
        from kbplan.verdict import verdict

        r = self.result.runs[0] if run is None else self.result.run(run)
        return verdict(self.problem, r, self.sims.get(r.name, []))

    @property
    def ok(self) -> bool:
        """Every run solved: it converged and keeps every hard constraint, and so does each
        of its executed verify cases (``kbplan solve`` exits 0)."""
        from kbplan.sim.verify import verified

        return all(verified(r, self.sims.get(r.name, [])) for r in self.result.runs)

    @property
    def cases(self) -> int:
        """The executed verify cases of every run."""
        return sum(len(v) for v in self.sims.values())


def verify_runs(problem: Problem, runs: list[Run],
                executed: dict[str, list[Simulation]] | None = None,
                scenario_yaml: str | None = None) -> Verified:
    """The Result of ``runs`` on ``problem`` (``make_result``), executed on the continuous
    crane (:func:`execute`; ``executed``: verify cases already run) and judged."""
    # the cases already run are keyed by each run's name as it was planned (a plan is
    # unnamed, ''), and make_result names the runs: carry them over by position
    done = [(executed or {}).get(r.name) for r in runs]
    result = make_result(problem, runs, scenario_yaml)
    executed = {r.name: d for r, d in zip(result.runs, done, strict=True)
                if d is not None}
    for name, ss in executed.items():
        for s in ss:
            s.run_name = name  # the name the result file stores the run under
    t0 = time.perf_counter()
    sims = execute(result, problem, executed)
    return Verified(result, sims, execute_time_s=time.perf_counter() - t0, problem=problem)


def plan_verified(problem: Problem | Scenario, backend: str = "ddp",
                  progress: Callable[[dict], None] | None = None,
                  scenario_yaml: str | None = None) -> Verified:
    """Plan -> verify -> verdict, the pipeline of ``kbplan solve`` and of a sweep's case:
    :func:`plan_run` (the scenario's robust loop included), then :func:`verify_runs`.
    ``problem``: a Problem, or a Scenario to build one of. ``scenario_yaml``: the scenario's
    resolved text, stored as given (see ``make_result``).

        v = plan_verified(load_scenario("paper_static_obstacles"))
        v.ok, v.result, v.sims   # solved?, the Result, the executed verify cases
        print("\n".join(v.verdict().lines()))   # the verdict in words"""
    if isinstance(problem, Scenario):
        problem = build_problem(problem)
    t0 = time.perf_counter()
    planned = plan_run(problem, backend, progress)
    plan_time_s = time.perf_counter() - t0
    out = verify_runs(problem, [planned.run], planned.executed, scenario_yaml)
    out.rounds, out.plan_time_s, out.fallback = planned.rounds, plan_time_s, planned.fallback
    return out
