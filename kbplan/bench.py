"""Speed figures (``make bench``): prints, does not judge. Targets are in docs/speed.md.

1. The one-time setup, in a fresh cache (a subprocess): model derivation, code generation and
   compilation of the DDP functions.
2. DDP on the obstacle scenario with the paper's fixed barrier: iterations, solve time (median of
   5), time per iteration split into derivatives, backward pass and forward pass.
3. A second ``kbplan solve`` of each shipped scenario, end to end without plots (warm cache).
4. Time per iteration for N = 50, 100, 200, 400 (the same 5 s horizon, dt = 5 / N).
5. Ipopt's setup and solve times beside DDP's, measured in the same run, and the ratio.
6. Sweeps: throughput of ``kbplan sweep`` with 2 Dask workers against one in-process loop over
   the same cases, and the cost per case beyond planning it (``python -m kbplan.bench sweep``
   runs this section alone).
7. Replanning in the loop (``kbplan mpc``, rti, period 0.1 s) on the obstacle scenario with RK4:
   median, p99 and max time per cycle, overruns, beside the offline solve time, with the load.
   ``python -m kbplan.bench mpc`` runs this part alone.
8. DDP on the executable scenario (RK4, first-order hold, rate bounds; target 0.1 s);
   ``python -m kbplan.bench executable`` runs this part alone.

Every figure is repeated (``KBPLAN_BENCH_REPEATS``, default 5) and printed as its median with
the minimum and maximum over the repeats and the 1-minute load average while it was measured
(``repeat`` / ``summarize`` / ``Spread``: use them for new sections too), so a loaded run is
visible. ``python -m kbplan.bench SECTION ...`` runs only the named sections (``SECTIONS``).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from kbplan.solvers.ddp import DDPSolver

STATIC = "scenarios/paper_static_obstacles.yaml"
COMPARISON = "scenarios/paper_ipopt_comparison.yaml"
EXECUTABLE = "scenarios/static_obstacles_executable.yaml"


#: how many times every figure is measured (``KBPLAN_BENCH_REPEATS``; at least 1)
REPEATS = max(1, int(os.environ.get("KBPLAN_BENCH_REPEATS", "5")))


def load_average() -> float:
    """The 1-minute load average (0.0 where the platform has none)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return 0.0


@dataclass(frozen=True)
class Spread:
    """One figure measured several times: the values, the results they came from, and the
    1-minute load average before and after measuring."""

    values: tuple[float, ...]
    results: tuple[object, ...] = ()
    load: tuple[float, float] = (0.0, 0.0)

    @property
    def median(self) -> float:
        return statistics.median(self.values)

    @property
    def min(self) -> float:
        return min(self.values)

    @property
    def max(self) -> float:
        return max(self.values)

    def quartiles(self) -> tuple[float, float]:
        """(first, third) quartile (the median's for a single value)."""
        q1, _, q3 = np.percentile(self.values, [25, 50, 75])
        return float(q1), float(q3)

    def scaled(self, factor: float) -> Spread:
        """The same figure in other units (or per item: ``factor = 1 / items``)."""
        return Spread(tuple(v * factor for v in self.values), self.results, self.load)

    def fmt(self, unit: str = "ms", digits: int = 2, load: bool = True) -> str:
        """``5.17 ms (5.01-5.40, 5 runs, load 1.9)``: the median, the range, how many values,
        the load average while measuring (the larger of before and after). ``unit`` ``ms``
        or ``us`` scales seconds; any other unit prints the values as they are."""
        k = {"ms": 1e3, "us": 1e6}.get(unit, 1.0)
        f = f"{{:.{digits}f}}"
        head = f"{f.format(k * self.median)} {unit}".rstrip()
        if len(self.values) == 1:
            rng = "1 run"
        else:
            rng = (f"{f.format(k * self.min)}-{f.format(k * self.max)}, "
                   f"{len(self.values)} runs")
        tail = f", load {max(self.load):.1f}" if load else ""
        return f"{head} ({rng}{tail})"


def summarize(values: Iterable[float], results: Iterable[object] = (),
              load: tuple[float, float] | None = None) -> Spread:
    """A Spread of values measured elsewhere (e.g. every cycle's solve time)."""
    vals = tuple(float(v) for v in values)
    if not vals:
        raise ValueError("summarize: no values")
    la = load_average()
    return Spread(vals, tuple(results), load if load is not None else (la, la))


def repeat(f: Callable[[], object], n: int | None = None,
           key: Callable[[Any], float] | None = None, warmup: int = 0) -> Spread:
    """Call ``f`` ``n`` times (default ``REPEATS``, after ``warmup`` unmeasured calls). The
    figure of each call is ``key(result)`` (e.g. ``lambda r: r.solve_time_s``), or without
    ``key`` the wall-clock seconds of the call; the results are kept in ``Spread.results``."""
    n = REPEATS if n is None else n
    for _ in range(warmup):
        f()
    load0 = load_average()
    vals, results = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        r = f()
        dt = time.perf_counter() - t0
        vals.append(dt if key is None else float(key(r)))
        results.append(r)
    return Spread(tuple(vals), tuple(results), (load0, load_average()))


def load_line() -> str:
    """``load average 6.40 / 6.96 / 6.32 (1 / 5 / 15 min) on 2 cores``"""
    try:
        la = os.getloadavg()
        return (f"load average {la[0]:.2f} / {la[1]:.2f} / {la[2]:.2f} (1 / 5 / 15 min) "
                f"on {os.cpu_count()} cores")
    except OSError:
        return f"load average unknown, {os.cpu_count()} cores"


def _timeit(f: Callable[[], object], n: int = 50) -> Spread:
    """Mean seconds per call of ``f`` over ``n`` calls, measured ``REPEATS`` times."""
    f()

    def batch() -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t0) / n

    return repeat(batch, key=float)


def _pass_times(solver: DDPSolver, X: np.ndarray, V: np.ndarray, w: np.ndarray,
                n: int) -> tuple[Spread, Spread]:
    """(derivatives + backward pass, one rollout) in seconds, at the trajectory (X, V)."""
    t_b = _timeit(lambda: solver.backward(X, V, w, 0.0), n)
    Kf, d, _, _ = solver.backward(X, V, w, 0.0)
    return t_b, _timeit(lambda: solver.rollout(X, V, Kf, d, 1.0, w), n)


def _derivatives_only(solver: DDPSolver, X: np.ndarray, V: np.ndarray,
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
    t_deriv = _timeit(_derivatives_only(solver, X, V, w), 20)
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
    t_deriv = _timeit(_derivatives_only(solver, X, V, w), 20)
    t_rec = _timeit(_recursion_only(solver, X, V, w), 20)
    t_fused, t_roll = _pass_times(solver, X, V, w, 20)
    calls = 1e3 * (t_fused.median + trials * t_roll.median)
    print(f"  per iteration: derivatives {t_deriv.fmt(load=False)} (one thread), backward "
          f"recursion {t_rec.fmt(load=False)} (both in one call, as the solver makes it: "
          f"{t_fused.fmt(load=False)}), rollout "
          f"{t_roll.fmt(load=False)} x {trials:.2f} trials; compiled calls {calls:.2f} ms of "
          f"{per_it_ms:.2f} ms per iteration")


def second_solve() -> None:
    print("second `kbplan solve` end to end, no plots (warm cache; target <= 2 s):")
    exe = Path(sys.executable).with_name("kbplan")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "kbplan"]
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


def mpc_timing() -> None:
    """The closed loop's cycle times: Sec. 4.2 with RK4 (both horizons), then the executable
    scenario as `kbplan mpc` runs it (shrinking horizon, its own model and cost)."""
    _mpc_timing(STATIC, ["task.integrator=rk4"], ("shrink", "recede"))
    _mpc_timing(EXECUTABLE, [], ("shrink",))


def _mpc_timing(path: str, overrides: list[str], horizons: tuple[str, ...]) -> None:
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.sim.mpc import MPCSettings, run_mpc
    from kbplan.solvers import ddp

    sc = load_scenario(path, overrides)
    prob = build_problem(sc)
    offs = repeat(lambda: ddp.solve(prob), key=lambda r: r.solve_time_s)
    offline = offs.results[0]
    offline.name = "ddp"
    per_it = summarize([r.solve_time_s / max(r.iterations, 1) for r in offs.results],
                       load=offs.load)
    print(f"replanning in the loop, {sc.name} ({prob.dynamics_tag}, state {prob.nx}), rti, "
          f"period 0.1 s ({load_line()}):")
    print(f"  offline DDP solve: {offs.fmt('s', 3)} ({offline.iterations} iterations, "
          f"{per_it.fmt(load=False)} each, {sc.solver.ddp.threads} thread(s); the cycles run on "
          "one)")
    for horizon in horizons:
        runs = repeat(lambda h=horizon: run_mpc(prob, offline, MPCSettings(horizon=h)),
                      key=lambda m: m.timing()["solve_time_median_s"])
        tms = [m.timing() for m in runs.results]
        p99 = summarize([t["solve_time_p99_s"] for t in tms], load=runs.load)
        mx = summarize([t["solve_time_max_s"] for t in tms], load=runs.load)
        over = summarize([t["overruns"] for t in tms], load=runs.load)
        err = summarize([100 * m.sim.metrics["terminal_error_m"] for m in runs.results])
        print(f"  {horizon} horizon, {int(tms[0]['cycles'])} cycles, {len(tms)} run(s) (load "
              f"{max(runs.load):.1f}); per cycle:")
        print(f"    median {runs.fmt(load=False)}, p99 {p99.fmt(load=False)}, max "
              f"{mx.fmt(load=False)}; overruns {over.fmt('', 0, load=False)}; terminal error "
              f"{err.fmt('cm', load=False)}")


#: the time columns of a sweep row the bench splits a case's cost with
TIMES = ("setup_time_s", "solve_time_s", "backend_time_s", "execute_time_s", "verify_time_s",
         "case_time_s")
#: exit classes of a row whose case was planned (a backend ran and its times are in the row)
PLANNED = ("solved", "unsolved")


def planned_rows(rows: Iterable[dict]) -> list[dict]:
    """The rows of cases that were planned, by their exit class (not by whether a time column
    is filled: a CSV cell is a string, and "0.0" is as truthy as any)."""
    return [r for r in rows if r.get("exit_class") in PLANNED]


def sweep_throughput(path: str = "scenarios/sweeps/goal_grid.yaml", n: int | None = None,
                     workers: int = 2) -> None:
    """The first ``n`` cases of a sweep (default: all 62 valid ones of goal_grid; fewer leave
    the start and the last case a larger share): an in-process loop of the case function against
    ``kbplan sweep`` on a LocalCluster (both after warm-up; the cluster's start-up apart),
    alternated ``REPEATS`` times so that a change of load hits both alike."""
    import csv
    import dataclasses

    from kbplan.sweep import load_sweep, run_case, run_sweep
    from kbplan.sweep.case import warm_case

    sw = load_sweep(path)
    sw = dataclasses.replace(sw, cases=sw.valid[:n])  # every valid case by default
    what = "every valid case" if n is None or n >= len(sw.valid) else "the first"
    print(f"sweep: {what} ({len(sw.cases)}) of {path} ({load_line()})")
    warm_case(sw.cases[0].scenario_yaml, sw.backends[0])

    cpu_loop: list[float] = []  # CPU time per case of each loop
    cpu_client: list[float] = []  # of this process per case, in each sweep

    def loop() -> list[dict]:
        c0 = time.process_time()
        rows = [run_case(c.scenario_yaml, b).row for c in sw.cases for b in sw.backends]
        cpu_loop.append((time.process_time() - c0) / len(rows))
        return rows

    def sweep() -> tuple[float, float, float, list[dict], int]:
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            marks: list[float] = []
            rep = run_sweep(sw, Path(tmp) / "out", workers=workers,
                            progress=lambda row, counts: marks.append(time.process_time()))
            t_all = time.perf_counter() - t1
            cpu_client.append((marks[-1] - marks[0]) / max(len(marks) - 1, 1))
            with open(rep.table, newline="") as f:
                srows = list(csv.DictReader(f))
        return (rep.counts.ended - rep.counts.started, t_all, rep.warm_s, srows,
                sum(int(r["compiled"]) for r in srows))

    loops, sweeps = [], []
    load0 = load_average()
    for _ in range(REPEATS):
        loops.append(repeat(loop, n=1))
        sweeps.append(sweep())
    load = (load0, load_average())
    t_loop = summarize([s.values[0] for s in loops], load=load)
    all_rows = [r for s in loops for r in s.results[0]]
    n_rows = len(all_rows) // len(loops)
    rows = planned_rows(all_rows)

    def per_case(rs: list[dict], f: Callable[[dict], float]) -> Spread:
        return summarize([f({k: float(r[k]) for k in TIMES}) for r in rs])

    def ms(x: Spread) -> str:
        return x.fmt("ms", 0, load=False)

    # everything a case costs beyond the backend's solve, apart from the executions it asks
    # for (verify cases); its parts: setup (problem, backend), the run's checks (metrics,
    # coal), the model error, the rest (scenario text, result file, row)
    solve = per_case(rows, lambda r: r["solve_time_s"])
    verify = per_case(rows, lambda r: r["verify_time_s"])
    over = per_case(rows, lambda r: r["case_time_s"] - r["solve_time_s"] - r["verify_time_s"])
    setup = per_case(rows, lambda r: r["setup_time_s"])
    checks = per_case(rows, lambda r: r["backend_time_s"] - r["setup_time_s"]
                      - r["solve_time_s"])
    merr = per_case(rows, lambda r: r["execute_time_s"] - r["verify_time_s"])
    rest = per_case(rows, lambda r: r["case_time_s"] - r["backend_time_s"]
                    - r["execute_time_s"])
    print(f"  in-process loop: {t_loop.fmt('s')}, "
          f"{summarize([n_rows / t for t in t_loop.values]).fmt('cases/s', load=False)}")
    print(f"  per case (medians over the {len(rows)} planned rows of {len(all_rows)}, "
          f"{len(loops)} loop(s)): solve {ms(solve)}; verify cases "
          f"executed {ms(verify)}; overhead beyond the solve and the verify cases "
          f"{ms(over)} (target <= 50 ms): setup {ms(setup)}, the run's checks (metrics, "
          f"coal) {ms(checks)}, model error {ms(merr)}, scenario text, result file and row "
          f"{ms(rest)}")
    t_sweep = summarize([s[0] for s in sweeps], load=load)
    t_all = summarize([s[1] for s in sweeps], load=load)
    warm = summarize([s[2] for s in sweeps], load=load)
    n_srows = len(sweeps[0][3])
    srows = planned_rows(r for s in sweeps for r in s[3])
    sw_solve = statistics.mean(float(r["solve_time_s"]) for r in srows)
    sw_verify = statistics.mean(float(r["verify_time_s"]) for r in srows)
    sw_case = statistics.mean(float(r["case_time_s"]) for r in srows)
    worker_case = t_sweep.scaled(workers / n_srows)
    rate = summarize([n_srows / t for t in t_sweep.values])
    print(f"  kbplan sweep, {workers} workers: {t_sweep.fmt('s')} from the first submission to "
          f"the last row, {rate.fmt('cases/s', load=False)}; "
          f"{t_all.fmt('s', 1, load=False)} with cluster start and warm-up "
          f"({warm.fmt('s', 1, load=False)}); every row compiled "
          f"{max(s[4] for s in sweeps)} libraries")
    ratio = summarize([a / b for a, b in zip(t_loop.values, t_sweep.values, strict=True)])
    print(f"  throughput: {ratio.fmt('x', load=False)} the in-process loop (target >= 1.7x)")
    # wall x workers / cases is a mean per case: set it against the cases' means
    wc = worker_case.median
    print(f"  per case on a worker (means over the {len(srows)} planned rows of "
          f"{sum(len(s[3]) for s in sweeps)}, {len(sweeps)} sweep(s)): solve "
          f"{1e3 * sw_solve:.0f} ms, verify cases "
          f"executed {1e3 * sw_verify:.0f} ms; worker time per case (wall x workers / cases) "
          f"{worker_case.fmt('ms', 0, load=False)}: overhead beyond the solve and "
          f"the verify cases {1e3 * (wc - sw_solve - sw_verify):.0f} ms (target <= 50 ms), of "
          f"which {1e3 * (wc - sw_case):.0f} ms Dask and the table")
    # on a machine shared with other sessions (Linux shares CPU between sessions, not
    # processes), wall times cannot show the speed-up: the CPU time each case costs can
    cl = statistics.median(cpu_loop)
    cw = statistics.mean(float(r["case_cpu_s"]) for r in srows)
    cc = statistics.median(cpu_client)
    print(f"  CPU time per case: in-process loop {1e3 * cl:.0f} ms; sweep: worker "
          f"{1e3 * cw:.0f} ms + this process (scheduler, client, table) {1e3 * cc:.0f} ms; on "
          f"{workers} idle cores that allows {workers * cl / (cw + cc):.2f}x the loop's "
          "throughput")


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


#: the sections of ``make bench`` in order; ``python -m kbplan.bench NAME ...`` runs some
SECTIONS: dict[str, Callable[[], object]] = {
    "setup": first_setup,
    "ddp": ddp_breakdown,
    "whole_crane": whole_crane,
    "solve": second_solve,
    "scaling": scaling,
    "ipopt": ipopt_beside,
    "mpc": mpc_timing,
    "sweep": sweep_throughput,
    "executable": executable,
}


def main(argv: list[str] | None = None) -> int:
    names = sys.argv[1:] if argv is None else argv
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"unknown section {unknown[0]!r}; sections: {', '.join(SECTIONS)}",
              file=sys.stderr)
        return 2
    print(f"kbplan bench on {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
          f"{REPEATS} run(s) of every figure (KBPLAN_BENCH_REPEATS), median (min-max); "
          f"{load_line()}")
    for name in names or SECTIONS:
        SECTIONS[name]()
    print(f"done; {load_line()}")
    return 0


# --- the constrained optimum against other solvers (docs/optimum.md) ----------------------

#: A and B of docs/optimum.md
OPTIMUM_CASES = {"A": STATIC, "B": EXECUTABLE}


def _crocoddyl_models(prob: Any, w_ref: list[np.ndarray]) -> tuple[list, Any]:
    """Crocoddyl action models of ``prob`` on kbplan's own compiled step and cost (the same
    functions DDP uses, called zero-copy through their buffers; decisions normalized), the
    runtime parameters read from ``w_ref[0]`` (so a barrier stage changes them in place)."""
    import casadi as ca
    import crocoddyl

    from kbplan.solvers.ddp import _Buffered

    c, N = prob.compiled, prob.N
    def dense(f: ca.Function) -> _Buffered:  # the Jacobians come sparse
        args = [ca.MX.sym(f"a{i}", f.sparsity_in(i)) for i in range(f.n_in())]
        return _Buffered(ca.Function(f.name() + "_dense", args,
                                     [ca.densify(o) for o in f.call(args)]))

    step, step_jac = dense(prob.step_function), dense(prob.step_jac_function)
    stage, derivs = _Buffered(c["stage"]), _Buffered(c["stage_derivs"])
    term = _Buffered(c["terminal_derivs"])
    p, sc, scale = prob.model.p, prob.step_c, prob.v_scale
    times = prob.stage_times()

    class Stage(crocoddyl.ActionModelAbstract):  # type: ignore[misc]
        def __init__(self, t: float, terminal: bool) -> None:
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(prob.nx),
                                                   prob.nv)
            self.t, self.terminal = np.array([t]), terminal

        def calc(self, data: Any, x: np.ndarray, u: np.ndarray | None = None) -> None:
            w = w_ref[0]
            if self.terminal or u is None:
                data.cost = float(term(x, w, self.t)[0][0])
                return
            data.xnext[:] = step(x, u * scale, p, sc)[0]
            data.cost = float(stage(x, u, w, self.t)[0][0])

        def calcDiff(self, data: Any, x: np.ndarray,  # noqa: N802
                     u: np.ndarray | None = None) -> None:
            # _Buffered returns an r x c matrix as its (c, r) transpose
            w = w_ref[0]
            if self.terminal or u is None:
                _, lx, lxx = term(x, w, self.t)
                data.Lx[:] = lx
                data.Lxx[:, :] = lxx
                return
            _, At, Bt = step_jac(x, u * scale, p, sc)
            data.Fx[:, :] = At.T
            data.Fu[:, :] = Bt.T * scale[None, :]
            _, lx, lu, lxx, luu, luxt = derivs(x, u, w, self.t)
            data.Lx[:] = lx
            data.Lu[:] = lu
            data.Lxx[:, :] = lxx
            data.Luu[:, :] = luu
            data.Lxu[:, :] = luxt

    return [Stage(times[k], False) for k in range(N)], Stage(times[N], True)


def crocoddyl_solve(prob: Any, barrier: Any, solver_name: str = "FDDP") -> dict:
    """Crocoddyl's DDP or FDDP on kbplan's functions through the same barrier schedule as
    kbplan's DDP (``shrink_barrier`` / ``last_stage``), warm-started from stage to stage, each
    stage solved to Crocoddyl's own stopping test (th_stop 1e-9 on sum |Q_u|^2). Returns the
    plan (planner states, decisions), iterations and solve time."""
    import crocoddyl

    from kbplan.solvers.ddp import last_stage, shrink_barrier

    w_ref = [prob.with_barrier(barrier.omega, barrier.delta)]
    running, terminal = _crocoddyl_models(prob, w_ref)
    problem = crocoddyl.ShootingProblem(prob.z0, running, terminal)
    solver = (crocoddyl.SolverFDDP if solver_name == "FDDP" else crocoddyl.SolverDDP)(problem)
    V0 = prob.start_controls()
    xs = [x for x in prob.rollout(V0)]
    us = [v for v in V0]
    its = 0
    t0 = time.perf_counter()
    omega, delta = barrier.omega, barrier.delta
    while True:
        solver.solve(xs, us, 1000, False, 1e-9)
        its += solver.iter
        xs, us = list(solver.xs), list(solver.us)
        if last_stage(omega, barrier):
            break
        omega, delta = shrink_barrier(omega, delta, barrier)
        w_ref[0] = prob.with_barrier(omega, delta)
    took = time.perf_counter() - t0
    return {"Z": np.array(xs), "V": np.array(us), "iterations": its, "solve_time_s": took,
            "w": w_ref[0]}


def _fatrop(prob: Any) -> tuple[float, float, int] | str:
    """(objective (10), solve time, iterations) of fatrop through CasADi on Ipopt's NLP
    (kbplan's Baumgarte transcription), or why it cannot run."""
    import casadi as ca

    from kbplan.solvers import ipopt as ib

    if not ca.has_nlpsol("fatrop"):
        return "CasADi has no fatrop plugin"
    try:
        nlp = ib.build_nlp(prob, "baumgarte")
        solver = ca.nlpsol("fatrop_bench", "fatrop", nlp.nlp,
                           {"structure_detection": "auto", "print_time": False,
                            "equality": [bool(lo == hi) for lo, hi in zip(
                                np.ravel(nlp.lbg), np.ravel(nlp.ubg), strict=True)],
                            "fatrop": {"print_level": 0, "tol": 1e-6}})
        t0 = time.perf_counter()
        sol = solver(x0=nlp.z0, lbg=nlp.lbg, ubg=nlp.ubg)
        took = time.perf_counter() - t0
        X, V, _ = nlp.unpack(np.asarray(sol["x"]).ravel())
        Xf, U = prob.controls(X, V)
        return prob.cost_without_barrier(Xf, U), took, int(solver.stats().get("iter_count", -1))
    except Exception as e:  # noqa: BLE001 - a peer's failure is reported, not raised
        return f"fatrop failed: {type(e).__name__}: {str(e).splitlines()[0][:120]}"


def machine_line() -> str:
    """``2026-12-25, Intel(R) Xeon(R) ... (2 cores)``: the date and the CPU model."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {model}, {os.cpu_count()} cores"


def optimum() -> None:
    """The constrained optimum on A (paper_static_obstacles) and B (the executable scenario):
    kbplan's DDP in the interior mode and in the paper's mode, Ipopt, and when installed
    Crocoddyl (FDDP and DDP on kbplan's functions, the same interior schedule) and fatrop;
    objective (10), its gap to the best, KKT residual of DDP-type plans, iterations, solve
    time, speed ratio against kbplan interior, and the floor (one iteration's derivative
    evaluations x iterations)."""
    from kbplan import load_scenario
    from kbplan.ocp.kkt import kkt_residual
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers import ddp, ipopt
    from kbplan.solvers.ddp import DDPSolver

    print(f"the constrained optimum ({machine_line()}; {load_line()}):")
    try:
        import crocoddyl  # noqa: F401
        peers = True
    except ImportError:
        peers = False
        print("  Crocoddyl not installed (pip install -e .[peers]): its rows are left out")
    for case, path in OPTIMUM_CASES.items():
        sc = load_scenario(path)
        prob = build_problem(sc)
        rows: list[tuple[str, float, float, int, float | None, str]] = []
        interior = sc.barrier.model_copy(update={"schedule": "interior"})
        floor = None
        for label, b in (("kbplan DDP interior", interior),
                         ("kbplan DDP paper", sc.barrier.model_copy(
                             update={"schedule": "paper"}))):
            runs = repeat(lambda b=b, prob=prob: ddp.solve(prob, b.schedule),
                          key=lambda r: r.solve_time_s, warmup=1)
            r = runs.results[0]
            if floor is None:
                solver = DDPSolver(prob)
                Z, V = prob.decisions(r.x, r.u)
                t_d = _timeit(_derivatives_only(solver, Z, V, prob.w), 20)
                floor = t_d.median
            rows.append((label, r.cost, runs.median, r.iterations, floor * r.iterations,
                         f"KKT stat.rel {r.metrics['kkt_stationarity_rel']:.1e}, compl "
                         f"{r.metrics['kkt_complementarity']:.0e}, primal "
                         f"{r.metrics['kkt_primal']:.0e}"
                         + ("" if r.feasible else f"; VIOLATES {r.violations[0]}")))
        if peers:
            for name in ("FDDP", "DDP"):
                res = [crocoddyl_solve(prob, interior, name) for _ in range(max(1, REPEATS // 2))]
                t = statistics.median(x["solve_time_s"] for x in res)
                x = res[0]
                Xf, U = prob.controls(x["Z"], x["V"])
                k = kkt_residual(prob, x["Z"], x["V"], x["w"])
                from kbplan.ocp.evaluate import make_run
                run = make_run(prob, "crocoddyl", "", Xf, U, status="converged", message="",
                               iterations=x["iterations"], solve_time_s=t, setup_time_s=0.0,
                               history={})
                rows.append((f"Crocoddyl {name} interior", run.cost, t, x["iterations"],
                             floor * x["iterations"],
                             f"KKT stat.rel {k.stationarity_rel:.1e}, primal {k.primal:.0e}"
                             + ("" if run.feasible else f"; VIOLATES {run.violations[0]}")))
        ip = ipopt.solve(prob, sc.solver.ipopt.formulation)
        rows.append((f"Ipopt ({sc.solver.ipopt.formulation})", ip.cost, ip.solve_time_s,
                     ip.iterations, None, ip.status + ("" if ip.feasible else
                                                       f"; VIOLATES {ip.violations[0]}")))
        fat = _fatrop(prob)
        if isinstance(fat, str):
            print(f"  {case}: fatrop not run: {fat}")
        else:
            rows.append(("fatrop (CasADi, baumgarte)", fat[0], fat[1], fat[2], None, ""))
        best = min(r[1] for r in rows if not r[0].startswith("kbplan"))
        ref = rows[0][2]
        print(f"  {case} = {Path(path).name} (N = {prob.N}, state {prob.nx}); gap to the best "
              f"peer ({best:.5g}); speed ratio = solve time / kbplan interior's")
        print(f"    {'solver':28s} {'objective':>10s} {'gap':>8s} {'solve s':>9s} {'ratio':>7s} "
              f"{'iter':>5s} {'floor s':>8s}  notes")
        for label, cost, t, its, fl, note in rows:
            fls = f"{fl:8.4f}" if fl is not None else f"{'-':>8s}"
            print(f"    {label:28s} {cost:10.5f} {100 * (cost - best) / best:+7.2f}% {t:9.4f} "
                  f"{t / ref:6.2f}x {its:5d} {fls}  {note}")


SECTIONS["optimum"] = optimum


if __name__ == "__main__":
    sys.exit(main())
