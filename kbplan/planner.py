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

from .errors import KbplanError
from .model import CraneModel
from .problem import Problem, build_problem
from .result import Result, Run, make_result, make_run
from .scenario import Scenario

BACKENDS = {"ddp": ("fixed", "shrink"), "ipopt": ("dae", "dae_index1", "baumgarte")}


def parse_backend(spec: str) -> tuple[str, str | None]:
    """'ipopt:dae_index1' -> ('ipopt', 'dae_index1'); raises KbplanError naming what is allowed."""
    name, _, variant = spec.strip().lower().partition(":")
    if name not in BACKENDS:
        raise KbplanError(f"backend {spec!r}: unknown; allowed: "
                          + ", ".join(f"{b}[:{'|'.join(v)}]" for b, v in BACKENDS.items()))
    if variant and variant not in BACKENDS[name]:
        raise KbplanError(f"backend {spec!r}: unknown variant {variant!r}; allowed for {name}: "
                          + ", ".join(BACKENDS[name]))
    return name, variant or None


def build_model(scenario: Scenario) -> CraneModel:
    """The crane model of a scenario (dynamics, kinematics, constraints): a CraneModel."""
    return CraneModel.for_scenario(scenario)


def run_ddp(problem: Problem, schedule: str | None = None,
            progress: Callable[[dict], None] | None = None) -> Run:
    from .ddp import DDPOptions, DDPSolver

    sc = problem.scenario
    s, b = sc.solver.ddp, sc.barrier
    opts = DDPOptions(max_iter=s.max_iter, tol=s.tol, line_search=s.line_search,
                      reg_init=s.reg_init, reg_min=s.reg_min, reg_max=s.reg_max,
                      schedule=schedule or b.schedule, shrink_factor=b.shrink_factor,
                      omega_min=b.omega_min)
    t0 = time.perf_counter()
    solver = DDPSolver(problem, opts)
    warm = None
    if sc.obstacles.cable_points and sc.obstacles.avoid:
        # clearance along the cable is hard to reach from the holding controls: plan with the
        # payload's clearance alone first (the paper's problem), then add the cable points
        obs = sc.obstacles.model_copy(update={"cable_points": 0})
        warm = DDPSolver(build_problem(sc.model_copy(update={"obstacles": obs})), opts)
    setup = problem.setup_time_s + time.perf_counter() - t0
    first = warm.solve(progress=progress) if warm is not None else None
    if first is None:
        res = solver.solve(progress=progress)
    elif first.status == "interrupted":
        res = first
    else:
        res = solver.solve(V0=first.V, progress=progress)
        res.iterations += first.iterations
        res.solve_time_s += first.solve_time_s
        res.history = {k: first.history[k] + res.history[k][1:] for k in res.history}
        res.message += f" (warm start: {first.iterations} iterations without the cable points)"
    U = res.V * problem.u_scale
    gains = None if res.K is None else res.K * problem.u_scale[None, :, None]
    formulation = f"baumgarte-{sc.task.integrator}"
    run = make_run(problem, "ddp", formulation, res.X, U, status=res.status,
                   message=res.message, iterations=res.iterations,
                   solve_time_s=res.solve_time_s, setup_time_s=setup,
                   history=res.history, gains=gains)
    run.metrics["barrier_schedule_shrink"] = float(opts.schedule == "shrink")
    return run


def run_backend(problem: Problem, spec: str,
                progress: Callable[[dict], None] | None = None) -> Run:
    name, variant = parse_backend(spec)
    if name == "ddp":
        run = run_ddp(problem, variant, progress)
    else:
        from .ipopt_backend import run_ipopt

        run = run_ipopt(problem, variant, progress)
    run.spec = spec.strip().lower()
    return run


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
