"""The bench's DDP sections: the one-time setup, where an iteration's time goes, a second
``kbplan solve``, the scaling with N, Ipopt beside DDP, the executable and whole-crane
scenarios."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kbplan.bench._measure import (
    COMPARISON,
    EXECUTABLE,
    STATIC,
    Spread,
    load_average,
    repeat,
    summarize,
    time_per_call,
)

if TYPE_CHECKING:
    from kbplan.solvers.ddp import DDPSolver


def _pass_times(solver: DDPSolver, X: np.ndarray, V: np.ndarray, w: np.ndarray,
                n: int) -> tuple[Spread, Spread]:
    """(derivatives + backward pass, one rollout) in seconds, at the trajectory (X, V)."""
    t_b = time_per_call(lambda: solver.backward(X, V, w, 0.0), n)
    Kf, d, _, _ = solver.backward(X, V, w, 0.0)
    return t_b, time_per_call(lambda: solver.rollout(X, V, Kf, d, 1.0, w), n)


def derivatives_only(solver: DDPSolver, X: np.ndarray, V: np.ndarray,
                      w: np.ndarray) -> Callable[[], object]:
    """A zero-copy call of the horizon's dynamics and cost derivatives alone (as in the fused
    iteration function), to split its time from the backward recursion's."""
    import casadi as ca

    from kbplan.solvers.ddp import _Buffered

    N, prob = solver.N, solver.prob
    Xs, Vs = ca.MX.sym("X", prob.nx, N), ca.MX.sym("V", prob.nv, N)
    ws = ca.MX.sym("w", prob.layout.n)
    Tr = ca.DM(prob.stage_times()[N - 1::-1]).T
    jac_map = prob.step_jac_function.map(N)
    stage_map = prob.compiled["stage_derivs"].map(N)
    outs = [*jac_map(Xs, Vs * ca.repmat(ca.DM(prob.v_scale), 1, N), prob.layout.sym(ws, "p"),
                     ca.DM(prob.step_c))[1:], *stage_map(Xs, Vs, ws, Tr)[1:]]
    f = _Buffered(ca.Function("derivatives", [Xs, Vs, ws], [ca.densify(o) for o in outs]))
    Xr, Vr = X[-2::-1].copy(), V[::-1].copy()
    return lambda: f(Xr, Vr, w)


def first_setup() -> None:
    code = (
        "import time; t0 = time.perf_counter()\n"
        "from kbplan import load_scenario\n"
        "from kbplan.ocp.problem import build_problem\n"
        "from kbplan.solvers.ddp import DDPSolver\n"
        "from kbplan.crane.model import _dynamics\n"
        "import kbplan.codegen as cg\n"
        "t1 = time.perf_counter(); _dynamics(); t2 = time.perf_counter()\n"
        f"p = build_problem(load_scenario('{STATIC}'))\n"
        "s = DDPSolver(p); t3 = time.perf_counter()\n"
        "print(f'{t1 - t0:.4f} {t2 - t1:.4f} {cg.stats[\"codegen_s\"]:.4f} "
        "{cg.stats[\"compile_s\"]:.4f} {t3 - t0:.4f}')\n"
    )

    def once() -> tuple[float, ...]:
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "KBPLAN_CACHE": tmp}
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                 text=True, check=True).stdout.split()
        return tuple(float(v) for v in out)

    runs = repeat(once, key=lambda r: r[-1])
    cols = [summarize([r[i] for r in runs.results], load=runs.load) for i in range(4)]
    imp, build, gen, comp = (c.fmt("s", 2 if i != 1 else 3, load=False)
                             for i, c in enumerate(cols))
    print("one-time setup (fresh cache each run, Euler; median (min-max)):")
    print(f"  imports {imp}, symbolic model {build}, code generation {gen}, gcc {comp}")
    print(f"  total {runs.fmt('s')}   (target <= 30 s)")


def ddp_breakdown(path: str = STATIC) -> float:
    from kbplan import load_scenario
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers.ddp import DDPSolver

    sc = load_scenario(path, ["barrier.schedule=fixed"])
    prob = build_problem(sc)
    solver = DDPSolver(prob)
    runs = repeat(solver.solve, key=lambda r: r.solve_time_s)
    res = runs.results[0]
    per_it = summarize([r.solve_time_s / max(r.iterations, 1) for r in runs.results],
                       load=runs.load)
    X, V, w = res.X, res.V, prob.w
    t_deriv = time_per_call(derivatives_only(solver, X, V, w), 20)
    t_fused, t_roll = _pass_times(solver, X, V, w, 20)
    t_back = summarize([f - d for f, d in zip(t_fused.values, t_deriv.values, strict=True)],
                       load=t_fused.load)
    trials = float(np.mean(res.history["trials"][1:])) if res.iterations else 1.0
    print(f"DDP, {sc.name}, fixed barrier (the paper's), N = {prob.N}:")
    print(f"  {res.status} in {res.iterations} iterations; solve {runs.fmt('s', 4)} "
          f"(target <= 0.05 s); per iteration {per_it.fmt()}")
    print(f"  per iteration: derivatives {t_deriv.fmt(load=False)}, backward pass "
          f"{t_back.fmt(load=False)}, forward pass {t_roll.fmt(load=False)} per trial x "
          f"{trials:.2f} trials = {1e3 * t_roll.median * trials:.2f} ms")
    return runs.median


def executable() -> None:
    """DDP on the executable scenario as shipped (``REPEATS`` solves), as ``kbplan solve``
    runs it (the DDP backend's ``solve``: its settings, warm start or not)."""
    from kbplan import load_scenario
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers import ddp

    prob = build_problem(load_scenario(EXECUTABLE))
    runs = repeat(lambda: ddp.solve(prob), key=lambda r: r.solve_time_s, warmup=1)
    run = runs.results[0]
    per_it = summarize([r.solve_time_s / max(r.iterations, 1) for r in runs.results],
                       load=runs.load)
    threads = prob.scenario.solver.ddp.threads
    print(f"DDP, {prob.scenario.name} (state {prob.nx}, {prob.dynamics_tag}), N = {prob.N}, "
          f"{threads} thread(s) for the stages' derivatives:")
    print(f"  {run.status} in {run.iterations} iterations; solve {runs.fmt('s', 4)} "
          f"(target <= 0.1 s); per iteration {per_it.fmt(load=False)}")
    solver = ddp.DDPSolver(prob)
    X, V = prob.decisions(run.x, run.u)
    trials = np.asarray(run.history["trials"][1:], dtype=float)
    _iteration_split(solver, X, V, float(trials.mean()) if trials.size else 1.0,
                     1e3 * per_it.median)


def _recursion_only(solver: DDPSolver, X: np.ndarray, V: np.ndarray,
                    w: np.ndarray) -> Callable[[], object]:
    """A zero-copy call of the compiled backward recursion alone (as in the fused iteration
    function), on the derivatives at (X, V)."""
    import casadi as ca

    from kbplan.solvers.ddp import _Buffered, backward_step

    D = solver.derivatives(X, V, w)
    N = solver.N
    step = backward_step(solver.prob)

    def cols(a: np.ndarray) -> np.ndarray:  # (N, r, c) in reverse time -> r x (c N) columns
        return np.hstack(list(a[::-1]))

    args = [D.lfx, D.lfxx, cols(D.A), cols(D.B), D.scale, D.lx[::-1].T, D.lu[::-1].T,
            cols(D.lxx), cols(D.luu), cols(D.lux), np.zeros(1)]
    ins = [ca.MX.sym(f"a{i}", *np.atleast_2d(a.T).T.shape) for i, a in enumerate(args)]
    f = _Buffered(ca.Function("recursion", ins, step.mapaccum("backward", N, 2)(*ins)))
    # _Buffered takes the transposed (column-major) layout of every matrix
    flat = [np.ascontiguousarray(np.asarray(a).T) for a in args]
    return lambda: f(*flat)


def _iteration_split(solver: DDPSolver, X: np.ndarray, V: np.ndarray, trials: float,
                     per_it_ms: float) -> None:
    """Where one iteration's time goes, at the solution (X, V), each compiled piece timed on
    its own: the horizon's derivatives (step Jacobians and cost), the backward recursion, the
    rollouts (per trial x ``trials``, the mean number per iteration), against the measured
    time per iteration (the rest: Python, backward passes without a step, barrier stages)."""
    w = solver.prob.w
    t_deriv = time_per_call(derivatives_only(solver, X, V, w), 20)
    t_rec = time_per_call(_recursion_only(solver, X, V, w), 20)
    t_fused, t_roll = _pass_times(solver, X, V, w, 20)
    calls = 1e3 * (t_fused.median + trials * t_roll.median)
    print(f"  per iteration: derivatives {t_deriv.fmt(load=False)} (one thread), backward "
          f"recursion {t_rec.fmt(load=False)} (both in one call, as the solver makes it: "
          f"{t_fused.fmt(load=False)}), rollout "
          f"{t_roll.fmt(load=False)} x {trials:.2f} trials; compiled calls {calls:.2f} ms of "
          f"{per_it_ms:.2f} ms per iteration")


def _kbplan() -> list[str]:
    """The command that runs kbplan beside this Python (its console script, else ``-m``)."""
    exe = Path(sys.executable).with_name("kbplan")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "kbplan"]


def second_solve() -> None:
    print("second `kbplan solve` end to end, no plots (warm cache; target <= 2 s):")
    cmd = _kbplan()
    with tempfile.TemporaryDirectory() as tmp:
        for f in sorted(Path("scenarios").glob("*.yaml")):
            args = [*cmd, "solve", str(f), "--no-plots", "--quiet", "--force",
                    "--out", f"{tmp}/r.h5"]
            runs = repeat(lambda a=args: subprocess.run(a, capture_output=True).returncode,
                          warmup=1)
            codes = sorted(set(runs.results))
            print(f"  {f.name}: {runs.fmt('s')} (exit {', '.join(map(str, codes))})")


def scaling() -> None:
    from kbplan import load_scenario
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers.ddp import DDPSolver

    print("time per iteration against N (5 s horizon, dt = 5/N, fixed barrier):")
    for N in (50, 100, 200, 400):
        sc = load_scenario(STATIC, [f"task.dt={5.0 / N}", "barrier.schedule=fixed"])
        prob = build_problem(sc)
        solver = DDPSolver(prob)
        runs = repeat(solver.solve, key=lambda r: r.solve_time_s / max(r.iterations, 1))
        res = runs.results[0]
        t_b, t_r = _pass_times(solver, res.X, res.V, prob.w, 5)
        print(f"  N = {N:4d}: {runs.fmt()} per iteration ({res.iterations} iterations, "
              f"{res.status}); derivatives + backward {t_b.fmt(load=False)}, one rollout "
              f"{t_r.fmt(load=False)}")


def ipopt_beside(ddp_static: float = 0.0) -> None:
    from kbplan import load_scenario
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers import run_backend

    print("Ipopt (DAE, the paper's comparison) beside DDP, measured in this run:")
    for path in (STATIC, COMPARISON):
        prob = build_problem(load_scenario(path))
        ddp = repeat(lambda p=prob: run_backend(p, "ddp"), key=lambda r: r.solve_time_s)
        try:
            ip = repeat(lambda p=prob: run_backend(p, "ipopt"), key=lambda r: r.solve_time_s)
        except ImportError as err:
            print(f"  ipopt not available: {err}")
            return
        d0, i0 = ddp.results[0], ip.results[0]
        ratio = summarize([i / d for i, d in zip(ip.values, ddp.values, strict=True)],
                          load=ip.load)
        print(f"  {Path(path).stem}: ddp ({d0.formulation}, schedule "
              f"{prob.scenario.barrier.schedule}) setup {d0.setup_time_s:.2f} s, solve "
              f"{ddp.fmt('s', 3)}; ipopt ({i0.formulation}) setup {i0.setup_time_s:.2f} s, "
              f"solve {ip.fmt('s', 3)}, {i0.status}; ipopt/ddp solve time "
              f"{ratio.fmt('x', 0, load=False)}")


def whole_crane(path: str = "scenarios/paper_static_obstacles_whole_crane.yaml") -> None:
    """Sec. 4.2 with the whole crane kept clear of three spheres and the ground (issue 10)."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.solvers.ddp import solve as ddp_solve

    sc = load_scenario(path)
    prob = build_problem(sc)
    runs = repeat(lambda: ddp_solve(prob), key=lambda r: r.solve_time_s, warmup=1)
    run = runs.results[-1]
    n_rows = int(prob.symbolic["g"].size1_out(0))
    cp = run.clearance_parts
    print(f"DDP, {sc.name} (whole crane, 3 spheres, ground; {n_rows} inequality rows per stage):")
    print(f"  {run.status} in {run.iterations} iterations (warm start included); solve "
          f"{runs.fmt('s', 4)} (target <= 0.15 s); verified least "
          f"clearance {float(np.nanmin(cp.values)):.4f} m (coal, 10 ms; the column's foot on "
          "the ground aside)")


#: the workspace tasks of the fresh-process figure (``fresh_tasks``): seed, how many, and
#: their horizons (1.5 x each task's sway-limited move time, at least 5 s)
FRESH_SEED, FRESH_COUNT, FRESH_FACTOR = 2026, 12, 1.5


#: what one process of ``fresh_tasks`` runs: load a task and time plan -> verify
_PLAN_VERIFY = """import sys, time
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.planner import plan_verified
t0 = time.perf_counter()
v = plan_verified(build_problem(load_scenario(sys.argv[1])), "ddp")
print(time.perf_counter() - t0, int(v.ok))
"""


def fresh_tasks() -> None:
    """New workspace tasks, each in a new process (as a user runs a task of their own: the
    compile cache warm, the task's structures never met by that process): plan -> verify
    timed inside the process (``plan_verified``, the first solve of the task's obstacle mix
    included), and ``kbplan solve`` timed as a whole process (start-up and the result file
    too)."""
    from kbplan.workspace import TaskSpace, generate_tasks, write_tasks

    print(f"a new task in a new process, {FRESH_COUNT} workspace tasks (seed {FRESH_SEED}, "
          f"horizon {FRESH_FACTOR:g} x the move time, at least 5 s), one process each "
          "(target: solve + verify <= 2 s):")
    cmd = _kbplan()
    inner, walls, kept = [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        tasks = generate_tasks(FRESH_SEED, FRESH_COUNT, TaskSpace(horizon_factor=FRESH_FACTOR))
        paths = write_tasks(tasks, Path(tmp))
        subprocess.run([*cmd, "solve", str(paths[0]), "--no-plots", "--quiet", "--force",
                        "--no-horizon-search", "--out", f"{tmp}/warm.h5"],
                       capture_output=True)  # the cache warm
        load0 = load_average()
        for p in paths:
            out = subprocess.run([sys.executable, "-c", _PLAN_VERIFY, str(p)],
                                 capture_output=True, text=True).stdout.split()
            inner.append(float(out[0]))
            kept += int(out[1])
            t0 = time.perf_counter()
            subprocess.run([*cmd, "solve", str(p), "--no-plots", "--quiet",
                            "--out", f"{tmp}/{p.stem}.h5"], capture_output=True)
            walls.append(time.perf_counter() - t0)
        load = (load0, load_average())
    print(f"  plan -> verify in the new process, per task: "
          f"{Spread(tuple(inner), load=load).fmt('s')}; every case kept: {kept} of "
          f"{len(paths)}")
    whole = Spread(tuple(walls), load=load)
    print(f"  kbplan solve, the whole process, per task: {whole.fmt('s')}")
