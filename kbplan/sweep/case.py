"""One case of a sweep, as a worker runs it: plan, execute, encode the result file, make the row.

:func:`run_case` is a plain function of plain data (the resolved scenario text and a backend),
so it runs the same in a Dask worker on another machine as in this process. It goes through
``kbplan solve``'s pipeline (:func:`kbplan.planner.plan_verified`: plan, the per-step model
error and the scenario's verify cases on the continuous crane), takes the row from that
outcome in memory, and returns the result file's bytes (with its simulations) beside the row,
so the machine that collects the table needs no shared folder with the workers. It never
raises for a case: an exception is a row with ``exit_class = error`` and the message.
"""

from __future__ import annotations

import math
import os
import socket
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kbplan import codegen
from kbplan.errors import KbplanError

#: exit classes of a row, and the exit code ``kbplan solve`` gives for the same case
EXIT_CLASSES = {"solved": 0, "unsolved": 3, "invalid": 1, "error": None, "lost": None,
                "interrupted": 130}


@dataclass
class CaseOutcome:
    row: dict[str, Any]
    h5: bytes | None  # the result file's bytes (None when nothing was planned)


def case_file(case_hash: str, backend: str) -> str:
    return f"{case_hash}_{backend.replace(':', '_')}.h5"


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return "local"


def executed_metrics(sims: list[Any]) -> dict[str, Any]:
    """The executed metrics of a run's verify cases, as ``exec_<name>_feasible`` and
    ``exec_<name>_<metric>``; none when the run has none. In the order the result file lists
    them (by name, HDF5's order; of two cases of one name the file keeps the last)."""
    by_name = {s.name: s for s in sims}
    out: dict[str, Any] = {}
    for name in sorted(by_name):
        sm = by_name[name]
        out[f"exec_{name}_feasible"] = bool(sm.feasible)
        for k in sorted(sm.metrics):
            out[f"exec_{name}_{k}"] = float(sm.metrics[k])
    return out


def case_bytes(result: Any, sims: dict[str, list[Any]]) -> bytes:  # noqa: ANN401  (a Result)
    """The case's result file (with its simulations) as bytes."""
    from kbplan.io.result import result_bytes, write_result, write_simulations

    if not any(sims.values()):  # the file made in memory, never written
        return result_bytes(result)
    with tempfile.TemporaryDirectory(prefix="kbplan-sweep-") as tmp:
        path = write_result(result, Path(tmp) / "case.h5")
        write_simulations(path, [s for v in sims.values() for s in v])
        return path.read_bytes()


def capped(sc: Any, threads: int | None) -> Any:  # noqa: ANN401  (a Scenario)
    """``sc`` with at most ``threads`` threads for DDP's stage derivatives, whatever its
    solver.ddp.threads (a sweep's worker runs on one core; the numbers are the same on any
    count); ``sc`` itself for None. The case's result file keeps the case's own text."""
    if threads is None or sc.solver.ddp.threads <= threads:
        return sc
    ddp = sc.solver.ddp.model_copy(update={"threads": threads})
    return sc.model_copy(update={"solver": sc.solver.model_copy(update={"ddp": ddp})})


def run_row(run: Any, executed: dict[str, Any]) -> dict[str, Any]:
    """The table columns of a Run: status, exit class, times, cost, every ``metric_*`` it has
    (clearances included), its violations, and the executed metrics."""
    feasible_exec = all(v for k, v in executed.items() if k.endswith("_feasible"))
    solved = run.ok and feasible_exec
    if run.status == "interrupted":
        cls = "interrupted"
    else:
        cls = "solved" if solved else "unsolved"
    row: dict[str, Any] = {
        "status": run.status, "exit_class": cls, "exit_code": EXIT_CLASSES[cls],
        "feasible": run.feasible, "iterations": run.iterations,
        "setup_time_s": run.setup_time_s, "solve_time_s": run.solve_time_s, "cost": run.cost,
        "violations": "; ".join(run.violations), "message": run.message,
    }
    for k, v in run.metrics.items():
        row[f"metric_{k}"] = v
    row.update(executed)
    return row


def run_case(scenario_yaml: str, backend: str, threads: int | None = None) -> CaseOutcome:
    """Plan one case with one backend; never raises (an error is a row with its message).
    ``scenario_yaml`` is the case's resolved scenario, ``Scenario.to_yaml()`` text as the
    sweep makes it (which loads and dumps to itself); the result file stores it as given.
    ``threads``: see :func:`capped`."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.planner import plan_verified

    t0 = time.perf_counter()
    c0 = time.process_time()
    compiled0 = codegen.stats["compiled"]
    row: dict[str, Any] = {}
    h5: bytes | None = None
    try:
        problem = build_problem(capped(loads_scenario(scenario_yaml, "sweep case"), threads))
        v = plan_verified(problem, backend, scenario_yaml=scenario_yaml)
        run = v.result.runs[0]
        h5 = case_bytes(v.result, v.sims)
        row = run_row(run, executed_metrics(v.sims.get(run.name, [])))
        # the backend's own time (setup, solve, the Run's checks; the robust loop's verify
        # cases included) apart from the execution after it (model error, verify cases), and
        # what the verify cases took of both
        row["backend_time_s"] = v.plan_time_s
        row["execute_time_s"] = v.execute_time_s
        row["verify_time_s"] = sum(sm.wall_time_s for x in v.sims.values() for sm in x)
    except KbplanError as err:
        row = {"exit_class": "invalid", "exit_code": 1, "error": str(err)}
    except Exception as err:  # a case that raises is a row, never the end of the sweep
        where = traceback.extract_tb(err.__traceback__)[-1]
        row = {"exit_class": "error", "exit_code": None,
               "error": f"{type(err).__name__}: {err} (at {Path(where.filename).name}:"
                        f"{where.lineno})"}
    row["case_time_s"] = time.perf_counter() - t0
    row["case_cpu_s"] = time.process_time() - c0  # this process's CPU time (all its threads)
    row["compiled"] = int(codegen.stats["compiled"] - compiled0)
    row["worker"] = _worker_name()
    row["host"] = socket.gethostname()
    row["pid"] = os.getpid()
    return CaseOutcome(row, h5)


def warm_case(scenario_yaml: str, backend: str, threads: int | None = None) -> int:
    """Run a case for one iteration (every backend, stage and verify case on the way), so
    that every library it needs is compiled into the cache and loaded in this process.
    ``threads`` as the cases will run (:func:`capped`). Returns the number of libraries
    compiled."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import apply_overrides, parse_yaml, scenario_from_data
    from kbplan.planner import run_backend, verify_runs

    n0 = codegen.stats["compiled"]
    data = apply_overrides(parse_yaml(scenario_yaml, "sweep warm-up"),
                           ["solver.ddp.max_iter=1", "solver.ipopt.max_iter=1"])
    try:
        problem = build_problem(capped(scenario_from_data(data, "sweep warm-up"), threads))
        verify_runs(problem, [run_backend(problem, backend)])
    except Exception:  # noqa: BLE001 - the case itself will report it
        pass
    return int(codegen.stats["compiled"] - n0)


def structure_key(scenario_yaml: str, backend: str) -> str:
    """What decides which compiled libraries a case needs: the backend and the planner's
    ``Problem.library_key`` (the dynamics, the cost and bounds, the kinds of its obstacles;
    never their number, order or numbers), the key solve and MPC compile by. A case that does
    not build (it will report why) is keyed by its text with every real number blanked."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario

    try:
        return backend + "|" + repr(build_problem(
            loads_scenario(scenario_yaml, "sweep case")).library_key)
    except Exception:  # noqa: BLE001 - the case itself will report it
        pass
    import yaml

    def blank(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: blank(x) for k, x in v.items()}
        if isinstance(v, list):
            return [blank(x) for x in v]
        if isinstance(v, float) and not math.isnan(v):
            return 0.0
        return v

    data = yaml.safe_load(scenario_yaml)
    data.pop("name", None)
    data.pop("description", None)
    return backend + "|" + yaml.safe_dump(blank(data), sort_keys=True)
