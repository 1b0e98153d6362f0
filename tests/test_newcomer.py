"""What a new user ran into (issue 24): shipped names from any folder, the scenario API, every
obstacle shape in the animation, nothing overwritten unasked, the messages of the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from kbplan.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_load_scenario_takes_shipped_names_from_any_folder(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's snippet outside the clone: a shipped name, or its path in the repository."""
    from kbplan.scenario import load_scenario, loads_scenario, scenario_from_data

    monkeypatch.chdir(tmp_path)
    sc = load_scenario("paper_static_obstacles")
    assert sc.name == "paper_static_obstacles"
    assert load_scenario("scenarios/paper_static_obstacles.yaml").to_yaml() == sc.to_yaml()
    assert loads_scenario(sc.to_yaml()).to_yaml() == sc.to_yaml()
    import yaml

    assert scenario_from_data(yaml.safe_load(sc.to_yaml()), "x").name == sc.name
    from kbplan.errors import KbplanError

    with pytest.raises(KbplanError, match="no_such_scenario"):
        load_scenario("no_such_scenario")


# -- a short paper plan, written once ------------------------------------------------------
@pytest.fixture(scope="module")
def result_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("nc") / "ddp.h5"
    res = runner.invoke(app, ["solve", "paper_static_obstacles", "--no-plots", "--quiet",
                              "--set", "solver.ddp.max_iter=3", "--out", str(out)])
    assert res.exit_code in (0, 3), res.output
    return out


def test_plot_keeps_existing_figures_unless_forced(result_file: Path, tmp_path: Path) -> None:
    folder = tmp_path / "figs"
    folder.mkdir()
    (folder / "cost.png").write_bytes(b"mine")
    res = runner.invoke(app, ["plot", str(result_file), "--out", str(folder)])
    assert res.exit_code == 0, res.output
    assert (folder / "cost.png").read_bytes() == b"mine"
    assert (tmp_path / "figs_2" / "cost.png").is_file() and "--force" in res.output
    res = runner.invoke(app, ["plot", str(result_file), "--out", str(folder), "--force"])
    assert res.exit_code == 0 and (folder / "cost.png").read_bytes() != b"mine"


def test_simulate_keeps_a_group_of_the_same_name(result_file: Path) -> None:
    """Default feedback: track (the verify cases' law); a second run of the same settings gets
    a counter, --force replaces."""
    from kbplan.io.result import read_simulations

    args = ["simulate", str(result_file), "--mass-scale", "1.1", "--dt", "0.01"]
    first = runner.invoke(app, args)
    assert first.exit_code in (0, 3), first.output
    names = set(read_simulations(result_file, "ddp"))
    assert any(n.startswith("track") for n in names), names
    (name,) = [n for n in names if n.startswith("track")]
    second = runner.invoke(app, args)
    assert second.exit_code == first.exit_code and f"{name}_2" in second.output
    assert set(read_simulations(result_file, "ddp")) == names | {f"{name}_2"}
    third = runner.invoke(app, [*args, "--force"])
    assert set(read_simulations(result_file, "ddp")) == names | {f"{name}_2"}, third.output
    verdict = first.output.strip().splitlines()[-1]
    assert verdict.startswith("executed: ") == (first.exit_code == 0)
    assert verdict.startswith("NOT executable") == (first.exit_code == 3)


def test_a_diverged_motion_shows_no_numbers(result_file: Path) -> None:
    from rich.console import Console

    from kbplan.io.report import StoredSimulation
    from kbplan.io.result import read_result
    from kbplan.io.tables import simulation_table
    from kbplan.ocp.scenario import loads_scenario

    res = read_result(result_file)
    run = res.runs[0]
    huge = run.x * 1e40
    sim = StoredSimulation("track", run.t, huge, np.vstack([run.u, run.u[-1]]) * 1e40,
                           run.payload * 1e40,
                           {"deviation_max_m": 1e42, "terminal_error_m": 1e42,
                            "max_sway_deg": 3.4e38, "max_phi_m": 1e30, "diverged_at_s": 4.81,
                            "saturated_fraction": 1.0}, ["diverged"])
    sc = loads_scenario(res.scenario_yaml)
    con = Console(width=300, record=True)
    con.print(simulation_table(run, [sim], res.obstacle_names, sc.bounds))
    text = con.export_text()
    assert "e+4" not in text and "34000000" not in text
    assert text.count("diverged") >= 5 and "VIOLATED" in text


def test_obstacle_texts_do_not_repeat_the_word() -> None:
    from kbplan.ocp.constraints.obstacles import obstacle_label

    assert obstacle_label("obstacle 1") == "obstacle 1"
    assert obstacle_label("wall") == "obstacle wall"


def test_crane_file_errors_name_the_file_and_its_key(tmp_path: Path) -> None:
    import yaml

    crane = yaml.safe_load((ROOT / "kbplan" / "crane" / "presets" / "default.yaml").read_text())
    crane["column"]["mass"] = -5
    (tmp_path / "my_crane.yaml").write_text(yaml.safe_dump(crane))
    sc = yaml.safe_load((ROOT / "scenarios" / "paper_static_obstacles.yaml").read_text())
    sc["crane"] = {"path": "my_crane.yaml", "overrides": {"payload": {"mass": -3}}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(sc))
    res = runner.invoke(app, ["validate", str(tmp_path / "s.yaml")])
    assert res.exit_code == 1
    assert "my_crane.yaml: column.mass" in res.output
    assert "crane.overrides.column.mass" not in res.output
    assert "crane.overrides.payload.mass" in res.output


@pytest.mark.parametrize(("mass", "warned"), [(3, True), (49.0, True), (3000, False)])
def test_a_payload_mass_like_tonnes_is_warned_about(mass: float, warned: bool) -> None:
    res = runner.invoke(app, ["validate", "paper_static_obstacles", "--set",
                              f"crane.overrides.payload.mass={mass}"])
    assert res.exit_code == 0, res.output
    assert ("masses are in kg" in res.output) == warned, res.output


def test_model_error_beyond_the_kept_clearance_is_warned_about() -> None:
    from types import SimpleNamespace

    from kbplan.io.notes import model_error_warnings

    sc = SimpleNamespace(obstacles=SimpleNamespace(d_safe=0.1),
                         margins=SimpleNamespace(clearance_m=0.05))
    problem = SimpleNamespace(scenario=sc, obstacles=[SimpleNamespace(avoided=True)])
    res = SimpleNamespace(runs=[SimpleNamespace(name="ddp", metrics={"model_error_max_m": e})
                                for e in (0.17134, 0.149)])
    out = model_error_warnings(res, problem)
    assert len(out) == 1 and "171.34 mm" in out[0] and "150 mm" in out[0]
    problem.obstacles = [SimpleNamespace(avoided=False)]
    assert model_error_warnings(res, problem) == []


def test_the_verdict_says_executable_only_when_every_case_holds() -> None:
    from kbplan.io.notes import outcome_line

    assert outcome_line(True, 5).startswith("[green]executable")
    assert "executable" not in outcome_line(True, 0)
    assert "NOT executable" in outcome_line(False, 5)


def test_sweep_takes_set_and_shipped_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import yaml

    from kbplan.sweep import load_sweep

    monkeypatch.chdir(tmp_path)
    sw = load_sweep("goal_grid", ["solver.ddp.max_iter=7"])
    valid = [c for c in sw.cases if not c.error]  # the grid records unreachable goals
    assert valid and all(yaml.safe_load(c.scenario_yaml)["solver"]["ddp"]["max_iter"] == 7
                         for c in valid)
    assert all(c.overrides[0] == "solver.ddp.max_iter=7" for c in sw.cases)
    res = runner.invoke(app, ["sweep", "scenarios/sweeps/goal_grid.yaml", "--set", "solver"])
    assert res.exit_code == 2 and "key.path=value" in res.output, res.output


def test_default_names_of_animation_and_export(result_file: Path) -> None:
    res = runner.invoke(app, ["export", str(result_file)])
    assert res.exit_code == 0, res.output
    assert (result_file.parent / "ddp_100Hz.csv").is_file()  # --rate 100 by default


def test_regress_without_baselines_says_so_before_running(tmp_path: Path) -> None:
    res = runner.invoke(app, ["regress", "--baselines", str(tmp_path / "none")])
    assert res.exit_code == 1 and "does not exist" in res.output
    assert "case(s) in" not in res.output  # nothing ran
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["regress", "--baselines", str(tmp_path / "empty")])
    assert res.exit_code == 1 and "no baseline for any" in res.output


def test_text_is_not_wrapped_mid_sentence_in_a_pipe() -> None:
    res = runner.invoke(app, ["validate", "paper_static_obstacles", "--set",
                              "crane.overrides.payload.mass=3"])
    line = next(ln for ln in res.output.splitlines() if "masses are in kg" in ln)
    assert line.startswith("warning:") and len(line) > 80


def test_the_side_view_spreads_a_motion_from_x_to_y() -> None:
    """An x-z side view drew a slew from +x to +y as a line; the view along start -> goal puts
    start and goal their horizontal distance apart."""
    from types import SimpleNamespace

    from kbplan.io.plots import side_direction

    start, goal = np.array([9.0, 0.0, 3.0]), np.array([0.0, 9.0, 3.0])
    e = side_direction(SimpleNamespace(limits={"start": start, "goal": goal}))
    assert np.hypot(*e) == pytest.approx(1.0)
    assert (goal[:2] - start[:2]) @ e == pytest.approx(9.0 * np.sqrt(2))
    same = side_direction(SimpleNamespace(limits={"start": start, "goal": start + [0, 0, 1]}))
    assert np.allclose(same, [1.0, 0.0])
