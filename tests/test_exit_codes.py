"""Exit codes of the commands a script or CI relies on (0 solved / passed, 1 bad input,
3 unsolved or regressed), and regression tolerances tight enough to see real changes.

The regression runs here write their own baselines first (``--update`` into a temporary
folder), so they test the command, not the numbers stored in the repository.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import pytest
import yaml
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.regress import compare_metrics

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "scenarios" / "paper_static_obstacles.yaml"
FREE = ROOT / "scenarios" / "paper_no_obstacles.yaml"
runner = CliRunner()


@pytest.fixture(autouse=True)
def _wide(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")


def invoke(*args: object):
    result = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result


# -- compare: one failing run among several fails the command ---------------------------------
@pytest.mark.parametrize("short", ["ddp:fixed", "ddp"])
def test_compare_fails_when_one_of_the_runs_fails(tmp_path: Path, short: str,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Of two runs, the first or the second stops at max_iter (constructed: that backend's
    run gets max_iter = 3; from the holding controls DDP takes tens of iterations here), the
    other converges: compare exits 3."""
    import copy

    from kbplan import solvers

    real = solvers.run_backend

    def run_backend(problem, spec, progress=None):  # noqa: ANN001, ANN202
        if spec == short:
            problem = copy.copy(problem)  # the solver reads the settings the problem resolved
            problem.ddp_settings = problem.ddp_settings.model_copy(update={"max_iter": 3})
        return real(problem, spec, progress)

    monkeypatch.setattr(solvers, "run_backend", run_backend)
    out = tmp_path / "c.h5"
    result = invoke("compare", "ddp:fixed", "ddp", "--scenario", STATIC, "--no-plots",
                    "--quiet", "--out", out)
    with h5py.File(out, "r") as f:
        status = {str(r): f[str(r)].attrs["status"] for r in f.attrs["runs"]}
    assert sorted(status.values()) == ["converged", "max_iter"], status  # the premise
    assert result.exit_code == 3, result.output


def test_compare_passes_when_every_run_is_solved(tmp_path: Path) -> None:
    result = invoke("compare", "ddp:fixed", "ddp", "--scenario", STATIC, "--no-plots",
                    "--quiet", "--out", tmp_path / "c.h5")
    assert result.exit_code == 0, result.output


def test_solve_exit_codes(tmp_path: Path) -> None:
    ok = invoke("solve", FREE, "--no-plots", "--quiet", "--out", tmp_path / "a.h5")
    assert ok.exit_code == 0, ok.output
    short = invoke("solve", FREE, "--no-plots", "--quiet", "--out", tmp_path / "b.h5",
                   "--set", "solver.ddp.max_iter=3")
    assert short.exit_code == 3, short.output
    bad = invoke("solve", FREE, "--no-plots", "--out", tmp_path / "c.h5",
                 "--set", "task.dt=-1")
    assert bad.exit_code == 1, bad.output


def test_validate_exit_codes(tmp_path: Path) -> None:
    assert invoke("validate", FREE).exit_code == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(FREE.read_text().replace("horizon: 5.0", "horizon: 5.05"))
    assert invoke("validate", FREE, bad).exit_code == 1


# -- regress ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A one-case suite and baselines written for it by this code."""
    d = tmp_path_factory.mktemp("regress")
    suite = d / "suite.yaml"
    suite.write_text(yaml.safe_dump({"cases": [{"scenario": str(FREE), "backend": "ddp"}]}))
    base = d / "baselines"
    r = runner.invoke(app, ["regress", "--update", "--suite", str(suite),
                            "--baselines", str(base)])
    assert r.exit_code == 0, r.output
    assert [p.name for p in base.iterdir()] == ["paper_no_obstacles__ddp.json"]
    return suite, base


def _regress(suite: Path, base: Path):
    return invoke("regress", "--suite", suite, "--baselines", base)


def test_regress_passes_on_its_own_baselines(fresh) -> None:
    result = _regress(*fresh)
    assert result.exit_code == 0, result.output
    assert "REGRESSION" not in result.output


def test_regress_fails_on_a_changed_metric(fresh, tmp_path: Path) -> None:
    suite, base = fresh
    changed = tmp_path / "b"
    changed.mkdir()
    data = json.loads((base / "paper_no_obstacles__ddp.json").read_text())
    data["cost"] *= 1.01
    (changed / "paper_no_obstacles__ddp.json").write_text(json.dumps(data))
    result = _regress(suite, changed)
    assert result.exit_code == 3, result.output
    bad = [ln for ln in result.output.splitlines() if "REGRESSION" in ln]
    assert len(bad) == 1 and "cost" in bad[0], result.output


def test_regress_fails_without_a_baseline(fresh, tmp_path: Path) -> None:
    """No baseline for any case: said before a case runs (they take minutes), exit 1. One
    missing among others: the cases run, the missing one is reported, exit 3."""
    result = _regress(fresh[0], tmp_path)
    assert result.exit_code == 1, result.output
    assert "no baseline for any" in result.output and "case(s) in" not in result.output
    suite, base = fresh
    two = tmp_path / "two.yaml"
    two.write_text(yaml.safe_dump({"cases": [
        {"scenario": str(FREE), "backend": "ddp"},
        {"scenario": str(FREE), "backend": "ddp", "name": "other"}]}))
    result = _regress(two, base)
    assert result.exit_code == 3, result.output
    assert "other: no baseline" in result.output and "2 case(s) in" in result.output


# -- tolerances: a real change is flagged, float noise is not ---------------------------------
TEMPLATE = {"status": "converged", "feasible": True, "cost": 20.5, "iterations": 43,
            "max_sway_deg": 9.99, "max_phi_m": 0.0022, "terminal_error_m": 0.009,
            "min_clearance_1_m": 0.1, "min_clearance_2_m": 0.35,
            "min_clearance_cable_m": -0.58}
# (metric, a change a regression run must flag, a change it must let pass)
CHANGES = [
    ("cost", lambda v: v * 1.01, lambda v: v * (1 + 1e-6)),
    ("iterations", lambda v: v * 2 + 5, lambda v: v + 1),
    ("max_sway_deg", lambda v: v + 0.2, lambda v: v + 1e-3),
    ("max_phi_m", lambda v: v * 2, lambda v: v * 1.05),
    ("terminal_error_m", lambda v: v + 0.01, lambda v: v + 1e-4),
    ("min_clearance_1_m", lambda v: v - 0.02, lambda v: v - 1e-4),
    ("min_clearance_2_m", lambda v: v + 0.02, lambda v: v + 1e-4),
    ("min_clearance_cable_m", lambda v: v - 0.02, lambda v: v + 1e-4),
    ("status", lambda v: "max_iter", lambda v: v),
    ("feasible", lambda v: not v, lambda v: v),
]


def _flagged(metric: str, value: object) -> set[str]:
    rows = compare_metrics(TEMPLATE, dict(TEMPLATE, **{metric: value}))
    return {k for k, _, _, ok, _ in rows if not ok}


@pytest.mark.parametrize(("metric", "big", "small"), CHANGES, ids=[c[0] for c in CHANGES])
def test_a_real_change_is_flagged_and_noise_is_not(metric: str, big, small) -> None:
    assert _flagged(metric, big(TEMPLATE[metric])) == {metric}
    assert _flagged(metric, small(TEMPLATE[metric])) == set()


def test_every_baseline_metric_has_a_change_above() -> None:
    """A metric added to the baselines needs its own line in CHANGES."""
    stored = json.loads((ROOT / "results" / "baselines" /
                         "static_obstacles_cable__ddp.json").read_text())
    names = {"min_clearance_m" if k.startswith("min_clearance_") else k for k in stored}
    covered = {"min_clearance_m" if k.startswith("min_clearance_") else k
               for k, _, _ in CHANGES}
    assert names <= covered
