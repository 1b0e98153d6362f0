"""task.slew: a payload goal's slew angle is the short way round by default, or the way the
scenario asks, within the crane's slew range (issue 22)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbplan.errors import ScenarioError
from kbplan.ocp.scenario import crane_model, goal_slew, scenario_from_data, task_states

# the issue's +74 deg task: the goal's bearing is -165.3 deg, the start's +121.2 deg
START = [-4.9134, 8.1263, 2.1141]
GOAL = [-9.1176, -2.387, 4.2251]


def _data(slew=None, limits=None, goal=None) -> dict:
    crane = {"preset": "default", "overrides": {"payload": {"mass": 2000.0}}}
    if limits is not None:
        crane["overrides"]["limits"] = {"slew_range_deg": limits}
    task = {"start": {"payload": START}, "goal": goal or {"payload": GOAL}, "horizon": 5.0}
    if slew is not None:
        task["slew"] = slew
    return {"name": "slew", "crane": crane, "task": task, "obstacles": {}}


def _slew_deg(data: dict) -> tuple[float, float]:
    sc = scenario_from_data(data, "<test>")
    x0, xg = task_states(crane_model(sc), sc)
    return math.degrees(x0[0]), math.degrees(xg[0] - x0[0])


def test_issue_task_slews_the_short_way_by_default() -> None:
    start, slew = _slew_deg(_data())
    assert start == pytest.approx(121.16, abs=0.05)
    assert 70.0 < slew < 78.0  # +73.5 deg, not the -286.5 deg of the (-180, 180] goal angle


@pytest.mark.parametrize("slew, lo, hi", [
    ("positive", 70.0, 78.0), ("negative", -290.0, -282.0), ("shortest", 70.0, 78.0),
    (194.67, 70.0, 78.0), (-165.33, -290.0, -282.0), (554.67, 430.0, 438.0)])
def test_slew_as_asked(slew, lo: float, hi: float) -> None:
    assert lo < _slew_deg(_data(slew))[1] < hi


def test_slew_range_of_the_crane_is_kept() -> None:
    # a column with stops at +-180 deg: the goal is reached the long way, the only one there
    assert -290.0 < _slew_deg(_data(limits=[-180.0, 180.0]))[1] < -282.0
    with pytest.raises(ScenarioError, match=r"task.slew: positive: no slew from theta1 = "
                       r"121.16 deg .* within the crane's limits.slew_range_deg \[-180, 180\]"):
        _slew_deg(_data("positive", limits=[-180.0, 180.0]))


@pytest.mark.parametrize("slew, words", [
    (100.0, ["task.slew", "100 deg does not point at the goal", "-165.33"]),
    ("sideways", ["task.slew", "shortest, positive, negative"]),
    (True, ["task.slew", "shortest, positive, negative"])])
def test_bad_slew_is_named(slew, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as e:
        _slew_deg(_data(slew))
    assert all(w in str(e.value) for w in words), str(e.value)


def test_slew_with_a_joint_goal_is_refused() -> None:
    goal = {"joints": {"theta1_deg": 200.0, "theta2_deg": 10.0, "theta3_deg": -30.0, "d4": 1.0}}
    with pytest.raises(ScenarioError, match="theta1_deg is its slew angle already"):
        _slew_deg(_data("negative", goal=goal))
    assert _slew_deg(_data(goal=goal))[1] == pytest.approx(200.0 - 121.158, abs=0.01)


def test_bad_crane_slew_range_is_named() -> None:
    with pytest.raises(ScenarioError, match=r"crane.limits.slew_range_deg: the lower end 90 "
                       "deg must be below the upper end -90 deg"):
        _slew_deg(_data(limits=[90.0, -90.0]))


def test_goal_slew_rules() -> None:
    b = math.radians(-170.0)
    s = math.radians(170.0)
    assert math.degrees(goal_slew(s, b, "shortest")) == pytest.approx(190.0)
    assert math.degrees(goal_slew(s, b, "negative")) == pytest.approx(-170.0)
    # equal ways round: the positive one
    assert math.degrees(goal_slew(0.0, math.pi, "shortest")) == pytest.approx(180.0)
    assert math.degrees(goal_slew(0.0, -math.pi, "shortest")) == pytest.approx(180.0)
    # a goal at the start's own bearing: no turn (positive and negative alike)
    for way in ("shortest", "positive", "negative"):
        assert goal_slew(s, s, way) == s
    # the chosen angle always points along the goal's bearing
    for way in ("shortest", "positive", "negative"):
        a = goal_slew(s, b, way)
        assert np.isclose(math.cos(a), math.cos(b)) and np.isclose(math.sin(a), math.sin(b))


@pytest.mark.slow
def test_issue_task_is_planned_the_short_way() -> None:
    from kbplan.ocp.problem import build_problem
    from kbplan.solvers import run_backend

    run = run_backend(build_problem(scenario_from_data(_data(), "<test>")), "ddp")
    th = np.degrees(run.x[:, 0])
    assert run.ok, run.violations
    assert 70.0 < th[-1] - th[0] < 78.0 and th.max() - th.min() < 80.0
