"""What a new user meets first: the commands from any folder, no silent overwrite, exit codes,
--help, the iteration table and tables that never cut a name (issue: newcomer findings)."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import pytest
import yaml
from rich.console import Console
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.io.progress import IterationPrinter, shown
from kbplan.regress import default_baselines, load_suite
from kbplan.shipped import default_suite, scenario_dir, shipped_scenarios

ROOT = Path(__file__).resolve().parents[1]
FAST = ROOT / "scenarios" / "paper_ipopt_comparison.yaml"
runner = CliRunner()


@pytest.fixture(autouse=True)
def _elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test here runs in an empty folder outside the repository."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "200")


def invoke(*args: object):
    return runner.invoke(app, [str(a) for a in args])


def test_shipped_scenarios_are_the_repository_folder() -> None:
    """The package's scenarios are the repository's scenarios/ (one copy), found from here."""
    assert scenario_dir().resolve() == (ROOT / "scenarios").resolve()
    assert [p.name for p in shipped_scenarios()] == sorted(
        p.name for p in (ROOT / "scenarios").glob("*.yaml"))
    assert default_suite().resolve() == (ROOT / "scenarios" / "suites" / "ci.yaml").resolve()


def test_compare_without_a_scenario_runs_the_papers_comparison(tmp_path: Path) -> None:
    result = invoke("compare", "ddp", "ipopt", "--no-plots", "--quiet")
    assert result.exit_code in (0, 3), result.output
    out = tmp_path / "results" / "paper_ipopt_comparison" / "compare.h5"
    assert out.is_file(), result.output
    with h5py.File(out, "r") as f:
        assert [str(r) for r in f.attrs["runs"]] == ["ddp", "ipopt"]
        assert f.attrs["scenario_name"] == "paper_ipopt_comparison"


def test_solve_takes_a_shipped_scenario_by_name(tmp_path: Path) -> None:
    result = invoke("solve", "paper_ipopt_comparison", "--no-plots", "--quiet",
                    "--out", tmp_path / "r.h5")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r.h5").is_file()


def test_regress_finds_the_default_suite_from_any_folder() -> None:
    cases = load_suite(None)
    assert cases
    for c in cases:
        assert c.scenario.is_file(), c.scenario
        assert c.scenario.resolve().parent == (ROOT / "scenarios").resolve()
    assert default_baselines(default_suite()).resolve() == (ROOT / "results" / "baselines")


@pytest.mark.parametrize("cases", [[], [{"scenario": str(FAST), "slow": True}]])
def test_regress_without_cases_fails_and_says_where_it_looked(tmp_path: Path,
                                                              cases: list) -> None:
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"cases": cases}))
    result = invoke("regress", "--suite", suite)
    assert result.exit_code == 1, result.output
    assert str(suite) in result.output.replace("\n", "")
    assert "no regression case" in result.output
    if cases:
        assert "--all" in result.output
    missing = invoke("regress", "--suite", tmp_path / "nope.yaml")
    assert missing.exit_code == 1 and "nope.yaml" in missing.output


def test_scenarios_lists_shipped_and_local_ones(tmp_path: Path) -> None:
    (tmp_path / "scenarios").mkdir()
    mine = yaml.safe_load(FAST.read_text())
    mine["name"] = "my_own"
    (tmp_path / "scenarios" / "mine.yaml").write_text(yaml.safe_dump(mine))
    result = invoke("scenarios")
    assert result.exit_code == 0, result.output
    for p in shipped_scenarios():
        assert f" {p.stem} " in result.output
    assert "scenarios/mine.yaml" in result.output


def _solve(out: Path, *extra: object):
    return invoke("solve", FAST, "--quiet", "--out", out, *extra)


def test_a_result_is_never_overwritten_without_force(tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    first = _solve(out, "--no-plots")
    assert first.exit_code == 0, first.output
    before = out.read_bytes()
    second = _solve(out, "--no-plots")
    assert second.exit_code == 0, second.output
    assert out.read_bytes() == before
    assert (tmp_path / "r_2.h5").is_file()
    text = second.output.replace("\n", "")
    assert "r_2.h5" in text and "--force" in text
    third = _solve(out, "--no-plots", "--force")
    assert third.exit_code == 0
    assert not (tmp_path / "r_3.h5").exists()
    assert out.read_bytes() != before  # rewritten (a new creation time at least)


def test_default_names_get_a_counter(tmp_path: Path) -> None:
    for _ in range(2):
        assert invoke("solve", FAST, "--quiet", "--no-plots").exit_code == 0
    folder = tmp_path / "results" / "paper_ipopt_comparison"
    assert sorted(p.name for p in folder.iterdir()) == ["ddp.h5", "ddp_2.h5"]


def test_force_removes_figures_of_the_old_result(tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    assert _solve(out, "--format", "svg").exit_code == 0
    figs = tmp_path / "r_figures"
    old = sorted(p.stem for p in figs.glob("*.svg"))
    assert old
    assert _solve(out, "--format", "png", "--force").exit_code == 0
    assert not list(figs.glob("*.svg"))  # no stale figure beside the new ones
    assert sorted(p.stem for p in figs.glob("*.png")) == old


@pytest.mark.parametrize("args", [
    ("solve", FAST, "--backend", "snopt"),
    ("solve", FAST, "--backend", "ddp:bogus"),
    ("solve", FAST, "--format", "jpg"),
    ("compare", "ddp", "cplex"),
    ("compare", "ddp", "--format", "jpg"),
])
def test_usage_errors_exit_2(tmp_path: Path, args: tuple) -> None:
    result = invoke(*args, "--no-plots", "--out", tmp_path / "r.h5")
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "r.h5").exists()


def test_plot_unknown_format_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    assert _solve(out, "--no-plots").exit_code == 0
    result = invoke("plot", out, "--format", "jpg")
    assert result.exit_code == 2 and "png, pdf, svg" in result.output


@pytest.mark.parametrize("cmd", ["solve", "compare", "plot", "validate", "scenarios",
                                 "regress"])
def test_help_is_whole_at_80_columns(monkeypatch: pytest.MonkeyPatch, cmd: str) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    result = invoke(cmd, "--help")
    assert result.exit_code == 0
    assert "<bool>" not in result.output
    assert "…" not in result.output  # nothing cut off
    if cmd == "solve":
        assert "results/NAME/BACKEND.h5" in result.output
        assert "result file" in result.output


def test_iteration_table_is_chosen_by_iteration_and_marks_gaps() -> None:
    con = Console(width=120, record=True, highlight=False)
    prog = IterationPrinter(con, quiet=False)
    last = 137
    for it in range(last + 1):
        prog({"iter": it, "cost": 1.0 / (it + 1)})
    prog.flush()
    lines = con.export_text().splitlines()[1:]  # after the header
    printed = [int(ln.split()[0]) for ln in lines if ln.strip() != "..."]
    assert printed == [k for k in range(last + 1) if shown(k)] + [last]
    # a row of dots exactly where rows were left out
    for a, b, ln in zip(lines, lines[1:], lines[2:], strict=False):
        if b.strip() == "...":
            assert int(ln.split()[0]) > int(a.split()[0]) + 1
    gaps = sum(1 for x, y in zip(printed, printed[1:], strict=False) if y > x + 1)
    assert sum(1 for ln in lines if ln.strip() == "...") == gaps


def test_summary_table_never_cuts_a_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "60")
    result = invoke("compare", "ddp", "ddp:fixed", "ddp:shrink", "--scenario",
                    ROOT / "scenarios" / "static_obstacles_cable.yaml", "--no-plots",
                    "--quiet", "--out", tmp_path / "c.h5")
    assert result.exit_code in (0, 3), result.output
    assert "…" not in result.output
    for name in ("ddp_fixed", "ddp_shrink"):
        assert re.search(rf"\b{name}\b", result.output), result.output


def test_print_table_widens_past_the_terminal_instead_of_cutting() -> None:
    """A table whose columns together need more than the terminal's width (the verify table of
    the executable scenario at 80 columns) is printed wider, every header whole."""
    import io

    from rich.console import Console
    from rich.table import Table

    from kbplan.io.tables import print_table

    names = ["metric", "plan", "mass0.9", "nominal", "mass1.1", "delay0.1_predict",
             "delay0.1_predict_mass1.1"]
    t = Table()
    for n in names:
        t.add_column(n)
    t.add_row(*["0.123"] * len(names))
    out = io.StringIO()
    print_table(t, Console(file=out, width=80))
    text = out.getvalue()
    assert "…" not in text
    assert all(n in text for n in names)
    assert max(len(ln) for ln in text.splitlines()) > 80


@pytest.mark.parametrize("args", [
    ["solve", "paper_static_obstacles", "-b", "ipopt"],
    ["solve", "paper_static_obstacles", "-b", "ipopt:dae_index1"],
    ["compare", "ddp", "ipopt:dae", "-s", "paper_static_obstacles"],
])
def test_a_dae_transcription_with_first_order_hold_is_refused_before_solving(
        tmp_path: Path, args: list[str]) -> None:
    """The DAE transcriptions hold the controls: with task.hold: foh they are refused with
    exit 1 and a message naming the scenario, the setting and what to use, before anything is
    solved or written (a Python traceback after DDP had run, for compare, before)."""
    out = tmp_path / "r" / "r.h5"
    r = invoke(*args, "--set", "task.hold=foh", "--no-plots", "--out", out)
    assert "Traceback" not in r.output, r.output
    assert isinstance(r.exception, SystemExit) and r.exit_code == 1, (r.exception, r.output)
    assert "task.hold: foh" in r.output and "ipopt:baumgarte" in r.output, r.output
    assert "paper_static_obstacles" in r.output
    assert "iter" not in r.output and not out.parent.exists()
