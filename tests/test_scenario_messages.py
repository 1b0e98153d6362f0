"""Messages a user fixing a scenario reads: close-key suggestions, one way of writing field
paths, obstacle names, per-pose inverse kinematics, and why a long Euler horizon diverges."""

from __future__ import annotations

import copy
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from kbplan.crane.model import CraneModel
from kbplan.errors import ScenarioError, UnreachableError
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import crane_model, format_path, load_scenario, scenario_from_data
from kbplan.solvers.ddp import rollout_diverged_message

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "scenarios" / "paper_static_obstacles.yaml").read_text())


def problems(data: dict) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        scenario_from_data(data, "<test>", ROOT / "scenarios")
    return info.value.problems


@pytest.mark.parametrize(("where", "typo", "meant"), [
    (("task",), "horizn", "horizon"),
    (("barrier",), "omgea", "omega"),
    (("solver", "ddp"), "max_iters", "max_iter"),
])
def test_unknown_key_suggests_the_closest(where: tuple, typo: str, meant: str) -> None:
    data = copy.deepcopy(BASE)
    node = data
    for k in where:
        node = node.setdefault(k, {})
    node[typo] = 1
    (line,) = [p for p in problems(data) if typo in p]
    assert line.startswith(".".join(where) + f".{typo}: unknown key")
    assert f"did you mean '{meant}'?" in line
    assert meant in line.split("allowed here: ")[1].split(", ")


def test_unknown_crane_override_suggests_the_closest() -> None:
    data = copy.deepcopy(BASE)
    data["crane"] = {"preset": "default", "overrides": {"payload": {"mas": 800}}}
    (line,) = problems(data)
    assert line.startswith("crane.overrides.payload.mas: unknown key")
    assert "did you mean 'mass'?" in line


def test_no_suggestion_for_a_far_key() -> None:
    data = copy.deepcopy(BASE)
    data["task"]["zzzzqqq"] = 1
    (line,) = problems(data)
    assert "did you mean" not in line and "allowed here: start, goal" in line


def test_paths_are_written_one_way_with_the_obstacle_name() -> None:
    assert format_path(("obstacles", "spheres", 2, "center", 1)) == "obstacles.spheres[2].center[1]"
    data = copy.deepcopy(BASE)
    data["obstacles"]["spheres"][1]["radius"] = -1.0
    data["obstacles"]["spheres"][1]["name"] = "tower"
    (line,) = problems(data)
    assert line.startswith("obstacles.spheres[1].radius (tower):")
    for p in problems(data):
        assert ".spheres." not in p  # never spheres.1


def test_start_inside_an_obstacle_names_it() -> None:
    data = copy.deepcopy(BASE)
    data["obstacles"]["spheres"][0].update(center=list(data["task"]["start"]["payload"]),
                                           name="silo")
    assert any("obstacles.spheres[0] (silo)" in p for p in problems(data))


def _pair(goal_angle: float | None, shared: float | None = None) -> dict:
    data = copy.deepcopy(BASE)
    data["obstacles"]["spheres"] = []
    data["task"]["goal"] = {"payload": [-3.0, 3.0, 9.0]}
    if goal_angle is not None:
        data["task"]["goal"]["outer_boom_angle_deg"] = goal_angle
    if shared is not None:
        data["task"]["outer_boom_angle_deg"] = shared
    return data


def test_start_and_goal_have_their_own_outer_boom_angle() -> None:
    # one shared angle cannot place both (0: the goal is out of reach, 60: the start)
    for shared in (0.0, 60.0):
        ps = problems(_pair(None, shared))
        assert ps and all("unreachable" in p for p in ps)
        assert all("outer_boom_angle_deg" in p and "joints" in p for p in ps)
    sc = scenario_from_data(_pair(60.0), "<test>", ROOT / "scenarios")
    prob = build_problem(sc)
    assert math.degrees(prob.x0[1] + prob.x0[2]) == pytest.approx(0.0, abs=1e-9)
    assert math.degrees(prob.xg[1] + prob.xg[2]) == pytest.approx(60.0, abs=1e-9)
    model = crane_model(sc)
    assert np.allclose(model.payload_position(prob.xg[:10]), [-3.0, 3.0, 9.0], atol=1e-9)


def test_outer_boom_angle_only_with_a_payload_pose() -> None:
    data = copy.deepcopy(BASE)
    data["task"]["goal"] = {"joints": {"theta1_deg": 120, "theta2_deg": 30, "theta3_deg": -30,
                                       "d4": 3.0}, "outer_boom_angle_deg": 10}
    assert any("outer_boom_angle_deg goes with 'payload'" in p for p in problems(data))


@pytest.mark.parametrize("p", [(1e200, 1e200, 1e200), (1e300, 0.0, 0.0), (0.0, 1e308, -1e308)])
def test_far_points_are_unreachable_without_overflow(p: tuple) -> None:
    model = CraneModel()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UnreachableError, match="reach at most"):
            model.rest_state(p)


def test_long_euler_horizon_diverges_and_the_message_says_what_helps() -> None:
    """The property behind the message: over 30 s the open-loop Euler rollout from the holding
    controls is not finite (or huge), the RK4 one stays near rest."""
    ends = {}
    for integ in ("euler", "rk4"):
        sc = load_scenario(ROOT / "scenarios" / "paper_static_obstacles.yaml",
                           ["task.horizon=30", f"task.integrator={integ}", "crane.preset=light"])
        prob = build_problem(sc)
        U = prob.start_controls() * prob.u_scale
        with np.errstate(all="ignore"):
            X = prob.model.rollout(prob.x0, U)
        ends[integ] = float(np.max(np.abs(X[-1] - prob.x0)))
        msg = rollout_diverged_message(prob)
        assert "30 s" in msg and "300 steps" in msg
        if integ == "euler":
            assert "task.integrator: rk4" in msg and "task.dt" in msg
    assert not ends["euler"] < 1e3  # nan, inf or huge
    assert ends["rk4"] < 1.0  # bounded (0.09 measured): RK4 stays near the rest state


def test_the_fast_yaml_parser_reads_what_the_python_one_reads() -> None:
    """libyaml's parser (when PyYAML has it) gives the same data for every shipped file, and
    a document it refuses gets the pure-Python loader's message (duplicate key, its line)."""
    import pickle

    from kbplan.ocp import yamltext as S

    if S._CLoader is None:
        pytest.skip("PyYAML without libyaml")
    files = sorted(ROOT.glob("scenarios/**/*.yaml"))
    assert len(files) > 10
    for f in files:
        text = f.read_text()
        assert pickle.dumps(S._load_with(S._CLoader, text)) == \
            pickle.dumps(S._load_with(S._Loader, text)), f
    with pytest.raises(ScenarioError, match="duplicate key 'a' .first given at line 1"):
        S.parse_yaml("a: 1\nb: 2\na: 3\n", "<dup>")


def test_the_fast_yaml_emitter_writes_what_the_python_one_writes() -> None:
    """A resolved scenario's text (what a sweep case's hash is of) is the same from libyaml's
    emitter as from PyYAML's pure-Python safe dumper, for every shipped scenario and the
    cases of every shipped sweep."""
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.sweep import load_sweep

    scs = [load_scenario(f) for f in sorted(ROOT.glob("scenarios/*.yaml"))]
    for f in sorted(ROOT.glob("scenarios/sweeps/*.yaml")):
        scs += [loads_scenario(c.scenario_yaml) for c in load_sweep(f).valid[:30]]
    assert len(scs) > 40
    for sc in scs:
        data = sc.model_dump(mode="json")
        data["crane"] = {"inline": sc.crane_params.model_dump(mode="json")}
        assert sc.to_yaml() == yaml.safe_dump(data, sort_keys=False)
