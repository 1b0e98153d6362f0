"""The verify status rule: 'solved' (exit 0) only when the plan and every executed verify case
keep every hard constraint; the per-step model error against an independent integration."""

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
from kbplan.sim.verify import model_error, run_verify, verified

runner = CliRunner()
START = [4.7321, 8.1962, 3.0]


def scenario_data(verify: list[dict]) -> dict:
    # a sphere 1.2 m under the payload: cleared at the nominal cable (0.7 m), hit with a cable
    # 1.5 times as long (the payload hangs 1 m lower)
    below = [START[0], START[1], START[2] - 1.2]
    return {"name": "verify_test", "profile": "paper",
            "task": {"start": {"payload": START}, "goal": {"payload": START},
                     "horizon": 0.5, "dt": 0.1, "integrator": "rk4"},
            "obstacles": {"spheres": [{"center": below, "radius": 0.5, "name": "below"}]},
            "verify": verify}


def test_verified_needs_the_plan_and_every_case() -> None:
    pr = build_problem(scenario_from_data(scenario_data(
        [{"name": "nominal"}, {"name": "long", "cable_scale": 1.5, "feedback": "none"}]),
        "<test>"))
    run = holding_run(pr)
    assert run.ok
    sims = run_verify(run, pr)
    assert [s.name for s in sims] == ["nominal", "long"]
    assert sims[0].feasible and not sims[1].feasible
    assert any("below" in v for v in sims[1].violations)
    assert verified(run, sims[:1])
    assert not verified(run, sims)
    assert verified(run, [])
    run.status = "max_iter"
    assert not verified(run, sims[:1])


def test_a_converged_plan_that_breaks_a_hard_constraint_is_not_solved() -> None:
    """Run.ok (exit 0) needs both: converged and every hard constraint kept. A converged plan
    that holds the crane at its start misses a goal 0.5 m away: not ok, not verified."""
    data = scenario_data([])
    data["task"]["goal"] = {"payload": [START[0], START[1] - 0.5, START[2]]}
    pr = build_problem(scenario_from_data(data, "<test>"))
    run = holding_run(pr)
    assert run.status == "converged" and any("goal missed" in v for v in run.violations)
    assert not run.feasible and not run.ok and not verified(run, [])


def test_model_error_against_an_independent_integration(rng) -> None:
    pr = build_problem(scenario_from_data(scenario_data([]), "<test>"))
    U = pr.u_hold + rng.normal(size=(pr.N, 4)) * 2e4
    X = pr.model.rollout(pr.x0, U)
    run = make_run(pr, "t", "rollout", X, U, status="converged", message="", iterations=0,
                   solve_time_s=0.0, setup_time_s=0.0, history={})
    err = model_error(pr, run, dt=1e-3)
    # independently: the first step by simulate() from x0, open loop, at the same 1 ms
    sim = simulate(run, pr, SimSettings(feedback="none", saturate=False))
    assert err[0] == pytest.approx(np.linalg.norm(sim.payload[100] - run.payload[1]),
                                   rel=1e-9, abs=1e-12)
    # the default reference step (20 ms) is the 1 ms crane to far below the error it
    # measures: RK4's error falls as h^4, so a fifth of the step leaves (1/5)^4 = 0.16 % of an
    # RK4 plan's own one-step error
    coarse = model_error(pr, run)
    assert np.max(np.abs(coarse - err)) < 1e-7
    assert np.max(np.abs(coarse - err)) < 5e-3 * err.max()
    assert err.max() > 0  # RK4 at 0.1 s is not the 1 ms crane exactly
    assert err.max() < 0.05


@pytest.mark.parametrize("cases, code", [([{"name": "nominal"}], 0),
                                         ([{"name": "nominal"},
                                           {"name": "long", "cable_scale": 1.5,
                                            "feedback": "none"}], 3)])
def test_solve_exit_code_follows_the_verify_cases(tmp_path: Path, cases, code) -> None:
    sc = tmp_path / "v.yaml"
    sc.write_text(yaml.safe_dump(scenario_data(cases)))
    out = tmp_path / "v.h5"
    r = runner.invoke(app, ["solve", str(sc), "--no-plots", "-q", "--out", str(out)])
    assert r.exit_code == code, r.output
    assert "model error" in r.output
    with h5py.File(out, "r") as f:
        g = f["ddp"]
        assert g.attrs["status"] == "converged" and len(g.attrs["violations"]) == 0
        assert set(g["simulations"]) == {c["name"] for c in cases}
        assert [bool(g["simulations"][c["name"]].attrs["feasible"]) for c in cases] == \
            [True] + [False] * (len(cases) - 1)
        assert "metric_model_error_max_m" in g.attrs
