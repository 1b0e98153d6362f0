"""Settings profiles (``profile:``) and the ``uncertainty:`` block (issue 22)."""

from __future__ import annotations

import pytest
import yaml

from kbplan.errors import ScenarioError
from kbplan.ocp.profiles import DEFAULT_PROFILE, PROFILES, Uncertainty
from kbplan.ocp.scenario import load_scenario, loads_scenario, scenario_from_data
from kbplan.shipped import shipped_scenario, shipped_scenarios

TASK = {"start": {"payload": [4.7321, 8.1962, 3.0]},
        "goal": {"payload": [-4.7321, 8.1962, 3.0]}, "horizon": 5.0}


def _dump(sc) -> dict:
    d = sc.model_dump(mode="json")
    for k in ("name", "description"):
        d.pop(k)
    return d


def test_executable_profile_is_the_shipped_executable_scenario() -> None:
    # the shipped file with every setting written out, and the same task with none of them
    full = load_scenario(shipped_scenario("static_obstacles_executable"))
    raw = yaml.safe_load(shipped_scenario("static_obstacles_executable").read_text())
    bare = {"name": "bare", "crane": raw["crane"], "obstacles": {"spheres":
            raw["obstacles"]["spheres"]}, "task": {k: raw["task"][k] for k in
                                                     ("start", "goal", "horizon")}}
    assert DEFAULT_PROFILE == "executable"
    assert _dump(scenario_from_data(bare, "<bare>")) == _dump(full)


def test_paper_profile_lays_nothing_under() -> None:
    assert PROFILES["paper"] == {}
    sc = scenario_from_data({"name": "p", "profile": "paper", "task": TASK}, "<p>")
    assert (sc.task.integrator, sc.task.hold, sc.task.coordinates) == ("euler", "zoh", "full")
    assert sc.verify == [] and sc.uncertainty is None and sc.margins.force_fraction == 0.0


def test_every_paper_scenario_names_its_profile() -> None:
    for p in shipped_scenarios():
        raw = yaml.safe_load(p.read_text())
        if p.stem.startswith("paper_"):
            assert raw.get("profile") == "paper", p.name


def test_minimal_task_is_short_and_takes_the_default() -> None:
    p = shipped_scenario("minimal_task")
    assert p is not None and len(p.read_text().splitlines()) <= 15
    raw = yaml.safe_load(p.read_text())
    assert set(raw) <= {"name", "description", "crane", "task", "obstacles"}
    assert set(raw["task"]) <= {"start", "goal", "horizon"}
    sc = load_scenario(p)
    assert sc.profile == "executable" and sc.task.hold == "foh"
    assert [c.name for c in sc.verify] == ["mass0.9", "nominal", "mass1.1",
                                           "delay0.1_predict", "delay0.1_predict_mass1.1"]


def test_the_file_wins_key_by_key() -> None:
    sc = scenario_from_data({"name": "w", "task": {**TASK, "horizon": 6.0},
                             "margins": {"sway_deg": 2.0}}, "<w>")
    assert sc.task.horizon == 6.0 and sc.task.integrator == "rk4"
    assert sc.margins.sway_deg == 2.0 and sc.margins.force_fraction == 0.1
    own = [{"name": "only", "feedback": "track"}]
    assert [c.name for c in scenario_from_data({"name": "w", "task": TASK, "verify": own},
                                               "<w>").verify] == ["only"]


def test_uncertainty_writes_the_cases() -> None:
    u = Uncertainty(mass_scale=(0.8, 1.2), cable_scale=(0.95, 1.05), delay_s=0.2,
                    delay_goal_tolerance=None)
    cases = u.cases()
    assert [c["name"] for c in cases] == ["mass0.8", "nominal", "mass1.2", "cable0.95",
                                          "cable1.05", "delay0.2_predict",
                                          "delay0.2_predict_mass1.2"]
    assert cases[-1] == {"name": "delay0.2_predict_mass1.2", "feedback": "track",
                         "delay_s": 0.2, "predict": True, "mass_scale": 1.2}
    assert [c["name"] for c in Uncertainty().cases()] == ["nominal"]
    sc = scenario_from_data({"name": "u", "task": TASK, "uncertainty": {
        "mass_scale": [0.85, 1.15], "cable_scale": [0.9, 1.1]}}, "<u>")
    names = [c.name for c in sc.verify]
    assert names[:3] == ["mass0.85", "nominal", "mass1.15"] and "cable1.1" in names
    assert sc.verify[-1].goal_tolerance == 0.05 and sc.verify[-1].mass_scale == 1.15


def test_resolved_scenario_reloads_the_same() -> None:
    sc = scenario_from_data({"name": "r", "task": TASK, "uncertainty": {"delay_s": 0.1}}, "<r>")
    text = sc.to_yaml()
    assert loads_scenario(text).to_yaml() == text


@pytest.mark.parametrize("data, words", [
    ({"profile": "fast"}, ["profile: unknown profile 'fast'", "allowed: paper, executable"]),
    ({"uncertainty": {"mass_scale": [1.1, 0.9]}}, ["uncertainty", "lowest 1.1 is above"]),
    ({"uncertainty": {"mass": [0.9, 1.1]}}, ["uncertainty.mass: unknown key", "mass_scale"]),
])
def test_bad_profile_or_uncertainty_is_named(data: dict, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as e:
        scenario_from_data({"name": "b", "task": TASK, **data}, "<b>")
    assert all(w in str(e.value) for w in words), str(e.value)


def test_a_problem_with_a_profile_field_says_where_it_came_from() -> None:
    with pytest.raises(ScenarioError) as e:
        scenario_from_data({"name": "z", "task": {**TASK, "hold": "zoh"}}, "<z>")
    text = str(e.value)
    assert "task.coordinates: reduced needs task.hold: foh" in text
    assert "[task.coordinates comes from the executable profile: set it in the file, or " \
        "write profile: paper]" in text
    with pytest.raises(ScenarioError) as e:  # given in the file: no note
        scenario_from_data({"name": "z", "task": {**TASK, "hold": "zoh",
                                                  "coordinates": "reduced"}}, "<z>")
    assert "task.coordinates: reduced needs" in str(e.value)
    assert "[task.coordinates comes from" not in str(e.value)
