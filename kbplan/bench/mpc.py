"""The bench's closed-loop section: ``kbplan mpc``'s time per cycle."""

from __future__ import annotations

from kbplan.bench._measure import EXECUTABLE, STATIC, load_line, repeat, summarize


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

