"""Faults: Ctrl-C, crashes while writing, unwritable destinations, solver failures, and
random garbage fed to the scenario loader. Plus determinism (across processes) and provenance
of the result."""

from __future__ import annotations

import copy
import hashlib
import math
import os
import platform
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import casadi
import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import kbplan
import kbplan.io.result
from kbplan.cli import app
from kbplan.crane.params import preset_data
from kbplan.errors import ScenarioError
from kbplan.io.result import read_result, write_result
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import Scenario, load_scenario, scenario_from_data
from kbplan.planner import plan
from kbplan.solvers import ddp as ddp_mod
from kbplan.solvers.ddp import DDPSolver, NotPositiveDefinite

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_static_obstacles.yaml"
runner = CliRunner()


def max_step_error(model, X: np.ndarray, U: np.ndarray) -> float:
    """max_k ||step(x_k, u_k) - x_{k+1}|| / max(1, ||x_{k+1}||)."""
    worst = 0.0
    for k in range(len(U)):
        xn = model.step(X[k], U[k])
        worst = max(worst, float(np.linalg.norm(xn - X[k + 1]) / max(1.0, np.linalg.norm(xn))))
    return worst


def _no_traceback(result) -> None:
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        repr(result.exception)


# -- Ctrl-C --------------------------------------------------------------------------------------
# N = 400 steps with a tolerance that never triggers: runs for several seconds (about 7 s solve
# time measured), so a SIGINT after the first iteration rows lands inside the DDP loop.
LONG_RUN = ["--set", "solver.ddp.tol=1e-300", "--set", "solver.ddp.max_iter=100000",
            "--set", "barrier.schedule=fixed", "--set", "solver.ddp.reg_max=1e300",
            "--set", "task.dt=0.05", "--set", "task.horizon=20"]


def _iteration(line: str) -> int | None:
    """The iteration number of a progress-table row, else None."""
    parts = line.split()
    if len(parts) >= 5 and parts[0].isdigit():
        try:
            [float(p) for p in parts[1:]]
        except ValueError:
            return None
        return int(parts[0])
    return None


def _default_sigint() -> None:
    """In the child before exec: SIGINT back to its default action. A process started with
    SIGINT ignored (a background job of a shell, or a test runner started so) passes that on,
    and Python then installs no KeyboardInterrupt handler, so the signal sent below would
    be ignored; a terminal's Ctrl-C reaches a process with the default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("parent_sigint", ["default", "ignored"])
def test_ctrl_c_keeps_the_best_iterate(tmp_path: Path, parent_sigint: str) -> None:
    out = tmp_path / "r.h5"
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200", MPLBACKEND="Agg")
    before = signal.getsignal(signal.SIGINT)
    if parent_sigint == "ignored":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "kbplan", "solve", str(SCENARIO), "--no-plots", "--out",
             str(out), *LONG_RUN],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=_default_sigint)
    finally:
        signal.signal(signal.SIGINT, before)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for ln in proc.stdout:
            lines.put(ln)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 120
        while True:
            ln = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            assert ln is not None, "the solve ended before the signal:\n" + "".join(seen)
            seen.append(ln)
            it = _iteration(ln)
            if it is not None and it >= 3:
                break
            assert time.monotonic() < deadline, "no iteration rows:\n" + "".join(seen)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        t_signal = time.monotonic()
        rc = proc.wait(timeout=60)
        stop_s = time.monotonic() - t_signal
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    rest = []
    while True:
        try:
            ln = lines.get(timeout=10)
        except queue.Empty:
            break
        if ln is None:
            break
        rest.append(ln)
    output = "".join(seen + rest)
    assert "Traceback" not in output, output
    assert rc == 3, output
    assert stop_s < 30
    assert out.is_file(), output
    res = read_result(out)
    run = res.run("ddp")
    assert run.status == "interrupted"
    assert "interrupt" in run.message
    assert run.iterations >= 3
    assert np.all(np.isfinite(run.x)) and np.all(np.isfinite(run.u))
    sc = load_scenario(SCENARIO, LONG_RUN[1::2])
    prob = build_problem(sc)
    assert run.x.shape == (sc.task.N + 1, 20)
    np.testing.assert_allclose(run.x[0], prob.x0, rtol=0, atol=1e-12)
    assert max_step_error(prob.model, run.x, run.u) < 1e-8
    # the best iterate: no worse than the start and the last logged row
    hist = run.history["cost"]
    assert hist[-1] <= hist[0]
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]


@pytest.fixture(scope="module")
def problem():
    return build_problem(load_scenario(SCENARIO))


def test_keyboard_interrupt_in_progress_callback(problem) -> None:
    calls = []

    def progress(row: dict) -> None:
        calls.append(row["iter"])
        if row["iter"] == 3:
            raise KeyboardInterrupt

    res = DDPSolver(problem).solve(progress=progress)
    assert res.status == "interrupted"
    assert res.iterations >= 3
    assert calls[-1] == 3
    assert np.all(np.isfinite(res.X)) and np.all(np.isfinite(res.V))
    assert all(len(v) == res.iterations + 1 for v in res.history.values())
    assert max_step_error(problem.model, res.X, res.V * problem.u_scale) < 1e-8


# -- atomic write --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_plans():
    sc = load_scenario(SCENARIO)
    return plan(sc), plan(sc)


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
def test_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, two_plans,
                         exc: BaseException) -> None:
    first, second = two_plans
    path = tmp_path / "r.h5"
    write_result(first, path)
    before = _digest(path)
    old = read_result(path)
    real_write = kbplan.io.result._write

    def broken(f: h5py.File, res) -> None:
        real_write(f, res)  # everything, then the crash before the file is closed
        f.create_dataset("half", data=np.zeros(10_000))
        raise exc

    monkeypatch.setattr(kbplan.io.result, "_write", broken)
    with pytest.raises(type(exc)):
        write_result(second, path)
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]  # no temp file left behind
    assert _digest(path) == before
    again = read_result(path)
    assert again.created == old.created and again.scenario_yaml == old.scenario_yaml
    np.testing.assert_array_equal(again.run("ddp").x, old.run("ddp").x)
    np.testing.assert_array_equal(again.run("ddp").u, old.run("ddp").u)
    # a crash on a new name leaves nothing at all
    with pytest.raises(type(exc)):
        write_result(second, tmp_path / "new.h5")
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]


def test_partial_write_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      two_plans) -> None:
    def partial(f: h5py.File, res) -> None:
        f.attrs["format"] = "kbplan-result"
        f.create_group("ddp").create_dataset("x", data=np.zeros((3, 20)))
        raise RuntimeError("crash mid-write")

    monkeypatch.setattr(kbplan.io.result, "_write", partial)
    with pytest.raises(RuntimeError):
        write_result(two_plans[0], tmp_path / "out" / "r.h5")
    assert list((tmp_path / "out").iterdir()) == []


# -- output destinations -------------------------------------------------------------------------
def test_output_folder_is_created(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "c" / "r.h5"
    result = runner.invoke(app, ["solve", str(SCENARIO), "--no-plots", "--quiet", "--out",
                                 str(out), "--set", "solver.ddp.max_iter=3"])
    _no_traceback(result)
    assert result.exit_code == 3  # max_iter: the planner ran, the file is written
    assert out.is_file()
    assert read_result(out).run("ddp").status == "max_iter"


def _unwritable_targets(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder\n")
    folder = tmp_path / "existing_dir"
    folder.mkdir()
    return {"parent-is-file": (blocker / "r.h5", "cannot create the folder"),
            "grandparent-is-file": (blocker / "sub" / "r.h5", "cannot create the folder"),
            "out-is-folder": (folder, "is a folder")}


@pytest.mark.parametrize("case", ["parent-is-file", "grandparent-is-file", "out-is-folder"])
def test_unwritable_destination_fails_before_solving(tmp_path: Path, case: str) -> None:
    out, expected = _unwritable_targets(tmp_path)[case]
    t0 = time.process_time()  # CPU: a loaded machine's wall clock says nothing
    result = runner.invoke(app, ["solve", str(SCENARIO), "--no-plots", "--out", str(out)])
    elapsed = time.process_time() - t0
    _no_traceback(result)
    assert result.exit_code == 1, result.output
    assert expected in result.output and str(out) in result.output
    assert "iter" not in result.output and "converged" not in result.output  # no solve ran
    assert elapsed < 5
    assert (tmp_path / "file.txt").read_text() == "not a folder\n"
    assert list((tmp_path / "existing_dir").iterdir()) == []


# -- determinism and provenance ------------------------------------------------------------------
def test_a_solve_in_another_process_is_bit_identical(tmp_path: Path, two_plans) -> None:
    """Another interpreter (another hash seed, fresh buffers, the compiled libraries loaded
    anew) writes exactly the trajectory planned in this one."""
    out = tmp_path / "other.h5"
    env = dict(os.environ, PYTHONHASHSEED="12345", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "kbplan", "solve", str(SCENARIO),
                           "--no-plots", "--quiet", "--out", str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    a, b = two_plans[0].run("ddp"), read_result(out).run("ddp")
    assert a.iterations == b.iterations and a.status == b.status
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    assert a.cost == b.cost


def test_provenance(tmp_path: Path, two_plans) -> None:
    path = write_result(two_plans[0], tmp_path / "r.h5")
    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
    assert a["kbplan_version"] == kbplan.__version__
    assert a["casadi_version"] == casadi.__version__
    assert a["numpy_version"] == np.__version__
    assert a["h5py_version"] == h5py.__version__
    assert a["python_version"] == platform.python_version()


# -- solver failure ------------------------------------------------------------------------------
def test_solver_failure_is_recorded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def never(self, *args, **kwargs):
        raise NotPositiveDefinite("forced by the test")

    monkeypatch.setattr(ddp_mod.DDPSolver, "backward", never)
    out = tmp_path / "r.h5"
    result = runner.invoke(app, ["solve", str(SCENARIO), "--no-plots", "--out", str(out)])
    _no_traceback(result)
    assert result.exit_code == 3, result.output
    run = read_result(out).run("ddp")
    assert run.status == "failed"
    assert run.message.strip()
    assert run.iterations == 0
    assert np.all(np.isfinite(run.x))
    assert "failed" in result.output


# -- the loader on random garbage ----------------------------------------------------------------
BASE: dict = yaml.safe_load(SCENARIO.read_text())


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


CRANE_PATHS = [("crane", "overrides", *p) for p in _paths(preset_data("default"))
               if p[0] != "name"]
PATHS = _paths(BASE) + CRANE_PATHS

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.sampled_from([0.0, -0.0, -1.0, 1e-320, 1e308, -1e308, 5e-324, math.nan, math.inf]),
    st.integers(min_value=-10**30, max_value=10**30),
)
values = st.one_of(
    numbers, numbers, numbers,
    st.lists(numbers, max_size=5),
    st.text(max_size=8), st.booleans(), st.none(),
    st.dictionaries(st.text(max_size=5), numbers, max_size=2),
)


def _set(d: Any, path: tuple, value: Any) -> None:
    for p in path[:-1]:
        if isinstance(d, dict):
            d = d.setdefault(p, {})
            if not isinstance(d, dict | list):
                return
        elif isinstance(d, list) and isinstance(p, int) and p < len(d):
            d = d[p]
        else:
            return
    last = path[-1]
    if isinstance(d, dict):
        d[last] = value
    elif isinstance(d, list) and isinstance(last, int) and last < len(d):
        d[last] = value


@st.composite
def mutated(draw) -> dict:
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "value", "value", "extra_key"]))
        path = draw(st.sampled_from(PATHS))
        if kind == "value":
            _set(data, path, draw(values))
        else:
            key = draw(st.text(min_size=1, max_size=6))
            _set(data, (*path[:-1], key), draw(values))
    return data


def _get(d: Any, path: tuple) -> Any:
    for p in path:
        d = d[p]
    return d


CRANE = preset_data("default")
NUMERIC = [p for p in _paths(BASE) if isinstance(_get(BASE, p), int | float)
           and not isinstance(_get(BASE, p), bool)]
NUMERIC += [p for p in CRANE_PATHS if isinstance(_get(CRANE, p[2:]), int | float)]


@st.composite
def perturbed(draw) -> dict:
    """Plausible files: a few numbers (scenario or crane) scaled or shifted, so that most
    get past the schema into the semantic, geometry and reachability checks."""
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(NUMERIC))
        orig = float(_get(CRANE, path[2:]) if path[0] == "crane" else _get(BASE, path))
        new = draw(st.one_of(
            st.floats(-3, 3).map(lambda f, o=orig: o * f),
            st.floats(-2, 2).map(lambda f, o=orig: o + f),
            numbers))
        _set(data, path, new)
    return data


def _check_loader(data: dict) -> None:
    try:
        sc = scenario_from_data(data, "<hypothesis>", ROOT / "scenarios")
    except ScenarioError as err:
        assert err.problems and all(isinstance(p, str) and p for p in err.problems)
        return
    # accepted: the promises of a valid scenario hold
    assert isinstance(sc, Scenario)
    assert 2 <= sc.task.N <= 5000
    assert math.isclose(sc.task.N * sc.task.dt, sc.task.horizon, rel_tol=1e-6)
    assert all(s.radius > 0 and all(map(math.isfinite, s.center)) for s in sc.obstacles.spheres)
    for name in ("d4", "d6", "d8"):
        lo, hi = getattr(sc.bounds, name)
        assert lo < hi
    yaml.safe_load(sc.to_yaml())  # the resolved scenario can be written out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_loader_returns_a_scenario_or_a_scenario_error(data: dict) -> None:
    """Random values of any type in random fields, random extra keys."""
    _check_loader(data)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(perturbed())
def test_loader_on_perturbed_numbers(data: dict) -> None:
    _check_loader(data)


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=200))
def test_loader_on_random_text(text: str) -> None:
    from kbplan.ocp.scenario import loads_scenario

    try:
        loads_scenario(text)
    except ScenarioError:
        pass


def test_result_file_has_ordinary_permissions(tmp_path: Path, two_plans) -> None:
    """The temporary file's 0600 must not stick to the result (umask applies as for any file)."""
    mask = os.umask(0o022)
    try:
        path = write_result(two_plans[0], tmp_path / "r.h5")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777 == 0o644
