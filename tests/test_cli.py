"""The command line (kbplan.cli) and the result file it writes, against interfaces.md.

The result file is checked by independent evaluation: the stored scenario is re-loaded, its
model rebuilt, and payload, constraint violation, clearance and the discrete dynamics are
recomputed from the stored x and u. Nothing is compared with numbers copied from a run.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import kbplan
from kbplan.cli import app
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario, loads_scenario
from kbplan.regress import TOLERANCES, compare_metrics

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_static_obstacles.yaml"
SHIPPED = sorted((ROOT / "scenarios").glob("*.yaml"))
BASELINES = ROOT / "results" / "baselines"
runner = CliRunner()


@pytest.fixture(autouse=True)
def _repo_cwd(monkeypatch: pytest.MonkeyPatch) -> None:
    """Commands with relative defaults (scenarios/, the CI suite) run from the repository;
    a wide console keeps Rich tables unwrapped."""
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("COLUMNS", "200")


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def no_traceback(result) -> None:
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        repr(result.exception)


# -- one solve, shared -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def solved(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("cli") / "tmp" / "x.h5"  # the folder does not exist yet
    result = runner.invoke(app, ["solve", str(SCENARIO), "--no-plots", "--out", str(out)])
    return result, out


@pytest.fixture(scope="module")
def stored(solved):
    """(h5 root attrs, /ddp attrs, datasets by name, the re-loaded scenario, its problem)."""
    _, out = solved
    with h5py.File(out, "r") as f:
        root = dict(f.attrs)
        g = f["ddp"]
        gattrs = dict(g.attrs)
        data = {}
        units = {}
        names = {}
        g.visititems(lambda k, v: data.update({k: v[()]}) if isinstance(v, h5py.Dataset)
                     else None)
        f.visititems(lambda k, v: units.update({k: v.attrs.get("units")})
                     if isinstance(v, h5py.Dataset) else None)
        for k in ("x", "u"):
            names[k] = [str(n) for n in g[k].attrs["names"]]
    sc = loads_scenario(str(root["scenario_yaml"]))
    return root, gattrs, data, units, names, sc, build_problem(sc)


def test_solve_exits_0_and_writes_the_file(solved) -> None:
    result, out = solved
    no_traceback(result)
    assert result.exit_code == 0, result.output
    assert out.is_file()
    assert [p.name for p in out.parent.iterdir()] == ["x.h5"]  # no temp file left, no figures
    assert "converged" in result.output


def test_solve_prints_the_model_error_with_its_reference_step(solved, stored) -> None:
    """The summary names the reference step the model error was measured with (the plan's
    dt divided into steps of at most MODEL_ERROR_DT) and the stored figure, in mm."""
    from kbplan.sim.verify import MODEL_ERROR_DT, model_error_step

    result, _ = solved
    _, gattrs, *_, prob = stored
    h = model_error_step(prob.dt)
    assert h <= MODEL_ERROR_DT and round(prob.dt / h) * h == pytest.approx(prob.dt)
    text = " ".join(result.output.split())  # the console wraps long lines
    assert f"continuous crane, RK4 at {1e3 * h:g} ms): ddp max " in text
    assert f"{1e3 * gattrs['metric_model_error_max_m']:.2f} mm" in text


def test_root_attributes(stored) -> None:
    root, *_ = stored
    assert root["format"] == "kbplan-result"
    assert isinstance(root["format_version"], int | np.integer)
    # the layout of 0.2.0 (u with its hold, N+1 rows under foh) is version 2
    assert root["format_version"] == 2
    assert root["kbplan_version"] == kbplan.__version__
    created = dt.datetime.fromisoformat(str(root["created"]))
    assert created.tzinfo is not None
    age = dt.datetime.now(dt.UTC) - created
    assert dt.timedelta(seconds=-5) < age < dt.timedelta(hours=1)
    assert root["scenario_name"] == "paper_static_obstacles"
    assert isinstance(root["scenario_yaml"], str) and root["scenario_yaml"]


def test_group_layout(stored) -> None:
    _, ga, data, units, names, sc, prob = stored
    N = sc.task.N
    assert ga["status"] == "converged"
    it = int(ga["iterations"])
    assert it >= 1
    for k in ("solve_time_s", "setup_time_s", "cost"):
        assert math.isfinite(float(ga[k])), k
    assert float(ga["solve_time_s"]) > 0 and float(ga["setup_time_s"]) >= 0
    shapes = {"t": (N + 1,), "x": (N + 1, 20), "u": (N, 4), "payload": (N + 1, 3),
              "constraint_violation": (N + 1,),
              "clearance": (N + 1, len(sc.obstacles.spheres) + (sc.obstacles.ground is not None)),
              "history/cost": (it + 1,), "history/max_violation": (it + 1,)}
    for k, shape in shapes.items():
        assert k in data, k
        assert data[k].shape == shape, (k, data[k].shape, shape)
    assert len(names["x"]) == 20 and len(set(names["x"])) == 20
    assert len(names["u"]) == 4 and len(set(names["u"])) == 4
    assert names["x"][:4] == ["theta1", "theta2", "theta3", "d4"]
    missing = [k for k, u in units.items() if u is None]
    assert not missing, f"datasets without a units attribute: {missing}"
    assert units["ddp/t"] == "s" and units["ddp/payload"] == "m"
    np.testing.assert_allclose(data["t"], np.arange(N + 1) * sc.task.dt, rtol=0, atol=1e-12)
    # the objective without barrier terms, recomputed from the stored trajectory
    assert float(ga["cost"]) == pytest.approx(prob.cost_without_barrier(data["x"], data["u"]),
                                              rel=1e-9)
    # the history is the DDP's: within a barrier stage (one omega) the total cost never rises
    hc, om = data["history/cost"], data["history/omega"]
    assert np.all(np.isfinite(hc))
    same = om[1:] == om[:-1]
    assert np.all((np.diff(hc) <= 1e-9 * np.abs(hc[:-1]))[same])
    assert np.all(np.diff(om) <= 0)  # the shrink schedule only lowers omega


def test_stored_scenario_reloads(stored) -> None:
    root, _, _, _, _, sc, _ = stored
    orig = load_scenario(SCENARIO)
    assert sc.name == orig.name == root["scenario_name"]
    assert sc.task.N == orig.task.N
    for part in ("task", "obstacles", "bounds", "weights", "baumgarte", "barrier", "solver"):
        assert getattr(sc, part) == getattr(orig, part), part
    assert sc.crane_params == orig.crane_params


def test_payload_and_constraint_violation_match_the_model(stored) -> None:
    _, _, data, _, _, sc, prob = stored
    m = prob.model
    X = data["x"]
    pay = np.array([m.payload_position(x[:10]) for x in X])
    np.testing.assert_allclose(data["payload"], pay, rtol=1e-12, atol=1e-12)
    phi = np.array([np.linalg.norm(m.constraints(x[:10])) for x in X])
    np.testing.assert_allclose(data["constraint_violation"], phi, rtol=1e-9, atol=1e-15)
    C = np.array([s.center for s in sc.obstacles.spheres])
    R = np.array([s.radius for s in sc.obstacles.spheres])
    rp = sc.crane_params.payload.radius
    clr = np.linalg.norm(pay[:, None] - C[None], axis=2) - R - rp
    ground = pay[:, 2:] - sc.obstacles.ground.z - rp  # the ground comes last
    np.testing.assert_allclose(data["clearance"], np.hstack([clr, ground]), rtol=1e-12,
                               atol=1e-12)


def test_trajectory_obeys_the_model(stored) -> None:
    """The key property: x[k+1] = step(x[k], u[k]) for every k, from the start rest state."""
    _, _, data, _, _, _, prob = stored
    X, U = data["x"], data["u"]
    m = prob.model
    np.testing.assert_allclose(X[0], prob.x0, rtol=0, atol=1e-12)
    worst = 0.0
    for k in range(len(U)):
        xn = m.step(X[k], U[k])
        worst = max(worst, float(np.linalg.norm(xn - X[k + 1]) / max(1.0, np.linalg.norm(xn))))
    assert worst < 1e-8, worst


def test_exit_0_means_solved(stored) -> None:
    """Exit code 0 promises: converged and every hard constraint met (checked from the data)."""
    _, ga, data, _, _, sc, prob = stored
    X, U = data["x"], data["u"]
    b = sc.bounds
    tol = 1e-6
    for name, i in (("d4", 3), ("d6", 5), ("d8", 7)):
        lo, hi = getattr(b, name)
        assert lo - tol <= X[:, i].min() and X[:, i].max() <= hi + tol, name
    assert np.abs(X[:, 8:10]).max() <= math.radians(b.phi_max_deg) + tol
    assert np.all(U >= np.array(b.u_min) - tol) and np.all(U <= np.array(b.u_max) + tol)
    assert data["clearance"].min() >= sc.obstacles.d_safe - tol
    assert list(ga["violations"]) == []
    goal = prob.model.payload_position(prob.xg[:10])
    assert np.linalg.norm(data["payload"][-1] - goal) < 0.10  # m: the payload arrives


# -- solve: options and errors -----------------------------------------------------------------
def test_max_iter_gives_exit_3_and_status(tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    result = invoke("solve", SCENARIO, "--no-plots", "--out", out,
                    "--set", "solver.ddp.max_iter=2")
    no_traceback(result)
    assert result.exit_code == 3, result.output
    with h5py.File(out, "r") as f:
        assert f["ddp"].attrs["status"] == "max_iter"
        assert int(f["ddp"].attrs["iterations"]) == 2
        assert f["ddp/history/cost"].shape == (3,)
        assert yaml.safe_load(f.attrs["scenario_yaml"])["solver"]["ddp"]["max_iter"] == 2


@pytest.mark.parametrize(("item", "expected", "code"), [
    ("solver.ddp.max_itr=2", ["solver.ddp.max_itr", "unknown key"], 1),
    ("task.dt=abc", ["task.dt", "'abc'"], 1),
    ("task.dt=-1", ["task.dt", "-1"], 1),
    ("barrier.schedule=sometimes", ["barrier.schedule", "'sometimes'"], 1),
    ("obstacles.spheres.0.radius=1", ["obstacles.spheres", "not a mapping"], 1),
    ("name.first=x", ["name", "not a mapping"], 1),
    # not key.path=value at all: a usage error (exit 2), as Typer's own
    ("task.horizon", ["task.horizon", "key.path=value"], 2),
    ("=3", ["'=3'", "key.path=value"], 2),
    ("task.dt=[0.1", ["task.dt", "'[0.1'"], 2),
])
def test_bad_set(tmp_path: Path, item: str, expected: list[str], code: int) -> None:
    out = tmp_path / "r.h5"
    result = invoke("solve", SCENARIO, "--no-plots", "--out", out, "--set", item)
    no_traceback(result)
    assert result.exit_code == code, result.output
    for s in expected:
        assert s in result.output, (s, result.output)
    assert not out.exists()


def test_unknown_backend(tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    result = invoke("solve", SCENARIO, "--no-plots", "--out", out, "--backend", "snopt")
    no_traceback(result)
    assert result.exit_code == 2
    for s in ("'snopt'", "ddp", "ipopt"):
        assert s in result.output
    result = invoke("solve", SCENARIO, "--no-plots", "--out", out, "--backend", "ddp:bogus")
    assert result.exit_code == 2
    for s in ("'bogus'", "fixed", "shrink"):
        assert s in result.output
    assert not out.exists()


@pytest.mark.parametrize("target", ["missing.yaml", "folder"])
def test_missing_or_unreadable_scenario(tmp_path: Path, target: str) -> None:
    (tmp_path / "folder").mkdir()
    result = invoke("solve", tmp_path / target, "--no-plots", "--out", tmp_path / "r.h5")
    no_traceback(result)
    assert result.exit_code == 1
    assert target in result.output
    assert not (tmp_path / "r.h5").exists()


def test_usage_error_is_exit_2() -> None:
    result = invoke("solve", SCENARIO, "--no-plots", "--no-such-option")
    assert result.exit_code == 2
    assert invoke("frobnicate").exit_code == 2


def test_help() -> None:
    result = invoke("-h")
    assert result.exit_code == 0
    for cmd in ("solve", "compare", "plot", "validate", "scenarios", "regress"):
        assert cmd in result.output
    result = invoke("solve", "-h")
    assert result.exit_code == 0
    for opt in ("--backend", "--out", "--set", "--no-plots", "--quiet"):
        assert opt in result.output


def test_version() -> None:
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.output.strip() == f"kbplan {kbplan.__version__}"
    assert kbplan.__version__ == importlib.metadata.version("kbplan")


def test_version_subprocess() -> None:
    proc = subprocess.run([sys.executable, "-m", "kbplan", "--version"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"kbplan {kbplan.__version__}"


# -- validate, scenarios -----------------------------------------------------------------------
def test_validate_shipped_scenarios() -> None:
    assert len(SHIPPED) >= 3  # the paper's three, and any beyond
    result = invoke("validate", *SHIPPED)
    no_traceback(result)
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.output.splitlines() if ln.startswith("ok ")]
    assert len(lines) == len(SHIPPED)
    for p in SHIPPED:
        sc = load_scenario(p)
        assert any(str(p) in ln and sc.name in ln and f"N = {sc.task.N}" in ln for ln in lines)


def test_scenarios_lists_the_shipped_ones() -> None:
    result = invoke("scenarios")
    no_traceback(result)
    assert result.exit_code == 0
    rows = [ln for ln in result.output.splitlines() if any(f" {p.stem} " in ln for p in SHIPPED)]
    assert len(rows) == len(SHIPPED)
    for p in SHIPPED:
        sc = load_scenario(p)
        row = next(r for r in rows if f" {p.stem} " in r)
        assert f" {sc.task.N} " in row and "invalid" not in row


def test_scenarios_empty_folder(tmp_path: Path) -> None:
    result = invoke("scenarios", "--dir", tmp_path)
    no_traceback(result)
    assert result.exit_code == 1
    assert "no scenario files" in result.output


# -- compare -----------------------------------------------------------------------------------
def test_compare_two_ddp_variants(tmp_path: Path) -> None:
    out = tmp_path / "cmp" / "compare.h5"
    result = invoke("compare", "ddp", "ddp:fixed", "--scenario", SCENARIO, "--no-plots",
                    "--out", out)
    no_traceback(result)
    assert result.exit_code in (0, 3), result.output
    assert [p.name for p in out.parent.iterdir()] == ["compare.h5"]
    with h5py.File(out, "r") as f:
        runs = [str(r) for r in f.attrs["runs"]]
        groups = [k for k in f if isinstance(f[k], h5py.Group) and "x" in f[k]]
        assert len(runs) == 2 and sorted(groups) == sorted(runs) and len(set(runs)) == 2
        assert runs[0] == "ddp" and runs[1].startswith("ddp")
        g0, g1 = f[runs[0]], f[runs[1]]
        assert g0.attrs["backend"] == g1.attrs["backend"] == "ddp"
        # the scenario's schedule (shrink) for plain ddp, the variant's for ddp:fixed
        assert load_scenario(SCENARIO).barrier.schedule == "shrink"
        assert g0.attrs["metric_barrier_schedule_shrink"] == 1.0
        assert g1.attrs["metric_barrier_schedule_shrink"] == 0.0
        # one problem: the same time grid and start state
        np.testing.assert_array_equal(g0["t"][()], g1["t"][()])
        np.testing.assert_array_equal(g0["x"][0], g1["x"][0])
        ok = all(g.attrs["status"] == "converged" and len(g.attrs["violations"]) == 0
                 for g in (g0, g1))
    assert result.exit_code == (0 if ok else 3)


# -- regress -----------------------------------------------------------------------------------
@pytest.fixture
def baseline() -> dict:
    return json.loads((BASELINES / "paper_static_obstacles__ddp.json").read_text())


def _all_ok(base: dict, new: dict) -> bool:
    return all(ok for _, _, _, ok, _ in compare_metrics(base, new))


def test_compare_metrics_equal_passes(baseline: dict) -> None:
    rows = compare_metrics(baseline, dict(baseline, _solve_time_s=1.0))
    assert {r[0] for r in rows} == set(baseline)
    assert all(r[3] for r in rows)


@pytest.mark.parametrize("factor", [1.01, 0.99])
def test_compare_metrics_cost_change_fails(baseline: dict, factor: float) -> None:
    new = dict(baseline, cost=baseline["cost"] * factor)
    rows = {r[0]: r[3] for r in compare_metrics(baseline, new)}
    assert rows["cost"] is False
    assert all(ok for k, ok in rows.items() if k != "cost")


def test_compare_metrics_cost_within_tolerance_passes(baseline: dict) -> None:
    rel = TOLERANCES["cost"].rel
    assert _all_ok(baseline, dict(baseline, cost=baseline["cost"] * (1 + rel / 2)))


def test_compare_metrics_status_flip_fails(baseline: dict) -> None:
    assert not _all_ok(baseline, dict(baseline, status="max_iter"))
    assert not _all_ok(baseline, dict(baseline, feasible=not baseline["feasible"]))


@pytest.mark.parametrize("delta", [-3, -1, 1, 3])
def test_compare_metrics_iterations_within_3_pass(baseline: dict, delta: int) -> None:
    assert _all_ok(baseline, dict(baseline, iterations=baseline["iterations"] + delta))


def test_compare_metrics_iterations_far_off_fail(baseline: dict) -> None:
    assert not _all_ok(baseline, dict(baseline, iterations=baseline["iterations"] * 2 + 10))


def test_compare_metrics_missing_extra_nan(baseline: dict) -> None:
    new = dict(baseline)
    del new["max_sway_deg"]
    assert not _all_ok(baseline, new)
    assert not _all_ok(baseline, dict(baseline, min_clearance_9_m=1.0))
    assert not _all_ok(baseline, dict(baseline, terminal_error_m=float("nan")))


def _copy_baselines(tmp_path: Path) -> Path:
    dst = tmp_path / "baselines"
    shutil.copytree(BASELINES, dst)
    return dst


def _ddp_suite(tmp_path: Path, only: str | None = None) -> Path:
    """The CI suite's fast DDP cases (scenario paths made absolute), as a suite file."""
    cases = yaml.safe_load((ROOT / "scenarios" / "suites" / "ci.yaml").read_text())["cases"]
    keep = [dict(c, scenario=str(ROOT / c["scenario"])) for c in cases
            if str(c.get("backend", "ddp")).startswith("ddp") and not c.get("slow")]
    if only:
        keep = [c for c in keep if Path(c["scenario"]).stem == only
                and c.get("backend", "ddp") == "ddp" and not c.get("set")]
    assert keep
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"cases": keep}))
    return suite


@pytest.mark.baseline
def test_regress_detects_a_changed_baseline(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")  # a narrow terminal: the table widens, never cuts
    dst = _copy_baselines(tmp_path)
    f = dst / "paper_static_obstacles__ddp.json"
    data = json.loads(f.read_text())
    data["cost"] *= 1.10
    f.write_text(json.dumps(data))
    before = {p.name: p.read_bytes() for p in dst.iterdir()}
    result = invoke("regress", "--baselines", dst, "--suite", _ddp_suite(tmp_path))
    no_traceback(result)
    assert result.exit_code != 0, result.output
    bad = [ln for ln in result.output.splitlines() if "REGRESSION" in ln]
    assert len(bad) == 1 and "cost" in bad[0], result.output
    assert "…" not in result.output  # every metric's name whole (min_clearance_payload_m, ...)
    assert {p.name: p.read_bytes() for p in dst.iterdir()} == before  # never rewritten


@pytest.mark.baseline
def test_regress_passes_on_unchanged_baselines(tmp_path: Path) -> None:
    """The same command on the untouched copy passes (so the failure above is the change)."""
    dst = _copy_baselines(tmp_path)
    suite = _ddp_suite(tmp_path, only="paper_static_obstacles")
    result = invoke("regress", "--baselines", dst, "--suite", suite)
    no_traceback(result)
    assert result.exit_code == 0, result.output
    assert "REGRESSION" not in result.output


def test_regress_unreadable_baseline_is_input_error(tmp_path: Path) -> None:
    dst = _copy_baselines(tmp_path)
    (dst / "paper_static_obstacles__ddp.json").write_text("{not json")
    suite = _ddp_suite(tmp_path, only="paper_static_obstacles")
    result = invoke("regress", "--baselines", dst, "--suite", suite)
    no_traceback(result)
    assert result.exit_code == 1
    assert "paper_static_obstacles__ddp.json" in result.output


def test_compare_metrics_unknown_baseline_metric_fails_cleanly(baseline: dict) -> None:
    rows = compare_metrics(dict(baseline, energy_J=1.0), baseline)
    assert [r[3] for r in rows if r[0] == "energy_J"] == [False]


def test_a_result_reruns_from_itself(tmp_path: Path) -> None:
    """`kbplan solve RESULT.h5` replans the scenario stored in the file: same numbers."""
    first = tmp_path / "a.h5"
    second = tmp_path / "b.h5"
    r1 = invoke("solve", str(ROOT / "scenarios" / "paper_no_obstacles.yaml"), "--no-plots",
                "--quiet", "--out", str(first))
    assert r1.exit_code == 0, r1.output
    r2 = invoke("solve", str(first), "--no-plots", "--quiet", "--out", str(second))
    assert r2.exit_code == 0, r2.output
    with h5py.File(first, "r") as a, h5py.File(second, "r") as b:
        assert a.attrs["scenario_yaml"] == b.attrs["scenario_yaml"]
        np.testing.assert_array_equal(a["ddp/x"][()], b["ddp/x"][()])
        np.testing.assert_array_equal(a["ddp/u"][()], b["ddp/u"][()])
    bad = tmp_path / "not_a_result.h5"
    bad.write_bytes(b"nonsense")
    r3 = invoke("solve", str(bad), "--no-plots", "--out", str(tmp_path / "c.h5"))
    assert r3.exit_code == 1 and "not an HDF5 file" in r3.output


@pytest.mark.parametrize(("case", "words"), [
    ({"set": "task.horizon=4.0"}, ["cases[0].set", "'task.horizon=4.0'", "list"]),
    ({"set": [4.0]}, ["cases[0].set", "list"]),
    ({"slow": "no"}, ["cases[0].slow", "'no'", "true or false"]),
    ({"backend": "dpp"}, ["cases[0].backend", "'dpp'", "allowed"]),
    ({"backend": 1}, ["cases[0].backend", "1"]),
    ({"name": 7}, ["cases[0].name", "7"]),
])
def test_a_suite_case_of_a_wrong_type_is_refused(tmp_path: Path, case: dict,
                                                 words: list[str]) -> None:
    """Suite values are checked, not converted: a string 'set' was split into its characters
    (and refused later as a bad override, one per character), 'slow: "no"' read as true (the
    case silently skipped), an unknown backend found only when the case ran."""
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"cases": [{"scenario": str(SCENARIO), **case}]}))
    r = invoke("regress", "--suite", suite, "--baselines", tmp_path)
    no_traceback(r)
    assert r.exit_code == 1, r.output
    for w in words:
        assert w in r.output, (w, r.output)
    assert "case(s)" not in r.output  # refused before any case ran


def test_two_suite_cases_of_one_baseline_name_are_refused(tmp_path: Path) -> None:
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"cases": [
        {"scenario": str(SCENARIO)}, {"scenario": str(SCENARIO), "set": ["task.horizon=4.0"]}]}))
    r = invoke("regress", "--suite", suite, "--baselines", tmp_path)
    no_traceback(r)
    assert r.exit_code == 1 and "cases[1]" in r.output and "'name'" in r.output, r.output


def test_rerunning_a_result_file_without_its_scenario_is_a_clear_error(tmp_path: Path) -> None:
    """A file tagged as a kbplan result but without scenario_yaml (damaged, or written by
    something else) cannot be rerun: exit 1 naming the file and the attribute (a KeyError
    traceback from h5py before)."""
    f = tmp_path / "partial.h5"
    with h5py.File(f, "w") as h:
        h.attrs["format"] = "kbplan-result"
        h.attrs["format_version"] = 1
    r = invoke("solve", f, "--no-plots", "--out", tmp_path / "o.h5")
    no_traceback(r)
    assert r.exit_code == 1 and str(f) in r.output and "scenario_yaml" in r.output, r.output


@pytest.mark.parametrize("command", ["simulate", "plot", "export", "animate"])
def test_an_incomplete_result_file_is_a_clear_error(tmp_path: Path, command: str) -> None:
    """A file tagged as a kbplan result whose run group is missing (damaged, or written by
    something else): every command that reads it exits 1 naming the file and what is
    missing (h5py's KeyError as a traceback before)."""
    f = tmp_path / "partial.h5"
    with h5py.File(f, "w") as h:
        h.attrs["format"] = "kbplan-result"
        h.attrs["format_version"] = 2
        h.attrs["runs"] = np.array(["ddp"], dtype=h5py.string_dtype())
    r = invoke(command, f, *(["--rate", "10"] if command == "export" else []))
    no_traceback(r)
    text = " ".join(r.output.split())
    assert r.exit_code == 1 and "incomplete kbplan result file" in text, r.output
    assert "ddp" in text, r.output


@pytest.mark.parametrize("command", ["solve", "compare", "mpc"])
def test_a_result_file_must_be_named_as_hdf5(tmp_path: Path, command: str) -> None:
    """--out plan.txt wrote an HDF5 file under a text file's name: refused (exit 2, the name
    and the suffixes allowed) before anything is planned."""
    args = [command] + (["ddp", "-s", str(SCENARIO)] if command == "compare" else [str(SCENARIO)])
    r = invoke(*args, "--no-plots", "--out", tmp_path / "plan.txt")
    no_traceback(r)
    text = " ".join(r.output.split())
    assert r.exit_code == 2 and "plan.txt" in text and ".h5" in text, r.output
    assert not (tmp_path / "plan.txt").exists()


def test_simulate_refuses_a_non_hdf5_out(solved, tmp_path: Path) -> None:
    _, stored_file = solved
    r = invoke("simulate", stored_file, "--out", tmp_path / "sim.csv")
    no_traceback(r)
    assert r.exit_code == 2 and "sim.csv" in " ".join(r.output.split()), r.output


def test_the_version_is_the_changelogs_current_one() -> None:
    """The changelog's newest version (its first '## X.Y.Z' heading, after Unreleased) is the
    package's; `kbplan --version` and every result file's kbplan_version say the same (the
    package once said 0.1.0 under a changelog whose 0.2.0 changed the result file)."""
    import re

    versions = re.findall(r"^## (\d+\.\d+\.\d+)\b", (ROOT / "CHANGELOG.md").read_text(),
                          flags=re.M)
    assert versions and versions[0] == kbplan.__version__, versions


def test_the_api_pipeline_is_what_solve_writes(tmp_path: Path) -> None:
    """``kbplan.plan_verified`` (the pipeline of kbplan solve and the sweep) gives the plan,
    the model error and the verify cases kbplan solve writes, and its verdict is solve's exit
    code: two verify cases, one of which cannot hold (open loop at +30 % mass)."""
    sets = ["verify=[{name: ok, feedback: gains}, {name: bad, feedback: none, "
            "mass_scale: 1.3}]", "robust.method=fixed"]
    out = tmp_path / "p.h5"
    r = invoke("solve", ROOT / "scenarios" / "paper_no_obstacles.yaml", "--no-plots", "--out",
               out, "--no-horizon-search", *[a for s in sets for a in ("--set", s)])
    no_traceback(r)
    v = kbplan.plan_verified(load_scenario(ROOT / "scenarios" / "paper_no_obstacles.yaml",
                                           sets))
    run = v.result.runs[0]
    assert r.exit_code == (0 if v.ok else 3) and not v.ok and v.cases == 2
    with h5py.File(out, "r") as f:
        g = f[run.name]
        assert np.array_equal(g["x"][()], run.x) and np.array_equal(g["u"][()], run.u)
        assert g.attrs["metric_model_error_max_m"] == run.metrics["model_error_max_m"]
        for sm in v.sims[run.name]:
            s = g["simulations"][sm.name]
            assert np.array_equal(s["x"][()], sm.x, equal_nan=True)
            assert bool(s.attrs["feasible"]) == sm.feasible
    assert not {sm.name: sm.feasible for sm in v.sims[run.name]}["bad"]
    # the verdict in words names the case that failed, as kbplan solve prints it
    vd = v.verdict()
    assert not vd.ok and {f.case for f in vd.findings} >= {"bad"}
    assert vd.lines()[0] in " ".join(r.output.split())
