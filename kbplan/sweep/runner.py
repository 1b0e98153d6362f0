"""Running a sweep on Dask distributed: warm-up, submission, the growing table, Ctrl-C.

By default a LocalCluster on this machine with one single-threaded worker process per core;
with ``scheduler`` an existing cluster (``tcp://host:8786``). Before any case is submitted,
every compiled library the cases need is built in this process (one case per kind of
structure, for one iteration, :func:`kbplan.sweep.case.warm_case`) and then loaded on one
worker of each machine, then on the rest, so no worker compiles in the middle of a sweep; each
row records how many libraries its case compiled (``compiled``, 0 when warm-up did its job).

A case that raises is a row with its message; a worker that dies while running a case is
retried once (the scheduler's ``allowed-failures``), then the case is a row of class ``lost``;
rows are written as they arrive, so Ctrl-C (or a crash) keeps every finished case, and a rerun
into the same folder skips every (scenario hash, backend) the table already has.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kbplan import codegen
from kbplan.errors import KbplanError
from kbplan.sweep.case import CaseOutcome, case_file, run_case, structure_key, warm_case
from kbplan.sweep.spec import Case, Sweep
from kbplan.sweep.table import Table

TABLE = "table.csv"
FIGURE = "summary.png"


@dataclass
class Counts:
    total: int  # rows this run will add
    done: int = 0
    failed: int = 0  # rows whose exit class is not "solved"
    started: float = field(default_factory=time.perf_counter)
    ended: float | None = None

    @property
    def rate(self) -> float:
        """Cases per second from the first submission to the last row (or now)."""
        dt = (self.ended or time.perf_counter()) - self.started
        return self.done / dt if dt > 0 and self.done else 0.0


@dataclass
class SweepReport:
    out: Path
    table: Path
    figure: Path | None
    cases: int  # (case, backend) pairs of the sweep
    skipped: int  # already in the table
    counts: Counts
    interrupted: bool
    wall_s: float
    warm_s: float
    warm_compiled: int
    workers: int
    by_class: dict[str, int]


def _log_quiet() -> None:
    for name in ("distributed", "distributed.nanny", "distributed.scheduler",
                 "distributed.worker", "distributed.core", "distributed.http"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _warm_on_workers(client: Any, reps: list[tuple[str, str]]) -> None:
    """Load (compiling only where a machine has no cache yet) on one worker per machine first,
    then on the others, so two workers of one machine never compile the same library."""
    info = client.scheduler_info(n_workers=-1)["workers"] if _takes_n_workers(client) \
        else client.scheduler_info()["workers"]
    by_host: dict[str, list[str]] = {}
    for addr, w in info.items():
        by_host.setdefault(w.get("host", addr), []).append(addr)
    first = [v[0] for v in by_host.values()]
    rest = [a for v in by_host.values() for a in v[1:]]
    for group in (first, rest):
        # as tasks pinned to each worker (in its task thread: the worker keeps answering the
        # scheduler's heartbeats while it compiles)
        futs = [client.submit(_warm_many, reps, WORKER_THREADS, workers=[a],
                              allow_other_workers=False,
                              pure=False, key=f"kbplan-warm-{a}") for a in group]
        client.gather(futs)


def _takes_n_workers(client: Any) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


#: DDP's threads per case on a sweep's worker: one single-threaded worker runs per core, so
#: a second thread would only compete with the other workers (the same numbers on any count)
WORKER_THREADS = 1


def _warm_many(reps: list[tuple[str, str]], threads: int | None = None) -> int:
    return sum(warm_case(y, b, threads) for y, b in reps)


def _start(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    import dask
    from distributed import Client, LocalCluster

    _log_quiet()
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except OSError as err:
            raise KbplanError(f"--scheduler {scheduler}: cannot connect ({err})") from None
    n = workers or os.cpu_count() or 1
    # Ctrl-C in a terminal reaches every process of its group: the workers ignore it (they
    # inherit the ignored SIGINT; a restarted one gets it from the plugin), and this process
    # alone stops the sweep, keeping what has finished
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # two cases per worker (saturation 2.0): the next one waits on the worker, so no
        # worker idles while the scheduler answers; a case that waited on a worker that died
        # is submitted again (_run_on_dask), so only the case it was running counts the
        # death; no statistical profiler sampling the case's thread (it costs the worker CPU
        # time per case); glibc left to its own heap trimming (Dask's nanny sets
        # MALLOC_TRIM_THRESHOLD_ to 64 KiB, which returns freed memory to the system after
        # every case's arrays), the thread counts of numeric libraries still 1; the workers
        # use this process's compile cache. The figures behind these: docs/sweeps.md
        environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ",
                                                    {}).items()
                   if k != "MALLOC_TRIM_THRESHOLD_"}
        environ["KBPLAN_CACHE"] = str(codegen.cache_dir())  # this process's compile cache
        with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                              "distributed.scheduler.worker-saturation": 2.0,
                              "distributed.worker.profile.enabled": False,
                              "distributed.nanny.pre-spawn-environ": environ}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    from kbplan.sweep._plugin import WorkerSetup

    client.register_plugin(WorkerSetup(), name="kbplan-worker-setup")
    return client, cluster



def run_sweep(sweep: Sweep, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False,
              progress: Callable[[dict, Counts], None] | None = None,
              log: Callable[[str], None] = lambda s: None,
              case_function: Callable[..., CaseOutcome] = run_case) -> SweepReport:
    """Run every (case, backend) of ``sweep`` not yet in ``out``/table.csv; see the module doc.

    ``workers`` = 0 runs the cases in this process, one after the other (no Dask).
    ``case_function`` is what a worker calls per case (default :func:`run_case`):
    ``(scenario_yaml, backend)`` in this process, with ``threads=WORKER_THREADS`` on Dask.
    """
    t_start = time.perf_counter()
    out = Path(out)
    table_path = out / TABLE
    if resume and not table_path.exists():
        raise KbplanError(f"--resume: {table_path} does not exist; nothing to resume")
    (out / "cases").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(sweep.source, out / "sweep.yaml")
    table = Table(table_path, sweep.fields)
    pairs = [(c, b) for c in sweep.cases for b in sweep.backends]
    todo = _todo(pairs, table.keys())
    skipped = len(pairs) - len(todo)
    counts = Counts(len(todo))
    if skipped:
        log(f"{skipped} of {len(pairs)} cases already in {table_path}: skipped")
    guard = _AtomicRows()
    record = _Recorder(out, table, counts, progress, guard)
    interrupted, warm_s, warm_compiled, n_workers = _run_all(
        todo, record, counts, table, guard, scheduler, workers, case_function, log)
    wall = time.perf_counter() - t_start
    figure = None
    if table.rows:
        from kbplan.sweep.figure import summary_figure

        figure = summary_figure(table_path, sweep.fields, out / FIGURE, title=sweep.name)
    by_class: dict[str, int] = {}
    for r in table.rows:
        by_class[r.get("exit_class", "")] = by_class.get(r.get("exit_class", ""), 0) + 1
    return SweepReport(out, table_path, figure, len(pairs), skipped, counts, interrupted, wall,
                       warm_s, warm_compiled, n_workers, by_class)


def _todo(pairs: list[tuple[Case, str]], done: set) -> list[tuple[Case, str]]:
    """The (case, backend) pairs not in the table yet, each once."""
    todo: list[tuple[Case, str]] = []
    seen: set[tuple[str, str]] = set()
    for c, b in pairs:
        if (c.hash, b) in done or (c.hash, b) in seen:
            continue
        seen.add((c.hash, b))
        todo.append((c, b))
    return todo


class _Recorder:
    """Records a case's row (its result file under cases/, the table line, the counters)
    whole: Ctrl-C waits until the row is complete (``guard``)."""

    def __init__(self, out: Path, table: Table, counts: Counts,
                 progress: Callable[[dict, Counts], None] | None, guard: _AtomicRows) -> None:
        self.out, self.table, self.counts = out, table, counts
        self.progress, self.guard = progress, guard

    def __call__(self, case: Case, backend: str, outcome: CaseOutcome | None,
                 row: dict) -> None:
        with self.guard:
            self._record(case, backend, outcome, row)

    def _record(self, case: Case, backend: str, outcome: CaseOutcome | None,
                row: dict) -> None:
        full: dict[str, Any] = {"case": case.index, "hash": case.hash, "backend": backend,
                                **case.values, **row}
        if outcome is not None and outcome.h5 is not None:
            name = case_file(case.hash, backend)
            tmp = self.out / "cases" / f".{name}.tmp"
            tmp.write_bytes(outcome.h5)
            os.replace(tmp, self.out / "cases" / name)
            full["file"] = f"cases/{name}"
        self.table.append(full)
        self.counts.done += 1
        self.counts.failed += full.get("exit_class") != "solved"
        if self.progress:
            self.progress(full, self.counts)


def _run_all(todo: list[tuple[Case, str]], record: _Recorder, counts: Counts, table: Table,
             guard: _AtomicRows, scheduler: str | None, workers: int | None,
             case_function: Callable[..., CaseOutcome],
             log: Callable[[str], None]) -> tuple[bool, float, int, int]:
    """Record the invalid cases, warm up, run the rest (here or on Dask), close the table and
    the cluster: (interrupted, warm-up seconds, libraries it compiled, workers)."""
    interrupted = False
    warm_s, warm_compiled, n_workers = 0.0, 0, 0
    client = cluster = None
    try:
        for c, b in [t for t in todo if t[0].error]:
            record(c, b, None, {"exit_class": "invalid", "exit_code": 1, "error": c.error})
        runnable = [t for t in todo if not t[0].error]
        if runnable:
            reps: dict[str, tuple[str, str]] = {}
            for c, b in runnable:
                reps.setdefault(structure_key(c.scenario_yaml, b), (c.scenario_yaml, b))
            t0 = time.perf_counter()
            log(f"warm-up: {len(reps)} kind(s) of case; compiling what the cache lacks")
            warm_compiled = _warm_many(list(reps.values()))
            if workers == 0:
                warm_s = time.perf_counter() - t0
                _run_here(runnable, case_function, record, counts)
            else:
                client, cluster = _start(scheduler, workers)
                n_workers = len(client.scheduler_info()["workers"])
                if n_workers == 0:
                    client.wait_for_workers(1, timeout=60)
                    n_workers = len(client.scheduler_info()["workers"])
                _warm_on_workers(client, list(reps.values()))
                warm_s = time.perf_counter() - t0
                log(f"{n_workers} worker(s) ready after {warm_s:.1f} s")
                interrupted = _run_on_dask(client, runnable, case_function, record, counts)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        guard.restore()
        counts.ended = time.perf_counter()
        table.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return interrupted, warm_s, warm_compiled, n_workers


def _run_here(runnable: list[tuple[Case, str]], case_function: Callable[..., CaseOutcome],
              record: _Recorder, counts: Counts) -> None:
    """The cases in this process, one after the other; Ctrl-C inside a solver stops here."""
    counts.started = time.perf_counter()
    for c, b in runnable:
        o = case_function(c.scenario_yaml, b)
        if o.row.get("exit_class") == "interrupted":  # Ctrl-C inside the solver
            raise KeyboardInterrupt
        record(c, b, o, o.row)


class _AtomicRows:
    """While a row is being recorded (result file, table line, counters), Ctrl-C waits until
    it is complete; outside that it raises KeyboardInterrupt at once, as usual."""

    def __init__(self) -> None:
        self.inside = False
        self.pending = False
        self.previous: Any = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)

    def _handler(self, signum: int, frame: Any) -> None:
        if self.inside:
            self.pending = True
            return
        raise KeyboardInterrupt

    def __enter__(self) -> None:
        self.inside = True

    def __exit__(self, *exc: object) -> None:
        self.inside = False
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def restore(self) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            self.previous = None


#: the event topic of a case's start on a worker (``_note_start``)
STARTED = "kbplan-case-started"
#: at most this many submissions of one case (its own retry by the scheduler apart)
MAX_SUBMISSIONS = 4


def _note_start(case_function: Callable[..., CaseOutcome], scenario_yaml: str,
                backend: str) -> CaseOutcome:
    """On a worker: tell the scheduler this case begins (event ``STARTED`` with the task's
    key), then run it on ``WORKER_THREADS``."""
    from distributed import get_worker

    worker = get_worker()
    worker.log_event(STARTED, worker.get_current_task())
    return case_function(scenario_yaml, backend, threads=WORKER_THREADS)


def _run_on_dask(client: Any, runnable: list[tuple[Case, str]],
                 case_function: Callable[..., CaseOutcome],
                 record: Callable[[Case, str, CaseOutcome | None, dict], None],
                 counts: Counts) -> bool:
    """Submit every case, record rows as they complete; True when interrupted (Ctrl-C)."""
    from distributed import as_completed

    run = _DaskRun(client, case_function, record)
    for c, b in runnable:
        run.submit(c, b)
    counts.started = time.perf_counter()
    run.completed = as_completed(list(run.futures))
    try:
        for fut in run.completed:
            run.handle(fut)
    except KeyboardInterrupt:
        run.keep_finished()
        client.cancel([f for f in run.futures if f.key not in run.handled])
        return True
    return False


class _DaskRun:
    """The cases of one sweep on Dask: their keys (the first submission and any after a dead
    worker), their futures, and what became of each."""

    def __init__(self, client: Any, case_function: Callable[..., CaseOutcome],
                 record: Callable[[Case, str, CaseOutcome | None, dict], None]) -> None:
        self.client, self.case_function, self.record = client, case_function, record
        self.by_key: dict[str, tuple[Case, str]] = {}
        self.keys_of: dict[tuple[str, str], list[str]] = {}  # the first, resubmissions
        self.futures: list[Any] = []
        self.handled: set[str] = set()
        self.completed: Any = None  # as_completed over the futures, resubmissions added
        self.run_id = uuid.uuid4().hex[:8]  # this run's keys: an earlier run's events differ

    def submit(self, c: Case, b: str) -> Any:
        keys = self.keys_of.setdefault((c.hash, b), [])
        key = f"kbplan-case-{c.hash}-{b}-{self.run_id}" + (f"-again{len(keys)}" if keys else "")
        keys.append(key)
        self.by_key[key] = (c, b)
        fut = self.client.submit(_note_start, self.case_function, c.scenario_yaml, b, key=key)
        self.futures.append(fut)
        return fut

    def starts(self, c: Case, b: str) -> int:
        """How often a worker began this case (``_note_start``'s events, every key of it)."""
        mine = set(self.keys_of[(c.hash, b)])
        return sum(1 for _, k in self.client.get_events(STARTED) if k in mine)

    def handle(self, fut: Any) -> None:
        from distributed.client import FutureCancelledError

        try:
            from distributed import KilledWorker
        except ImportError:  # pragma: no cover - older distributed
            from distributed.scheduler import KilledWorker

        self.handled.add(fut.key)
        c, b = self.by_key[fut.key]
        try:
            o = fut.result()
        except FutureCancelledError:
            return
        except KilledWorker:
            # the scheduler counts a death against every case assigned to the worker, the one
            # waiting behind the running one too (two per worker: no idle gap between cases);
            # a case that had not begun twice is submitted again, up to MAX_SUBMISSIONS
            if self.starts(c, b) < 2 and len(self.keys_of[(c.hash, b)]) < MAX_SUBMISSIONS:
                self.completed.add(self.submit(c, b))
                return
            self.record(c, b, None, {"exit_class": "lost", "error": "the worker died while "
                                     "running this case, twice (it was retried once)"})
            return
        except Exception as err:  # noqa: BLE001 - infrastructure, not the case
            self.record(c, b, None, {"exit_class": "error",
                                     "error": f"{type(err).__name__}: {err}"})
            return
        self.record(c, b, o, o.row)

    def keep_finished(self) -> None:
        """After Ctrl-C: record every case that finished but was not handled yet."""
        for fut in self.futures:
            if fut.key not in self.handled and fut.status == "finished":
                try:
                    o = fut.result(timeout=5)
                except Exception:  # noqa: BLE001
                    continue
                if o.row.get("exit_class") != "interrupted":
                    self.handled.add(fut.key)
                    c, b = self.by_key[fut.key]
                    self.record(c, b, o, o.row)
