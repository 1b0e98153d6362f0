"""The verdict: what failed, by how much, and what to change (kbplan/verdict.py, issue 22)."""

from __future__ import annotations

import re
import shlex
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.ocp.schema.settings import DDPSettings, IpoptSettings
from kbplan.verdict import findings, parse, verdict


@pytest.mark.parametrize("text, kind, words, excess", [
    ("d6 leaves [0.0, 2.0] m: range 1.02 .. 2.179", "stroke",
     ["inner cylinder's stroke d6", "179.0 mm above"], 0.179),
    ("d4 leaves [0.0, 5.0] m: range -0.0858 .. 4.507", "stroke", ["85.8 mm below"], 0.0858),
    ("sway 10.0771 deg exceeds 10.0 deg", "sway", ["10.08 deg", "0.08 deg too much"], 0.0771),
    ("outer_cylinder_force rate 2.4e+06 exceeds u_rate_max 2e+06", "rate",
     ["outer cylinder's force", "20 % too fast"], 0.2),
    ("obstacle box 1: payload clearance 0.0400 m < d_safe 0.1 m", "clearance",
     ["payload passes box 1 at 0.040 m", "60.0 mm too close"], 0.06),
    ("cable below the ground: clearance -0.0500 m < d_safe 0.1 m (obstacle ground)", "ground",
     ["cable goes 0.050 m below the ground", "150.0 mm too low"], 0.15),
    ("goal missed: terminal payload error 0.0612 m > task.goal_tolerance 0.02 m", "goal",
     ["61.2 mm from the goal", "41.2 mm too far"], 0.0412),
    ("final sway 1.5000 deg > task.final_sway_deg 1.0 deg", "final_sway", ["1.50 deg"], 0.5),
    ("the trajectory is not finite", "diverged", ["diverged"], 0.0),
])
def test_each_violation_is_worded(text: str, kind: str, words: list[str],
                                  excess: float) -> None:
    f = parse("mass1.1", text)
    assert f.kind == kind and f.excess == pytest.approx(excess, abs=1e-9)
    assert f.text().startswith("executed 'mass1.1': ")
    assert all(w in f.text() for w in words), f.text()


def _problem(horizon: float = 5.0, mass: float = 6000.0) -> SimpleNamespace:
    bounds = SimpleNamespace(d4=(0.0, 5.0), d6=(0.0, 2.0), d8=(0.0, 1.6))
    sc = SimpleNamespace(task=SimpleNamespace(horizon=horizon), bounds=bounds,
                         crane_params=SimpleNamespace(payload=SimpleNamespace(mass=mass)),
                         solver=SimpleNamespace(ddp=DDPSettings(), ipopt=IpoptSettings()))
    xg = np.zeros(20)
    xg[[3, 5, 7]] = (2.5, 1.0, 0.8)  # mid-stroke: inside the reach
    return SimpleNamespace(scenario=sc, xg=xg)


def _run(status: str = "converged", violations=(), u=None) -> SimpleNamespace:
    return SimpleNamespace(status=status, message="stopped", violations=list(violations),
                           u=u)


def test_clean_plan_is_executable() -> None:
    v = verdict(_problem(), _run(), [SimpleNamespace(name="nominal", violations=[], u=None)])
    assert v.ok and not v.findings and "executable" in v.lines()[0]


def test_mass_case_asks_for_a_lighter_payload_and_time() -> None:
    sims = [SimpleNamespace(name="nominal", violations=[], u=None),
            SimpleNamespace(name="mass1.1", violations=[
                "sway 10.5 deg exceeds 10.0 deg"], u=None)]
    v = verdict(_problem(), _run(), sims)
    text = "\n".join(v.lines())
    assert not v.ok and "'mass1.1'" in text and "0.50 deg too much" in text
    assert "task.horizon: 5 s -> 6.5 s" in text and "6 t -> 5.1 t" in text


def test_force_is_sized_from_the_controls() -> None:
    u = np.zeros((10, 4))
    u[4, 3] = 1.05e6
    (f,) = findings(_run(violations=["outer_cylinder_force leaves [-1e+06, 1e+06]"], u=u), [])
    assert f.excess == pytest.approx(0.05) and "50 kN past it (5.0 % of the bound)" in f.by


def test_stroke_at_a_goal_on_the_edge_asks_for_a_goal_inside_the_reach() -> None:
    p = _problem()
    p.xg[3] = 4.98  # the extension nearly out
    v = verdict(p, _run(violations=["d4 leaves [0.0, 5.0] m: range 0.5 .. 5.01"]), [])
    assert any(a.startswith("a goal inside the reach") and "4.980 m" in a for a in v.advice)


@pytest.mark.parametrize(("d8_max", "said"), [(1.5996, True), (1.58, False)])
def test_a_plan_that_rides_the_stroke_a_case_left_is_said(d8_max: float, said: bool) -> None:
    """An executed case stopped where d8 meets its end; the plan itself took d8 to within half
    its 2 cm planning margin of that end (said, with the figures), or kept the margin (not)."""
    x = np.zeros((11, 20))
    x[:, 7] = np.linspace(1.0, d8_max, 11)
    run = _run()
    run.x, run.metrics = x, {"robust_stroke_m": 0.02}
    sims = [SimpleNamespace(name="nominal", u=None, violations=[
        "stopped: stroke d8 left [0, 1.6] m at t = 1.801 s (d8 = 1.60008 m; the plant has no "
        "end stops, the motion after it is not simulated)",
        "d8 leaves [0.0, 1.6] m: range 1.031 .. 1.6"])]  # as a stopped case has them
    rides = [a for a in verdict(_problem(), run, sims).advice if a.startswith("the plan itself")]
    if said:
        assert rides == ["the plan itself takes the outer cylinder's stroke d8 to 1.5996 m, "
                         "0.4 mm from its end at 1.6 m (it was to keep 20.0 mm inside it): a "
                         "tracking error there crosses the end; a longer horizon or a goal "
                         "away from that end gives it room"]
    else:
        assert rides == []


def test_obstacle_too_close_asks_to_move_it() -> None:
    v = verdict(_problem(), _run(violations=[
        "obstacle crate: payload clearance 0.0400 m < d_safe 0.1 m"]), [])
    assert any(a.startswith("move crate at least 110.0 mm away") for a in v.advice)


def test_not_converged_is_a_finding() -> None:
    v = verdict(_problem(), _run(status="max_iter"), [])
    assert not v.ok and v.findings[0].kind == "solver" and "iteration limit" in v.lines()[1]


@pytest.mark.parametrize(("backend", "message", "limit", "more"), [
    ("ddp", "reached max_iter = 2", 2, 2000),
    ("ddp", "reached max_iter = 2000", 2000, 4000),
    ("ipopt", "reached max_iter = 50 (Ipopt Maximum_Iterations_Exceeded)", 50, 3000)])
def test_an_iteration_limit_asks_for_more_iterations(backend: str, message: str, limit: int,
                                                     more: int) -> None:
    """A plan stopped at the solver's iteration limit (the scenario's): the advice names that
    backend's setting and at least its default (or twice the limit); a plan that failed
    otherwise gets no such line."""
    p = _problem()
    setattr(p.scenario.solver, backend,
            getattr(p.scenario.solver, backend).model_copy(update={"max_iter": limit}))
    run = _run(status="max_iter")
    run.message, run.backend = message, backend
    v = verdict(p, run, [])
    assert (f"more iterations: the planner stopped at its limit of {limit} before converging "
            f"(--set solver.{backend}.max_iter={more})") in v.advice
    failed = _run(status="failed")
    failed.message = "no descent"
    assert not any(a.startswith("more iterations") for a in verdict(p, failed, []).advice)


def test_too_short_a_horizon_exits_3_with_the_advice(tmp_path) -> None:
    res = CliRunner().invoke(app, ["solve", "paper_no_obstacles", "--set", "task.horizon=1.5",
                                   "--no-plots", "-q", "--out", str(tmp_path / "r.h5")])
    assert res.exit_code == 3, res.output
    out = " ".join(res.output.split())  # the console wraps long lines
    assert "verdict: NOT executable" in out
    assert "the payload ends" in out and "from the goal" in out
    assert "a longer task.horizon: 1.5 s ->" in out
    # and the horizon that is executable, searched above the failing one
    assert "task.horizon: 1.5 s is not executable" in out
    assert "shortest horizon that verifies:" in out
    # the sway bound's move time (9.46 m at 2.47 m/s^2: 3.9 s) named, and no trial below it
    assert "the task is faster than the crane can move its payload" in out
    assert "the move takes at least 3.9 s" in out and "no horizon under 3.9 s can work" in out
    tried = re.findall(r"(\d+(?:\.\d+)?) s (?:ok|fails)", out.split("tried:")[1])
    assert tried and min(map(float, tried)) >= 3.9
    # the command that plans it at the horizon found, with the user's other settings: it
    # verifies (exit 0)
    best = re.search(r"shortest horizon that verifies: (\d+(?:\.\d+)?) s", out).group(1)
    cmd = re.search(r"plan it: kbplan solve (.*?) \(or task.horizon: auto", out).group(1)
    args = shlex.split(cmd)
    assert args[0] == "paper_no_obstacles" and args[-1] == f"task.horizon={best}"
    again = CliRunner().invoke(app, ["solve", *args, "--no-plots", "-q", "--out",
                                     str(tmp_path / "again.h5")])
    assert again.exit_code == 0, again.output


def test_a_diverged_case_is_one_finding() -> None:
    sims = [SimpleNamespace(name="mass0.9", u=None, violations=[
        "d4 leaves [0.0, 5.0] m: range 0.05531 .. 107.5",
        "sway 637.7883 deg exceeds 10.0 deg",
        "payload below the ground: clearance -112.9058 m < d_safe 0.1 m (obstacle ground)",
        "goal missed: terminal payload error 117.7330 m > task.goal_tolerance 0.02 m",
        "final sway 332.7099 deg > task.final_sway_deg 1.0 deg"])]
    v = verdict(_problem(), _run(), sims)
    assert [f.kind for f in v.findings] == ["diverged"]
    assert "628 deg past its bound" in v.findings[0].what and "117.733 m" in v.findings[0].what
    assert v.advice[0].startswith("'mass0.9' diverged") and "longer task.horizon" in v.advice[0]
    assert not any("move" in a or "inside the reach" in a for a in v.advice)
