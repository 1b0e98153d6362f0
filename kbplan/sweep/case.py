"""One case of a sweep, as a worker runs it: plan, execute, encode the result file, make the row.

:func:`run_case` is a plain function of plain data (the resolved scenario text and a backend),
so it runs the same in a Dask worker on another machine as in this process. It does what
``kbplan solve`` does (build the problem, run the backend, :func:`kbplan.planner.execute` the
plan on the continuous crane: model error and the scenario's verify cases), writes the result
with the HDF5 writer and returns the file's bytes with the row, so the machine that collects
the table
needs no shared folder with the workers. It never raises for a case: an exception is a row
with ``exit_class = error`` and the message.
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


def _executed(h5: Path, run_name: str) -> dict[str, Any]:
    """The executed metrics of a run's ``simulations/<name>`` groups (verify cases), as
    ``exec_<name>_feasible`` and ``exec_<name>_<metric>``; none when the run has none."""
    import h5py

    out: dict[str, Any] = {}
    with h5py.File(h5, "r") as f:
        sims = f[run_name].get("simulations")
        if sims is None:
            return out
        for name, g in sims.items():
            if "feasible" in g.attrs:
                out[f"exec_{name}_feasible"] = bool(g.attrs["feasible"])
            for k, v in g.attrs.items():
                if k.startswith("metric_"):
                    out[f"exec_{name}_{k[7:]}"] = float(v)
    return out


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


def run_case(scenario_yaml: str, backend: str) -> CaseOutcome:
    """Plan one case with one backend; never raises (an error is a row with its message).
    ``scenario_yaml`` is the case's resolved scenario, ``Scenario.to_yaml()`` text as the
    sweep makes it (which loads and dumps to itself); the result file stores it as given."""
    from kbplan.io.result import make_result, result_bytes, write_result, write_simulations
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.planner import execute, plan_run

    t0 = time.perf_counter()
    c0 = time.process_time()
    compiled0 = codegen.stats["compiled"]
    row: dict[str, Any] = {}
    h5: bytes | None = None
    try:
        # what `kbplan solve` does: plan, then execute on the continuous crane (model error,
        # the scenario's verify cases), then the result file with its simulations
        problem = build_problem(loads_scenario(scenario_yaml, "sweep case"))
        t_backend = time.perf_counter()
        planned = plan_run(problem, backend)  # the robust loop runs verify cases on the way
        run = planned.run
        t_backend = time.perf_counter() - t_backend
        result = make_result(problem, [run], scenario_yaml)  # the text is to_yaml()'s
        t_exec = time.perf_counter()
        sims = execute(result, problem, planned.executed)
        t_exec = time.perf_counter() - t_exec
        executed: dict[str, Any] = {}  # none without verify cases
        if any(sims.values()):
            with tempfile.TemporaryDirectory(prefix="kbplan-sweep-") as tmp:
                path = write_result(result, Path(tmp) / "case.h5")
                write_simulations(path, [s for v in sims.values() for s in v])
                executed = _executed(path, run.name)
                h5 = path.read_bytes()
        else:  # the file made in memory, never written nor read back
            h5 = result_bytes(result)
        row = run_row(run, executed)
        # what the case asked to be executed (verify cases) apart from the rest of execute
        # (the model error) and the backend's own time (setup, solve, the Run's checks)
        row["backend_time_s"] = t_backend
        row["execute_time_s"] = t_exec
        row["verify_time_s"] = sum(sm.wall_time_s for v in sims.values() for sm in v)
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


def warm_case(scenario_yaml: str, backend: str) -> int:
    """Run a case for one iteration (every backend, stage and verify case on the way), so
    that every library it needs is compiled into the cache and loaded in this process.
    Returns the number of libraries compiled."""
    from kbplan.io.result import make_result
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import apply_overrides, parse_yaml, scenario_from_data
    from kbplan.planner import execute, run_backend

    n0 = codegen.stats["compiled"]
    data = apply_overrides(parse_yaml(scenario_yaml, "sweep warm-up"),
                           ["solver.ddp.max_iter=1", "solver.ipopt.max_iter=1"])
    try:
        problem = build_problem(scenario_from_data(data, "sweep warm-up"))
        execute(make_result(problem, [run_backend(problem, backend)]), problem)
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
