"""Sweeps: expansion and validation of sweep files, the crash-safe table, and real runs on a
Dask LocalCluster with 2 worker processes (rows equal single ``kbplan solve`` runs, a failing
or raising case is a row, a dying worker is retried once, resume runs nothing twice)."""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cloudpickle
import h5py
import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.errors import ScenarioError
from kbplan.ocp.scenario import apply_overrides, get_field, load_scenario, read_yaml
from kbplan.sweep import load_sweep, run_case, run_sweep
from kbplan.sweep.case import structure_key
from kbplan.sweep.table import Table

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "paper_static_obstacles.yaml"
runner = CliRunner()

# the workers unpickle the test's case functions by value (they cannot import this module)
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def write_sweep(tmp: Path, body: dict, name: str = "sw.yaml") -> Path:
    data = {"name": "t", "base": str(BASE), **body}
    p = tmp / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def read_table(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "table.csv", float_precision="round_trip")


# --- overrides with list indices ----------------------------------------------------------------
def test_set_indexes_lists() -> None:
    raw = read_yaml(BASE)
    d = apply_overrides(raw, ["obstacles.spheres[1].center[0]=-2.5", "task.goal.payload[1]=8.0"])
    assert d["obstacles"]["spheres"][1]["center"] == [-2.5, 8.5, 3.0]
    assert d["task"]["goal"]["payload"] == [-4.7321, 8.0, 3.0]
    assert raw["obstacles"]["spheres"][1]["center"][0] == -2.0  # the input is not touched
    assert get_field(d, "obstacles.spheres[1].center[0]") == -2.5


@pytest.mark.parametrize(("item", "expected"), [
    ("obstacles.spheres[3].radius=1", "obstacles.spheres has 3 entries; index 3 is out of range"),
    ("task.goal[0]=1", "task.goal is not a list"),
    ("weights.Q[0]=1", "weights.Q is not a list"),
    ("a..b=1", "not a field path"),
    ("obstacles.spheres.0.radius=1", "write obstacles.spheres[0]"),
])
def test_set_index_errors(item: str, expected: str) -> None:
    with pytest.raises(ScenarioError) as err:
        apply_overrides(read_yaml(BASE), [item])
    assert expected in str(err.value)


# --- sweep files ---------------------------------------------------------------------------------
def test_grid_expands_every_combination_as_set_overrides(tmp_path: Path) -> None:
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[0]": {"linspace": [-5.0, -4.0, 3]},
                                        "task.goal.payload[1]": [8.0, 8.3]},
                               "set": ["solver.ddp.max_iter=300"]})
    sw = load_sweep(p)
    assert len(sw.cases) == 6 and sw.fields == ["task.goal.payload[0]", "task.goal.payload[1]"]
    assert [c.values["task.goal.payload[0]"] for c in sw.cases] == [-5.0, -5.0, -4.5, -4.5,
                                                                     -4.0, -4.0]
    assert len({c.hash for c in sw.cases}) == 6
    for c in sw.cases:
        # the case is exactly what `kbplan solve BASE --set ...` loads
        assert c.scenario_yaml == load_scenario(BASE, c.overrides).to_yaml()
        assert c.overrides[0] == "solver.ddp.max_iter=300"


def test_sample_is_seeded_and_offsets_the_base(tmp_path: Path) -> None:
    body = {"sample": {"count": 20, "seed": 7, "fields": {
        "crane.overrides.payload.mass": [800.0, 1200.0],
        "obstacles.spheres[2].center[1]": {"offset": [-0.2, 0.2]},
        "bounds.phi_max_deg": {"scale": [0.9, 1.1]}}}}
    a = load_sweep(write_sweep(tmp_path, body, "a.yaml"))
    b = load_sweep(write_sweep(tmp_path, body, "b.yaml"))
    body["sample"]["seed"] = 8
    c = load_sweep(write_sweep(tmp_path, body, "c.yaml"))
    assert [x.values for x in a.cases] == [x.values for x in b.cases]
    assert [x.values for x in a.cases] != [x.values for x in c.cases]
    mass = np.array([x.values["crane.overrides.payload.mass"] for x in a.cases])
    y = np.array([x.values["obstacles.spheres[2].center[1]"] for x in a.cases])
    phi = np.array([x.values["bounds.phi_max_deg"] for x in a.cases])
    assert mass.min() >= 800 and mass.max() <= 1200 and mass.std() > 50
    assert np.all(np.abs(y - 9.3) <= 0.2 + 1e-12) and np.ptp(y) > 0.1
    assert np.all((phi >= 9.0) & (phi <= 11.0))
    sc = load_scenario(BASE, a.cases[0].overrides)
    assert sc.crane_params.payload.mass == mass[0]
    assert sc.obstacles.spheres[2].center[1] == y[0]


@pytest.mark.parametrize(("body", "expected"), [
    ({"grid": {"task.dt": [0.1]}, "sample": {"count": 2, "fields": {"task.dt": [0.1, 0.2]}}},
     "exactly one of 'grid' or 'sample'"),
    ({"grid": {"task.dt": [0.1]}, "backend": ["ddp"]}, "backend: unknown key"),
    ({"grid": {"task.dt": [0.1]}, "backends": ["dpp"]}, "backend 'dpp': unknown"),
    ({"grid": {"task.dtt": [0.1]}}, "task.dtt: unknown key"),
    ({"grid": {"task.horizon": [5.0, 5.05]}}, "task.horizon: 5.05 s is not a whole multiple"),
    ({"grid": {"task.goal.payload": [[-4.7321, 8.1962, 3.0], [0.0, 10.0, 3.0]]}},
     "case 1 (task.goal.payload=[0.0, 10.0, 3.0]): task.goal: the payload at"),
    ({"sample": {"count": 3, "fields": {"task.dt": [0.2, 0.1]}}},
     "sample.fields.task.dt: range [0.2, 0.1]"),
    ({"sample": {"count": 3, "fields": {"crane.overrides.nothing": {"offset": [0, 1]}}}},
     "sample.fields.crane.overrides.nothing: the base scenario has no value"),
    ({"grid": {"task.goal.payload[7]": [1.0]}}, "index 7 is out of range"),
])
def test_bad_sweep_files_name_the_field_and_value(tmp_path: Path, body: dict,
                                                  expected: str) -> None:
    p = write_sweep(tmp_path, body)
    with pytest.raises(ScenarioError) as err:
        load_sweep(p)
    assert expected in str(err.value), str(err.value)
    result = runner.invoke(app, ["sweep", str(p), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()  # nothing ran


def test_invalid_record_keeps_the_loaders_message(tmp_path: Path) -> None:
    sw = load_sweep(write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": [8.1962, 10.0]},
                                           "set": ["task.goal.payload[0]=0.0"],
                                           "invalid": "record"}))
    assert [bool(c.error) for c in sw.cases] == [False, True]
    assert "obstacles.spheres[0]" in sw.cases[1].error


def test_structure_key_ignores_real_numbers_only() -> None:
    a = load_scenario(BASE).to_yaml()
    b = load_scenario(BASE, ["task.goal.payload[1]=8.0", "crane.overrides.payload.mass=900"])
    c = load_scenario(BASE, ["obstacles.parts=[payload, cable]"])
    assert structure_key(a, "ddp") == structure_key(b.to_yaml(), "ddp")
    assert structure_key(a, "ddp") != structure_key(c.to_yaml(), "ddp")
    assert structure_key(a, "ddp") != structure_key(a, "ipopt")



def test_structure_key_follows_the_compiled_cost_code() -> None:
    """With first-order hold the rate bound scales the compiled cost (``Problem.base_key``):
    cases that differ in it are warmed up apart, cases that differ in a sphere's radius (an
    input of the compiled code) together, as the problem's own keys say."""
    from kbplan.ocp.problem import build_problem

    path = ROOT / "scenarios" / "static_obstacles_executable.yaml"
    a = load_scenario(path)
    rate = load_scenario(path, ["bounds.u_rate_max=[1.0e6, 1.0e6, 1.0e6, 1.0e6]"])
    radius = load_scenario(path, ["obstacles.spheres[0].radius=0.5"])
    for other, same in ((rate, False), (radius, True)):
        assert (build_problem(other).base_key == build_problem(a).base_key) is same
        assert (structure_key(other.to_yaml(), "ddp") == structure_key(a.to_yaml(), "ddp")) \
            is same

# --- the table -----------------------------------------------------------------------------------
def test_table_grows_drops_a_torn_row_and_reads_in_pandas(tmp_path: Path) -> None:
    path = tmp_path / "table.csv"
    t = Table(path, ["x"])
    t.append({"case": 0, "hash": "h0", "backend": "ddp", "x": 0.1, "cost": 1 / 3})
    t.append({"case": 1, "hash": "h1", "backend": "ddp", "x": [1.0, 2.0], "cost": math.inf,
              "metric_new": 2.5, "ok": True, "error": "a, \"quoted\"\nmessage"})
    t.close()
    with open(path, "a") as f:
        f.write("2,h2,ddp,0.3,12")  # a crash in the middle of a row
    t2 = Table(path, ["x"])
    assert t2.keys() == {("h0", "ddp"), ("h1", "ddp")}
    t2.append({"case": 3, "hash": "h3", "backend": "ipopt", "x": 0.2})
    t2.close()
    df = pd.read_csv(path, float_precision="round_trip")
    assert list(df["case"]) == [0, 1, 3]
    assert list(df.columns[:4]) == ["case", "hash", "backend", "x"]
    assert df["cost"][0] == 1 / 3 and math.isinf(df["cost"][1])
    assert json.loads(df["x"][1]) == [1.0, 2.0]
    assert df["metric_new"][1] == 2.5 and math.isnan(df["metric_new"][0])
    assert df["error"][1] == "a, \"quoted\"\nmessage"


# --- real sweeps on a LocalCluster with 2 workers ------------------------------------------------
GOALS = [8.0, 8.1962, 8.4]


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """3 goals x (max_iter 3, 2000): 3 cases that converge and 3 that stop at max_iter."""
    tmp = tmp_path_factory.mktemp("sweep")
    p = write_sweep(tmp, {"grid": {"task.goal.payload[1]": GOALS,
                                   "solver.ddp.max_iter": [3, 2000]}})
    out = tmp / "out"
    result = runner.invoke(app, ["sweep", str(p), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 0, result.output
    return p, out


def test_rows_equal_single_solve_runs(grid_sweep: tuple[Path, Path], tmp_path: Path) -> None:
    p, out = grid_sweep
    df = read_table(out)
    assert len(df) == 6 and set(df["worker"].astype(str)) <= {"0", "1"}
    assert (df["compiled"] == 0).all()  # warm-up compiled everything before the cases
    for case in load_sweep(p).cases[:4]:
        row = df[df["hash"] == case.hash].iloc[0]
        solo = tmp_path / f"{case.index}.h5"
        r = runner.invoke(app, ["solve", str(BASE), "--no-plots", "--quiet", "--out", str(solo),
                                *[a for o in case.overrides for a in ("--set", o)]])
        assert r.exit_code == row["exit_code"], r.output
        with h5py.File(solo, "r") as f, h5py.File(out / row["file"], "r") as g:
            a = f["ddp"].attrs
            assert row["status"] == a["status"] and row["iterations"] == a["iterations"]
            assert row["cost"] == a["cost"]
            for k in a:
                if k.startswith("metric_"):
                    assert row[k] == a[k], k
            np.testing.assert_array_equal(f["ddp/x"][()], g["ddp/x"][()])
            np.testing.assert_array_equal(f["ddp/u"][()], g["ddp/u"][()])
            assert f.attrs["scenario_yaml"] == g.attrs["scenario_yaml"]


def test_failing_cases_are_rows(grid_sweep: tuple[Path, Path]) -> None:
    df = read_table(grid_sweep[1])
    short = df[df["solver.ddp.max_iter"] == 3]
    assert (short["status"] == "max_iter").all() and (short["exit_class"] == "unsolved").all()
    assert (short["exit_code"] == 3).all() and (short["iterations"] == 3).all()
    full = df[df["solver.ddp.max_iter"] == 2000]
    assert (full["exit_class"] == "solved").all()
    assert sorted(full["task.goal.payload[1]"]) == GOALS
    assert (full["metric_min_clearance_1_m"] >= 0.1 - 1e-6).all()


@pytest.mark.slow  # the fast suite: test_resume_reruns_interrupted_and_missing_cases_only
def test_rerun_and_resume_run_nothing_twice(grid_sweep: tuple[Path, Path]) -> None:
    p, out = grid_sweep
    rows = []
    rep = run_sweep(load_sweep(p), out, workers=2, resume=True,
                    progress=lambda row, counts: rows.append(row))
    assert rows == [] and rep.skipped == 6
    # a sweep cut short: the last two rows never made it
    lines = (out / "table.csv").read_text().splitlines(keepends=True)
    (out / "table.csv").write_text("".join(lines[:-2]))
    lost = set(read_table(out)["hash"])
    rep = run_sweep(load_sweep(p), out, workers=2, progress=lambda row, counts: rows.append(row))
    assert len(rows) == 2 and rep.skipped == 4
    df = read_table(out)
    assert len(df) == 6 and not df.duplicated(["hash", "backend"]).any()
    assert not {r["hash"] for r in rows} & lost


def test_in_process_sweep_equals_the_cluster_rows(grid_sweep: tuple[Path, Path],
                                                 tmp_path: Path) -> None:
    """--workers 0 runs the same case function in this process: the same rows."""
    p, out = grid_sweep
    rep = run_sweep(load_sweep(p), tmp_path / "local", workers=0)
    assert rep.workers == 0 and rep.counts.done == 6
    a = read_table(out).set_index("hash").sort_index()
    b = read_table(tmp_path / "local").set_index("hash").sort_index()
    for col in ("status", "exit_class", "iterations", "cost", "metric_terminal_error_m",
                "metric_min_clearance_1_m", "metric_model_error_max_m"):
        assert (a[col] == b[col]).all(), col
    assert set(b["worker"]) == {"local"}


def test_resume_needs_a_table(tmp_path: Path) -> None:
    p = write_sweep(tmp_path, {"grid": {"task.dt": [0.1]}})
    r = runner.invoke(app, ["sweep", str(p), "--out", str(tmp_path / "none"), "--resume"])
    assert r.exit_code == 1 and "nothing to resume" in r.output


def flaky_case(scenario_yaml: str, backend: str, marks: Path, raise_on: float,
               die_once_on: float, die_always_on: float, threads: int | None = None) -> object:
    """run_case, except: raise for one goal, kill the worker process once for another (a
    marker file remembers), kill it every time for a third."""
    y = yaml.safe_load(scenario_yaml)["task"]["goal"]["payload"][1]
    if y == raise_on:
        raise RuntimeError("boom in the solver")
    marker = marks / f"died_{y}"
    if y == die_always_on or (y == die_once_on and not marker.exists()):
        marker.touch()
        time.sleep(0.5)  # the other worker finishes cases meanwhile
        os._exit(1)
    return run_case(scenario_yaml, backend, threads)


def environ_case(scenario_yaml: str, backend: str, marks: Path,
                 threads: int | None = None) -> object:
    """run_case, noting the worker process's allocator and thread settings in a file: the
    environment, and the threads of a DDP solver built on the case (which asks for 2) as
    run_case builds it."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.solvers.ddp import DDPSolver
    from kbplan.sweep.case import capped

    sc = loads_scenario(scenario_yaml, "case")
    assert sc.solver.ddp.threads == 2
    solver = DDPSolver(build_problem(capped(sc, threads)))
    (marks / f"env_{os.getpid()}").write_text(
        f"{os.environ.get('MALLOC_TRIM_THRESHOLD_', 'unset')} {os.environ.get('OMP_NUM_THREADS')}"
        f" {solver.threads}")
    return run_case(scenario_yaml, backend, threads)


def test_workers_keep_glibcs_heap_trimming_and_single_threaded_libraries(tmp_path: Path) -> None:
    """The local workers run without Dask's MALLOC_TRIM_THRESHOLD_ of 64 KiB (glibc then
    returned freed memory after every case's arrays: 2-3 % more CPU per case than the
    in-process loop), with numeric libraries still on one thread, and DDP on one thread
    though the cases ask for two (one single-threaded worker per core)."""
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": [8.0, 8.2]},
                               "set": ["solver.ddp.threads=2"]})
    fn = functools.partial(environ_case, marks=tmp_path)
    run_sweep(load_sweep(p), tmp_path / "out", workers=2, case_function=fn)
    seen = {f.read_text() for f in tmp_path.glob("env_*")}
    assert seen == {"unset 1 1"}, seen


def test_raising_case_and_dying_workers(tmp_path: Path) -> None:
    goals = [7.9, 8.0, 8.1, 8.2, 8.3, 8.4]
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": goals}})
    out = tmp_path / "out"
    seen: list[dict] = []

    def check_progress(row: dict, counts: object) -> None:
        # every row so far is in the file when the next one arrives
        assert len(read_table(out)) == len(seen) + 1
        seen.append(row)

    fn = functools.partial(flaky_case, marks=tmp_path, raise_on=8.0, die_once_on=8.2,
                           die_always_on=8.4)
    rep = run_sweep(load_sweep(p), out, workers=2, case_function=fn, progress=check_progress)
    df = read_table(out).set_index("task.goal.payload[1]")
    assert len(df) == 6 and not rep.interrupted
    assert df.loc[8.0, "exit_class"] == "error" and "boom in the solver" in df.loc[8.0, "error"]
    assert df.loc[8.2, "exit_class"] == "solved"  # retried once on a new worker process
    assert df.loc[8.4, "exit_class"] == "lost" and "retried once" in df.loc[8.4, "error"]
    for g in (7.9, 8.1, 8.3):
        assert df.loc[g, "exit_class"] == "solved" and (out / df.loc[g, "file"]).is_file()


def test_a_case_waiting_behind_a_killer_is_not_lost(tmp_path: Path) -> None:
    """One worker, two cases on it at a time (the next waits behind the running one): the
    first kills its worker process every time, so the scheduler counts both deaths against
    the waiting case too; it never began, so it is submitted again and solved, and only the
    killer is lost (it began twice: retried once)."""
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": [8.4, 8.0]}})
    out = tmp_path / "out"
    fn = functools.partial(flaky_case, marks=tmp_path, raise_on=-1.0, die_once_on=-1.0,
                           die_always_on=8.4)
    run_sweep(load_sweep(p), out, workers=1, case_function=fn)
    df = read_table(out).set_index("task.goal.payload[1]")
    assert df.loc[8.4, "exit_class"] == "lost" and "retried once" in df.loc[8.4, "error"]
    assert df.loc[8.0, "exit_class"] == "solved" and (out / df.loc[8.0, "file"]).is_file()


@pytest.mark.slow
def test_ctrl_c_keeps_finished_cases_and_resume_finishes(tmp_path: Path) -> None:
    # every goal valid on the default crane (from y = 8.8 m it cannot hold the payload at rest)
    goals = [float(v) for v in np.linspace(7.2, 8.7, 16)]
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": goals}})
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("kbplan")
    proc = subprocess.Popen([str(exe), "sweep", str(p), "--out", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    table = out / "table.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (table.exists() and len(read_table(out)) >= 3):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, text
    assert "Traceback" not in text
    kept = read_table(out)
    assert 3 <= len(kept) < 16 and (kept["exit_class"] == "solved").all()
    for f in kept["file"]:
        assert (out / f).is_file()
    r = runner.invoke(app, ["sweep", str(p), "--out", str(out), "--workers", "2", "--resume"])
    assert r.exit_code == 0, r.output
    df = read_table(out)
    assert len(df) == 16 and not df.duplicated(["hash", "backend"]).any()
    assert (df["exit_class"] == "solved").all()


@pytest.mark.slow
def test_warm_up_compiles_before_any_case(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With an empty compile cache, the warm-up compiles; no case compiles anything."""
    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path / "cache"))
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": [8.0, 8.2],
                                        "obstacles.ground.avoid": [True, False]}})
    code = ("import sys; from kbplan.sweep import load_sweep, run_sweep\n"
            "if __name__ == '__main__':\n"
            f"    r = run_sweep(load_sweep({str(p)!r}), {str(tmp_path / 'out')!r}, workers=2)\n"
            "    print(r.warm_compiled)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, env={**os.environ, "KBPLAN_CACHE": str(tmp_path / "cache")})
    assert res.returncode == 0, res.stderr
    assert int(res.stdout.split()[-1]) > 0
    df = read_table(tmp_path / "out")
    assert len(df) == 4 and (df["compiled"] == 0).all() and (df["exit_class"] == "solved").all()


def test_case_texts_load_and_dump_to_themselves() -> None:
    """A case's result file stores the case's text as given (run_case does not dump the
    scenario again): the same text as dumping the loaded scenario, for every case of the
    shipped sweeps and every shipped scenario's resolved text."""
    from kbplan.ocp.scenario import loads_scenario

    texts = [c.scenario_yaml for p in sorted((ROOT / "scenarios" / "sweeps").glob("*.yaml"))
             for c in load_sweep(p).valid]
    texts += [load_scenario(p).to_yaml() for p in sorted((ROOT / "scenarios").glob("*.yaml"))]
    assert len(texts) > 100
    for text in texts:
        assert loads_scenario(text).to_yaml() == text


def test_a_row_is_solved_only_when_every_verify_case_held() -> None:
    """A converged, feasible plan whose executed verify case broke a hard constraint is an
    unsolved row (exit 3), as ``kbplan solve`` exits; with every case held it is solved."""
    from types import SimpleNamespace

    from kbplan.sweep.case import run_row

    run = SimpleNamespace(ok=True, status="converged", feasible=True, iterations=5,
                          setup_time_s=0.1, solve_time_s=0.2, cost=1.0, violations=[],
                          message="", metrics={})
    held = {"exec_gains_feasible": True, "exec_mass1.1_feasible": True}
    broke = {"exec_gains_feasible": True, "exec_mass1.1_feasible": False}
    assert (run_row(run, held)["exit_class"], run_row(run, held)["exit_code"]) == ("solved", 0)
    row = run_row(run, broke)
    assert (row["exit_class"], row["exit_code"]) == ("unsolved", 3)
    assert run_row(run, {})["exit_class"] == "solved"  # no verify cases: the plan alone
    unsolved = SimpleNamespace(**{**vars(run), "ok": False, "status": "max_iter"})
    assert run_row(unsolved, held)["exit_class"] == "unsolved"


def test_a_rows_executed_metrics_are_those_of_its_result_file(tmp_path: Path) -> None:
    """The row takes the verify cases' figures from the outcome in memory: the same names,
    order and values as the result file it returns lists (two verify cases, one failing)."""
    import h5py

    from kbplan.ocp.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "paper_no_obstacles.yaml",
                       ["verify=[{name: b, feedback: none}, {name: a, feedback: gains}]"])
    o = run_case(sc.to_yaml(), "ddp")
    (tmp_path / "case.h5").write_bytes(o.h5)
    expect: dict[str, object] = {}
    with h5py.File(tmp_path / "case.h5", "r") as f:
        for name, g in f["ddp"]["simulations"].items():
            expect[f"exec_{name}_feasible"] = bool(g.attrs["feasible"])
            expect.update({f"exec_{name}_{k[7:]}": float(v) for k, v in g.attrs.items()
                           if k.startswith("metric_")})
    got = {k: v for k, v in o.row.items() if k.startswith("exec_")}
    assert list(got) == list(expect) and len(expect) > 4
    assert all(got[k] == expect[k] or (got[k] != got[k] and expect[k] != expect[k])
               for k in expect)
    assert expect["exec_b_feasible"] is False and o.row["exit_class"] == "unsolved"


def test_resume_reruns_interrupted_and_missing_cases_only(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """--resume skips the (case, backend) pairs the table has, except those whose row says
    interrupted: those run again, as do the pairs the table lacks; a rerun without --resume
    skips the same. (Fast: a recording case function, no warm-up.)"""
    from kbplan.sweep import runner as sweep_runner
    from kbplan.sweep.case import CaseOutcome

    monkeypatch.setattr(sweep_runner, "_warm_many", lambda reps: 0)
    p = write_sweep(tmp_path, {"grid": {"task.goal.payload[1]": [7.9, 8.0, 8.1]}})
    sweep = load_sweep(p)
    out = tmp_path / "out"
    out.mkdir()
    t = Table(out / "table.csv", sweep.fields)
    a, b, c = sweep.cases
    t.append({"case": a.index, "hash": a.hash, "backend": "ddp", "exit_class": "solved"})
    t.append({"case": b.index, "hash": b.hash, "backend": "ddp", "exit_class": "interrupted"})
    t.close()
    called: list[str] = []

    def fake(scenario_yaml: str, backend: str) -> CaseOutcome:
        called.append(scenario_yaml)
        return CaseOutcome({"exit_class": "solved", "exit_code": 0}, None)

    rep = run_sweep(sweep, out, workers=0, resume=True, case_function=fake)
    assert sorted(called) == sorted([b.scenario_yaml, c.scenario_yaml])
    assert rep.skipped == 1 and rep.counts.done == 2
    called.clear()
    rep = run_sweep(sweep, out, workers=0, case_function=fake)
    assert called == [] and rep.skipped == 3
