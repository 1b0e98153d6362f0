"""The cylinders' dead points: the boom-angle intervals in which a stroke stays within its
bounds (``kbplan.crane.strokes.stroke_angle_range``), the rows that keep a plan on its side
(``bounds.keep_branch``, ``BranchBound``) and their words in the verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbplan.crane.model import CraneModel
from kbplan.crane.strokes import stroke_angle_range, stroke_reenters
from kbplan.ocp.constraints import BranchBound, Trajectory
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import loads_scenario
from kbplan.verdict import parse


@pytest.fixture(scope="module")
def model() -> CraneModel:
    return CraneModel()


def _stroke(model: CraneModel, name: str, a: float) -> float:
    th5, d6, th7, d8 = (model.cylinder_coordinates(a, 0.0) if name == "d6"
                        else model.cylinder_coordinates(0.0, a))
    return d6 if name == "d6" else d8


@pytest.mark.parametrize("name, lo, hi, at_deg", [
    ("d8", 0.0, 1.6, -30.0), ("d6", 0.0, 2.0, 30.0), ("d8", 0.02, 1.58, -10.0),
    ("d6", 0.5, 1.5, 20.0)])
def test_the_interval_ends_where_the_stroke_meets_its_bounds(model, name, lo, hi,
                                                             at_deg) -> None:
    a, b = stroke_angle_range(model, name, lo, hi, math.radians(at_deg))
    assert a < math.radians(at_deg) < b
    ends = sorted([_stroke(model, name, a), _stroke(model, name, b)])
    assert ends == pytest.approx([lo, hi], abs=1e-9)  # this crane's strokes rise with the angle
    inner = [_stroke(model, name, t) for t in np.linspace(a, b, 401)]
    assert min(inner) >= lo - 1e-9 and max(inner) <= hi + 1e-9
    for t in (a - 1e-4, b + 1e-4):  # just past either end the stroke is out of its bounds
        assert not lo <= _stroke(model, name, t) <= hi


def test_the_outer_cylinder_interval_stops_short_of_its_dead_point(model) -> None:
    # the dead point is where the pins line up: the largest d8, found by dense sampling
    th = np.radians(np.linspace(-180.0, 180.0, 14401))
    d8 = np.array([_stroke(model, "d8", t) for t in th])
    dead = th[np.argmax(d8)]
    assert d8.max() > 1.6  # the bound lies below the pins' aligned length
    a, b = stroke_angle_range(model, "d8", 0.0, 1.6, math.radians(-30.0))
    assert b < dead
    # past the dead point the stroke is back within its bounds: the interval there is another
    far = stroke_angle_range(model, "d8", 0.0, 1.6, dead + math.radians(15.0))
    assert far is not None and far[0] > dead > b


def test_no_interval_outside_the_bounds_or_all_the_way_round(model) -> None:
    assert stroke_angle_range(model, "d8", 0.0, 1.6, math.radians(22.3)) is None  # d8 1.614
    assert stroke_angle_range(model, "d8", -5.0, 5.0, 0.0) is None  # any angle keeps it
    with pytest.raises(ValueError, match="d4"):
        stroke_angle_range(model, "d4", 0.0, 5.0, 0.0)


def _traj(th3: np.ndarray, d8: np.ndarray) -> Trajectory:
    X = np.zeros((len(th3), 20))
    X[:, 2], X[:, 7] = th3, d8
    return Trajectory(np.arange(len(th3)) * 0.1, X, np.zeros((len(th3) - 1, 4)),
                      np.zeros((len(th3), 0, 3)))


def test_branch_rows_report_only_the_far_side() -> None:
    lo, hi = math.radians(-120.0), math.radians(10.68)
    c = BranchBound("theta3", 2, lo, hi, "d8", 0.0, 1.6)
    # the far side: theta3 at 40 deg with d8 back within its bounds
    far = c.violations(_traj(np.radians([-30.0, 4.3, 40.4]), np.array([1.3, 1.58, 1.58])),
                       1e-6)
    assert len(far) == 1 and "theta3 passes the dead point of d8: 40.4 deg" in far[0]
    # past the end with the stroke out of its bounds: the stroke row says it, not this one
    assert c.violations(_traj(np.radians([-30.0, 12.0]), np.array([1.3, 1.601])), 1e-6) == []
    assert c.violations(_traj(np.radians([-30.0, 10.0]), np.array([1.3, 1.598])), 1e-6) == []
    # at the end itself, d8 at its bound: the stroke row's, not this one's
    at_end = _traj(np.array([-0.5, hi + 1.3e-6]), np.array([1.3, 1.6]))
    assert c.violations(at_end, 1e-6) == []
    f = parse("plan", far[0])
    assert f.kind == "branch" and f.excess == pytest.approx(40.4 - 10.68, abs=0.05)
    assert "the knuckle (theta3) folds the outer cylinder through its dead point to 40.4 deg" \
        in f.text()


_TASK = """
name: dead_point_task
crane: {preset: default, overrides: {payload: {mass: 2600.0}}}
task:
  start: {payload: [5.723, 3.704, 4.658]}
  goal: {payload: [3.185, 6.656, 1.439]}
  horizon: 5.0
"""


def test_only_an_end_with_another_interval_near_past_it_gets_a_row(model) -> None:
    # gaps to the next interval on the default crane: theta3's upper end 23 deg (the dead
    # point at 22.35 deg between), its lower end 75 deg, theta2's ends 80 and 120 deg
    th3 = stroke_angle_range(model, "d8", 0.0, 1.6, math.radians(-30.0))
    th2 = stroke_angle_range(model, "d6", 0.0, 2.0, math.radians(30.0))
    gap = math.radians(60.0)
    assert stroke_reenters(model, "d8", 0.0, 1.6, th3[1], 1.0, gap)
    assert stroke_reenters(model, "d8", 0.0, 1.6, th3[1], 1.0, math.radians(24.0))
    assert not stroke_reenters(model, "d8", 0.0, 1.6, th3[1], 1.0, math.radians(22.0))
    assert not stroke_reenters(model, "d8", 0.0, 1.6, th3[0], -1.0, gap)
    assert stroke_reenters(model, "d8", 0.0, 1.6, th3[0], -1.0, math.radians(80.0))
    assert not stroke_reenters(model, "d6", 0.0, 2.0, th2[1], 1.0, gap)
    assert not stroke_reenters(model, "d6", 0.0, 2.0, th2[0], -1.0, gap)


def test_the_executable_profile_plans_with_branch_rows_the_paper_without() -> None:
    p = build_problem(loads_scenario(_TASK))
    rows = {c.name: c for c in p.constraints if isinstance(c, BranchBound)}
    assert set(rows) == {"theta3"} and rows["theta3"].ends == ("hi",)
    for c in rows.values():
        assert c.lo < p.x0[c.index] < c.hi and c.lo < p.xg[c.index] < c.hi
    paper = build_problem(loads_scenario(_TASK + "profile: paper\n"))
    assert not any(isinstance(c, BranchBound) for c in paper.constraints)


_FAST = """
name: dead_point_fast
crane: {preset: default, overrides: {payload: {mass: 4100.0}}}
task:
  start: {payload: [-1.431, -8.877, 2.856]}
  goal: {payload: [5.563, 4.72, 1.179]}
  horizon: 5.0
robust: {method: fixed}
"""


def _theta3_plan(text: str) -> tuple[float, float, bool]:
    """(the plan's largest theta3, the branch interval's upper end, converged and clean)."""
    from kbplan.planner import plan_run

    p = build_problem(loads_scenario(_FAST))  # the interval, with or without its rows
    hi = next(c.hi for c in p.constraints if c.name == "theta3")
    run = plan_run(build_problem(loads_scenario(text))).run
    return float(np.max(run.x[:, 2])), hi, run.ok


@pytest.mark.slow
def test_a_plan_keeps_the_knuckle_on_its_side_of_the_dead_point() -> None:
    """Slow: the only test that plans with the executable profile, whose first compile (RK4,
    first-order hold, reduced coordinates) took 94 s of a fresh clone's `make test`.

    A 122 deg slew at the edge of the crane's speed (5 s for a 4.98 s sway-limited move):
    without the branch rows its plan folds the knuckle through the outer cylinder's dead
    point between two nodes (the next test), which no execution follows; with them theta3
    stays within its interval."""
    top, hi, ok = _theta3_plan(_FAST)
    assert ok and top <= hi + 1e-6


@pytest.mark.slow
def test_without_the_rows_the_plan_crosses_the_dead_point() -> None:
    """theta3 from 4 to 53 deg and back between nodes, d8 within its bounds at every node."""
    top, hi, _ = _theta3_plan(_FAST + "bounds: {keep_branch: false}\n")
    assert top > hi + math.radians(10.0)  # the far side of the dead point


def test_a_goal_past_the_dead_point_is_refused_with_the_interval() -> None:
    from kbplan.errors import ScenarioError

    far = _TASK.replace("goal: {payload: [3.185, 6.656, 1.439]}",
                        "goal: {joints: {theta1_deg: 60, theta2_deg: 10, theta3_deg: 45, "
                        "d4: 1.0}}")
    with pytest.raises(ScenarioError) as err:
        loads_scenario(far)
    text = str(err.value)
    assert "task.goal: theta3 = 45.0 deg is on the other side of the dead point of d8" in text
    assert "within [-120.0, 10.7] deg" in text
    ok = loads_scenario(far + "bounds: {keep_branch: false}\n")  # the check is the option's
    assert ok.task.goal.joints is not None


def test_a_plan_across_the_dead_point_is_told_to_take_longer() -> None:
    from types import SimpleNamespace

    from kbplan.verdict import advice

    text = ("theta3 passes the dead point of d8: 40.4 deg, where [-120, 10.68] deg keeps d8 in "
            "[0, 1.6] m (29.7 deg past it)")
    sc = SimpleNamespace(task=SimpleNamespace(horizon=5.0),
                         bounds=SimpleNamespace(d4=(0.0, 5.0), d6=(0.0, 2.0), d8=(0.0, 1.6)),
                         crane_params=SimpleNamespace(payload=SimpleNamespace(mass=3000.0)))
    xg = np.zeros(20)
    xg[[3, 5, 7]] = (2.5, 1.0, 0.8)
    out = advice(SimpleNamespace(scenario=sc, xg=xg), [parse("plan", text)])
    assert out and out[0].startswith("a longer task.horizon: 5 s -> ")
