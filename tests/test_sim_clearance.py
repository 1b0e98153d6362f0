"""An executed motion is judged as a plan is (issue 10): every crane part's clearance from every
obstacle verified by coal on the motion resampled every 10 ms, with the plant's geometry (a
scaled cable is the longer capsule), and the goal tolerance and final sway on the executed
motion. Cases are built so the right answer is known by hand or by an independent numpy
computation."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from conftest import holding_run
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.ocp.evaluate import make_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import scenario_from_data
from kbplan.sim import SimSettings, simulate
from kbplan.sim.verify import run_verify

runner = CliRunner()
START = np.array([4.7321, 8.1962, 3.0])
R_CABLE = 0.02  # the default crane's cable capsule radius (crane file)
CABLE = 2.0  # the default crane's cable length


def holding_data(obstacles: dict, horizon: float = 0.5, **task) -> dict:
    return {"name": "sim_clearance", "profile": "paper",
            "task": {"start": {"payload": START.tolist()}, "goal": {"payload": START.tolist()},
                     "horizon": horizon, "dt": 0.1, "integrator": "rk4", **task},
            "obstacles": obstacles}


# a sphere beside the cable's line, below the payload at the nominal cable: the nominal cable
# ends 0.583 m from its centre; a cable 1.5 x as long (3 m) passes it at 0.3 m
BESIDE = {"name": "beside", "center": (START + [0.3, 0.0, -0.5]).tolist(), "radius": 0.35}


def test_scaled_cable_is_the_verified_capsule() -> None:
    pr = build_problem(scenario_from_data(holding_data({"spheres": [BESIDE]}), "<test>"))
    run = holding_run(pr)
    assert run.ok, run.violations
    nominal = simulate(run, pr, SimSettings(feedback="none", saturate=False))
    longer = simulate(run, pr, SimSettings(feedback="none", saturate=False, cable_scale=1.5))
    for sim in (nominal, longer):
        cp = sim.clearance_parts
        assert cp is not None and cp.obstacles == ("beside", "ground")
        assert np.allclose(cp.t, np.arange(51) * 0.01, atol=1e-12)  # 10 ms over 0.5 s
    # by hand (the crane holds still: the cable hangs vertically from the tip)
    d_end = np.hypot(0.3, 0.5)
    j = nominal.clearance_parts.parts.index("cable")
    assert nominal.clearance_parts.values[:, j, 0] == pytest.approx(d_end - 0.35 - R_CABLE,
                                                                    abs=2e-3)
    assert longer.clearance_parts.values[:, j, 0] == pytest.approx(0.3 - 0.35 - R_CABLE,
                                                                   abs=2e-3)
    jp = longer.clearance_parts.parts.index("payload")  # 1 m lower, a point (radius 0)
    assert longer.clearance_parts.values[:, jp, 0] == pytest.approx(d_end - 0.35, abs=2e-3)
    # the cable's capsule ends at the plant's payload: its ground clearance is z - r
    z_pay = START[2] - 0.5 * CABLE
    assert longer.clearance_parts.values[:, j, 1] == pytest.approx(z_pay - R_CABLE, abs=2e-3)
    assert nominal.feasible, nominal.violations
    assert not longer.feasible
    assert any("beside" in v and "cable" in v for v in longer.violations), longer.violations
    assert longer.metrics["min_clearance_cable_m"] == pytest.approx(-0.07, abs=2e-3)
    # the mass scale leaves the geometry alone: the heavier payload sags the crane, and the
    # cable verified at the end is the nominal-length segment of the executed pose (numpy)
    heavy = simulate(run, pr, SimSettings(feedback="none", mass_scale=1.1, saturate=False))
    P = pr.model.crane_points(heavy.x[-1, :10])
    assert np.linalg.norm(P["tip"] - P["payload"]) == pytest.approx(CABLE, abs=1e-9)
    expect = _segment_point_distance(P["tip"], P["payload"], np.array(BESIDE["center"]))
    assert heavy.clearance_parts.t[-1] == pytest.approx(0.5)
    assert heavy.clearance_parts.values[-1, j, 0] == pytest.approx(expect - 0.35 - R_CABLE,
                                                                   abs=1e-6)
    assert np.ptp(heavy.clearance_parts.values[:, j, 0]) > 1e-3  # it did move


def _segment_point_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    d = b - a
    s = np.clip((c - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.linalg.norm(a + s * d - c))


def test_a_boom_entering_an_avoided_obstacle_fails_the_execution() -> None:
    # open loop with 30 % more payload the booms sink (the tip about 0.9 m in 1 s); a sphere
    # below the outer boom's end pose, clear at the start, is entered by the executed motion
    far = {"spheres": [{"name": "far", "center": [0.0, -20.0, 3.0], "radius": 0.5}]}
    pr0 = build_problem(scenario_from_data(holding_data(far, horizon=1.0), "<test>"))
    run0 = holding_run(pr0)
    s = SimSettings(feedback="none", mass_scale=1.3, saturate=False)
    q_end = simulate(run0, pr0, s).x[-1, :10]
    end, start = pr0.model.crane_points(q_end), pr0.model.crane_points(pr0.x0[:10])
    mid = (end["knuckle"] + end["tip"]) / 2
    down = mid - (start["knuckle"] + start["tip"]) / 2
    centre = mid + 0.2 * down / np.linalg.norm(down)  # under the sunk boom's middle
    r_boom = pr0.scenario.crane_params.collision.outer_boom
    radius = _segment_point_distance(end["knuckle"], end["tip"], centre) - r_boom + 0.05
    clear0 = _segment_point_distance(start["knuckle"], start["tip"], centre) - r_boom - radius
    assert clear0 > 0.3  # the plan (holding still) clears it
    sph = {"name": "under", "center": centre.tolist(), "radius": float(radius),
           "parts": ["outer_boom", "payload"]}
    pr = build_problem(scenario_from_data(holding_data({"spheres": [sph]}, horizon=1.0),
                                          "<test>"))
    run = holding_run(pr)
    assert run.ok, run.violations
    sim = simulate(run, pr, s)
    cp = sim.clearance_parts
    j = cp.parts.index("outer_boom")
    # independently, at the last sample (t = 1 s): numpy segment distance minus both radii
    q_last = sim.x[-1, :10]
    P = pr.model.crane_points(q_last)
    expect = _segment_point_distance(P["knuckle"], P["tip"], centre) - r_boom - radius
    assert cp.t[-1] == pytest.approx(1.0)
    assert cp.values[-1, j, 0] == pytest.approx(expect, abs=1e-6)
    assert cp.values[0, j, 0] == pytest.approx(clear0, abs=1e-6)
    assert expect < 0
    assert any("under" in v and "outer_boom" in v for v in sim.violations), sim.violations
    assert not sim.feasible


def test_goal_tolerance_and_final_sway_judge_the_executed_motion(rng) -> None:
    data = holding_data({"spheres": [{"center": [0.0, 10.0, 3.0], "radius": 0.9}]},
                        integrator="euler")
    pr = build_problem(scenario_from_data(data, "<test>"))
    U = pr.u_hold + rng.normal(size=(pr.N, 4)) * np.array([2e3, 5e2, 2e3, 2e3])
    X = pr.model.rollout(pr.x0, U)
    run = make_run(pr, "t", "rollout", X, U, status="converged", message="", iterations=0,
                   solve_time_s=0.0, setup_time_s=0.0, history={})
    s = SimSettings(feedback="none", saturate=False)
    sim = simulate(run, pr, s)
    goal = pr.model.payload_position(pr.xg[:10])
    err = float(np.linalg.norm(sim.payload[-1] - goal))  # the executed payload, not the plan's
    sway = float(np.degrees(np.abs(sim.x[-1, [8, 9]]).max()))
    assert sim.metrics["terminal_error_m"] == pytest.approx(err, rel=1e-12)
    assert sim.metrics["final_sway_deg"] == pytest.approx(sway, rel=1e-12)
    plan_err, plan_sway = run.metrics["terminal_error_m"], run.metrics["final_sway_deg"]
    # the Euler plan is not the crane: plan and execution end apart, so a threshold between
    # them tells which motion is judged
    assert abs(err - plan_err) > 1e-4 and abs(sway - plan_sway) > 1e-4
    tol, fs = (err + plan_err) / 2, (sway + plan_sway) / 2
    for key, value, word in (("goal_tolerance", tol, "goal missed"),
                             ("final_sway_deg", fs, "final sway")):
        other = {"goal_tolerance": 100.0, "final_sway_deg": 90.0}
        other[key] = value
        pk = build_problem(scenario_from_data(holding_data(
            {"spheres": [{"center": [0.0, 10.0, 3.0], "radius": 0.9}]}, integrator="euler",
            **other), "<test>"))
        sk = simulate(run, pk, s)
        executed_above = (err if key == "goal_tolerance" else sway) > value
        assert any(word in v for v in sk.violations) == executed_above, sk.violations
        assert sk.feasible == (not executed_above)
    # a verify case's own goal_tolerance replaces the task's for that execution only
    pk = build_problem(scenario_from_data(holding_data(
        {"spheres": [{"center": [0.0, 10.0, 3.0], "radius": 0.9}]}, integrator="euler",
        goal_tolerance=err / 2, final_sway_deg=90.0), "<test>"))
    for case_tol, missed in ((None, True), (err * 1.01, False), (err * 0.99, True)):
        sk = simulate(run, pk, SimSettings(feedback="none", saturate=False,
                                           goal_tolerance=case_tol))
        hit = [v for v in sk.violations if "goal missed" in v]
        assert bool(hit) == missed, sk.violations
        if hit:
            assert ("the case's goal_tolerance" in hit[0]) == (case_tol is not None)


def test_cli_simulate_stores_the_parts_and_exits_3_naming_the_cable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    # the paper's weights hold the payload to about 2 cm of the start: a 10 cm tolerance keeps
    # the plan solved, so the exit code is the executions'
    data = holding_data({"spheres": [BESIDE]}, goal_tolerance=0.1)
    data["verify"] = [{"name": "nominal", "feedback": "none"},
                      {"name": "long", "feedback": "none", "cable_scale": 1.5}]
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    out = tmp_path / "r.h5"
    r = runner.invoke(app, ["solve", str(sc), "--no-plots", "-q", "--out", str(out)])
    assert r.exit_code == 3, r.output
    assert "executed long" in r.output and "cable" in r.output
    assert "min clearance cable [m]" in r.output
    r = runner.invoke(app, ["simulate", str(out), "--cable-scale", "1.5", "--feedback", "none",
                            "--name", "cli_long"])
    assert r.exit_code == 3, r.output
    assert "cli_long" in r.output and "beside" in r.output and "cable" in r.output
    with h5py.File(out, "r") as f:
        g = f["ddp"]
        assert g.attrs["status"] == "converged" and len(g.attrs["violations"]) == 0
        for name, ok in (("nominal", True), ("long", False), ("cli_long", False)):
            s = g["simulations"][name]
            assert bool(s.attrs["feasible"]) == ok
            ds = s["clearance_parts"]
            assert ds.attrs["units"] == "m"
            assert [str(v) for v in ds.attrs["obstacles"]] == ["beside", "ground"]
            parts = [str(v) for v in ds.attrs["parts"]]
            assert ds.shape == (len(s["clearance_parts_t"]), len(parts), 2)
            assert s["clearance_parts_t"].attrs["units"] == "s"
            j = parts.index("cable")
            assert (np.nanmin(ds[:, j, 0]) < 0.1) == (not ok)
            if not ok:
                assert any("cable" in str(v) for v in s.attrs["violations"])
    from kbplan.io.result import read_simulations

    sims = read_simulations(out, "ddp")
    assert sims["long"]["clearance_parts"].parts == tuple(parts)


def test_verify_cases_are_judged_with_the_parts() -> None:
    data = holding_data({"spheres": [BESIDE]})
    data["verify"] = [{"name": "long", "feedback": "none", "cable_scale": 1.5}]
    pr = build_problem(scenario_from_data(data, "<test>"))
    (sim,) = run_verify(holding_run(pr), pr)
    assert sim.clearance_parts is not None
    assert not sim.feasible and any("cable" in v for v in sim.violations)
