"""The bench's optimum section: the constrained optimum against other solvers
(docs/optimum.md)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from kbplan.bench._measure import (
    EXECUTABLE,
    REPEATS,
    STATIC,
    load_line,
    machine_line,
    repeat,
    time_per_call,
)
from kbplan.bench.ddp import derivatives_only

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


def optimum() -> None:
    """The constrained optimum on A (paper_static_obstacles) and B (the executable scenario):
    kbplan's DDP in the interior mode and in the paper's mode, Ipopt, and when installed
    Crocoddyl (FDDP and DDP on kbplan's functions, the same interior schedule) and fatrop;
    objective (10), its gap to the best, KKT residual of DDP-type plans, iterations, solve
    time, speed ratio against kbplan interior, and the floor (one iteration's derivative
    evaluations x iterations)."""
    from kbplan import load_scenario
    from kbplan.ocp.problem import build_problem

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
        interior = sc.barrier.model_copy(update={"schedule": "interior"})
        rows, floor = _kbplan_rows(sc, prob, interior)
        if peers:
            rows += _crocoddyl_rows(prob, interior, floor)
        from kbplan.solvers import ipopt

        ip = ipopt.solve(prob, sc.solver.ipopt.formulation)
        rows.append((f"Ipopt ({sc.solver.ipopt.formulation})", ip.cost, ip.solve_time_s,
                     ip.iterations, None, ip.status + ("" if ip.feasible else
                                                       f"; VIOLATES {ip.violations[0]}")))
        fat = _fatrop(prob)
        if isinstance(fat, str):
            print(f"  {case}: fatrop not run: {fat}")
        else:
            rows.append(("fatrop (CasADi, baumgarte)", fat[0], fat[1], fat[2], None, ""))
        _print_rows(case, path, prob, rows)


#: a row of the optimum's table: solver, objective, solve time, iterations, floor, notes
Row = tuple[str, float, float, int, float | None, str]


def _kbplan_rows(sc: Any, prob: Any, interior: Any) -> tuple[list[Row], float]:  # noqa: ANN401
    """kbplan's DDP in the interior and the paper's mode; (the rows, the floor per iteration:
    one iteration's derivative evaluations, s)."""
    from kbplan.solvers import ddp
    from kbplan.solvers.ddp import DDPSolver

    rows: list[Row] = []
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
            t_d = time_per_call(derivatives_only(solver, Z, V, prob.w), 20)
            floor = t_d.median
        rows.append((label, r.cost, runs.median, r.iterations, floor * r.iterations,
                     f"KKT stat.rel {r.metrics['kkt_stationarity_rel']:.1e}, compl "
                     f"{r.metrics['kkt_complementarity']:.0e}, primal "
                     f"{r.metrics['kkt_primal']:.0e}"
                     + ("" if r.feasible else f"; VIOLATES {r.violations[0]}")))
    return rows, floor


def _crocoddyl_rows(prob: Any, interior: Any, floor: float) -> list[Row]:  # noqa: ANN401
    """Crocoddyl's FDDP and DDP on kbplan's functions, the interior schedule."""
    from kbplan.ocp.evaluate import make_run
    from kbplan.ocp.kkt import kkt_residual

    rows: list[Row] = []
    for name in ("FDDP", "DDP"):
        res = [crocoddyl_solve(prob, interior, name) for _ in range(max(1, REPEATS // 2))]
        t = statistics.median(x["solve_time_s"] for x in res)
        x = res[0]
        Xf, U = prob.controls(x["Z"], x["V"])
        k = kkt_residual(prob, x["Z"], x["V"], x["w"])
        run = make_run(prob, "crocoddyl", "", Xf, U, status="converged", message="",
                       iterations=x["iterations"], solve_time_s=t, setup_time_s=0.0,
                       history={})
        rows.append((f"Crocoddyl {name} interior", run.cost, t, x["iterations"],
                     floor * x["iterations"],
                     f"KKT stat.rel {k.stationarity_rel:.1e}, primal {k.primal:.0e}"
                     + ("" if run.feasible else f"; VIOLATES {run.violations[0]}")))
    return rows


def _print_rows(case: str, path: str, prob: Any, rows: list[Row]) -> None:  # noqa: ANN401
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
