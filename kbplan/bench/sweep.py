"""The bench's sweep section: ``kbplan sweep``'s throughput against an in-process loop, and
the cost per case beyond planning it."""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from kbplan.bench._measure import REPEATS, Spread, load_average, load_line, repeat, summarize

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
    import dataclasses

    from kbplan.sweep import load_sweep
    from kbplan.sweep.case import warm_case

    sw = load_sweep(path)
    sw = dataclasses.replace(sw, cases=sw.valid[:n])  # every valid case by default
    what = "every valid case" if n is None or n >= len(sw.valid) else "the first"
    print(f"sweep: {what} ({len(sw.cases)}) of {path} ({load_line()})")
    warm_case(sw.cases[0].scenario_yaml, sw.backends[0])

    cpu_loop: list[float] = []  # CPU time per case of each loop
    cpu_client: list[float] = []  # of this process per case, in each sweep
    loops, sweeps = [], []
    load0 = load_average()
    for _ in range(REPEATS):
        loops.append(repeat(lambda: _loop(sw, cpu_loop), n=1))
        sweeps.append(_sweep(sw, workers, cpu_client))
    load = (load0, load_average())
    t_loop = _print_loop(loops, load)
    _print_sweep(sweeps, t_loop, load, workers)
    _print_cpu(sweeps, cpu_loop, cpu_client, workers)


def _loop(sw: Any, cpu_loop: list[float]) -> list[dict]:  # noqa: ANN401  (a Sweep)
    """Every case of ``sw`` in this process; its CPU time per case appended to ``cpu_loop``."""
    from kbplan.sweep import run_case

    c0 = time.process_time()
    rows = [run_case(c.scenario_yaml, b).row for c in sw.cases for b in sw.backends]
    cpu_loop.append((time.process_time() - c0) / len(rows))
    return rows


def _sweep(sw: Any, workers: int,  # noqa: ANN401  (a Sweep)
           cpu_client: list[float]) -> tuple[float, float, float, list[dict], int]:
    """``kbplan sweep`` of ``sw`` on ``workers``: (seconds from the first submission to the
    last row, with the cluster's start and warm-up, the warm-up, the rows, libraries compiled);
    this process's CPU time per case appended to ``cpu_client``."""
    import csv

    from kbplan.sweep import run_sweep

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


def _per_case(rs: list[dict], f: Callable[[dict], float]) -> Spread:
    return summarize([f({k: float(r[k]) for k in TIMES}) for r in rs])


def _ms(x: Spread) -> str:
    return x.fmt("ms", 0, load=False)


def _print_loop(loops: list[Spread], load: tuple[float, float]) -> Spread:
    """The in-process loops' time and what a case costs beyond its solve; the loops' time."""
    t_loop = summarize([s.values[0] for s in loops], load=load)
    all_rows = [r for s in loops for r in s.results[0]]
    n_rows = len(all_rows) // len(loops)
    rows = planned_rows(all_rows)
    # everything a case costs beyond the backend's solve, apart from the executions it asks
    # for (verify cases); its parts: setup (problem, backend), the run's checks (metrics,
    # coal), the model error, the rest (scenario text, result file, row)
    solve = _per_case(rows, lambda r: r["solve_time_s"])
    verify = _per_case(rows, lambda r: r["verify_time_s"])
    over = _per_case(rows, lambda r: r["case_time_s"] - r["solve_time_s"] - r["verify_time_s"])
    setup = _per_case(rows, lambda r: r["setup_time_s"])
    checks = _per_case(rows, lambda r: r["backend_time_s"] - r["setup_time_s"]
                       - r["solve_time_s"])
    merr = _per_case(rows, lambda r: r["execute_time_s"] - r["verify_time_s"])
    rest = _per_case(rows, lambda r: r["case_time_s"] - r["backend_time_s"]
                     - r["execute_time_s"])
    print(f"  in-process loop: {t_loop.fmt('s')}, "
          f"{summarize([n_rows / t for t in t_loop.values]).fmt('cases/s', load=False)}")
    print(f"  per case (medians over the {len(rows)} planned rows of {len(all_rows)}, "
          f"{len(loops)} loop(s)): solve {_ms(solve)}; verify cases "
          f"executed {_ms(verify)}; overhead beyond the solve and the verify cases "
          f"{_ms(over)} (target <= 50 ms): setup {_ms(setup)}, the run's checks (metrics, "
          f"coal) {_ms(checks)}, model error {_ms(merr)}, scenario text, result file and row "
          f"{_ms(rest)}")
    return t_loop


def _print_sweep(sweeps: list[tuple], t_loop: Spread, load: tuple[float, float],
                 workers: int) -> None:
    """The sweeps' time, throughput against the loop, and a worker's cost per case."""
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


def _print_cpu(sweeps: list[tuple], cpu_loop: list[float], cpu_client: list[float],
               workers: int) -> None:
    """CPU time per case in the loop and on the sweep. On a machine shared with other work
    (Linux shares CPU between sessions, not processes) wall times cannot show the speed-up;
    the CPU time each case costs can."""
    srows = planned_rows(r for s in sweeps for r in s[3])
    cl = statistics.median(cpu_loop)
    cw = statistics.mean(float(r["case_cpu_s"]) for r in srows)
    cc = statistics.median(cpu_client)
    print(f"  CPU time per case: in-process loop {1e3 * cl:.0f} ms; sweep: worker "
          f"{1e3 * cw:.0f} ms + this process (scheduler, client, table) {1e3 * cc:.0f} ms; on "
          f"{workers} idle cores that allows {workers * cl / (cw + cc):.2f}x the loop's "
          "throughput")
