"""First-order hold, force-rate bounds, substeps, the smooth cost and delay prediction.

Independent checks: the substep and foh steps against repeated single steps and finite
differences; the rate bound held at every sample by both backends (and binding, so the test
could fail); foh execution against a numpy RK4 with the controls linear over each interval;
the delay predictor, exact on the nominal crane, reproduces the undelayed execution.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fd_jacobian

from kbplan.crane.model import foh_step_functions, step_functions
from kbplan.errors import ScenarioError
from kbplan.ocp.evaluate import make_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import scenario_from_data
from kbplan.sim import SimSettings, simulate

#: the rate-limited problem below (Euler, first-order hold, 1 s) is no other fast test's
#: structure, and its solves are small: uncompiled (the same numbers) instead of 18 s of gcc
pytestmark = pytest.mark.usefixtures("uncompiled")

RATE = 4.0e4  # N/s: binds on the light crane's short move below (it needs 8.8e4 without)


def rate_data(horizon: float = 1.0, integrator: str = "euler", **task) -> dict:
    return {
        "name": "rate_test", "profile": "paper",
        "crane": {"preset": "light"},
        "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
                 "goal": {"payload": [4.3, 8.4, 3.1]},
                 "horizon": horizon, "dt": 0.1, "integrator": integrator, "hold": "foh",
                 **task},
        "bounds": {"u_rate_max": [RATE] * 4},
        "weights": {"R_rate": 1e-4},
        "barrier": {"schedule": "shrink"},
    }


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_substeps_are_repeated_steps_with_exact_jacobians(model, rng, integrator) -> None:
    x = model.rest_state([4.7321, 8.1962, 3.0]) + 1e-3 * rng.normal(size=20)
    u = model.holding_controls(x) * (1 + 0.05 * rng.normal(size=4))
    one, _ = step_functions(integrator)
    three, jac3 = step_functions(integrator, 3)
    c = np.array([0.09, 10.0, 20.0])
    ref = x
    for _ in range(3):
        ref = np.asarray(one(ref, u, model.p, [0.03, 10.0, 20.0])).ravel()
    assert np.abs(np.asarray(three(x, u, model.p, c)).ravel() - ref).max() < 1e-12
    _, A, B = (np.asarray(v) for v in jac3(x, u, model.p, c))
    A_fd = fd_jacobian(lambda z: three(z, u, model.p, c), x, 1e-6)
    B_fd = fd_jacobian(lambda v: three(x, v, model.p, c), u, 1.0)
    assert np.abs(A - A_fd).max() < 1e-6 * max(1.0, np.abs(A).max())
    assert np.abs(B - B_fd).max() < 1e-6 * np.abs(B).max()


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_foh_step_integrates_linear_controls(model, rng, integrator) -> None:
    """The augmented step: u ends at u + dt r, x as the zoh step at r = 0, Jacobians exact."""
    x = model.rest_state([4.7321, 8.1962, 3.0]) + 1e-3 * rng.normal(size=20)
    u = model.holding_controls(x)
    us = np.full(4, 1e6)
    z = np.concatenate([x, u / us])
    r = rng.normal(size=4) * 1e5
    c = np.concatenate([[0.1, 10.0, 20.0], us])
    f, fj = foh_step_functions(integrator, 2)
    zn = np.asarray(f(z, r, model.p, c)).ravel()
    assert np.allclose(zn[20:] * us, u + 0.1 * r, rtol=0, atol=1e-6)
    zoh, _ = step_functions(integrator, 2)
    held = np.asarray(f(z, 0 * r, model.p, c)).ravel()[:20]
    assert np.abs(held - np.asarray(zoh(x, u, model.p, c[:3])).ravel()).max() < 1e-14
    _, A, B = (np.asarray(v) for v in fj(z, r, model.p, c))
    assert np.abs(A - fd_jacobian(lambda v: f(v, r, model.p, c), z, 1e-6)).max() < 1e-6 * max(
        1.0, np.abs(A).max())
    B_fd = fd_jacobian(lambda v: f(z, v, model.p, c), r, 1.0)
    assert np.abs(B - B_fd).max() < 1e-6 * np.abs(B).max()


def test_rate_bound_needs_foh() -> None:
    data = rate_data()
    data["task"]["hold"] = "zoh"
    with pytest.raises(ScenarioError, match="bounds.u_rate_max"):
        scenario_from_data(data, "<test>")


@pytest.mark.parametrize("backend", ["ddp", "ipopt:baumgarte"])
def test_rate_bound_held_at_every_sample_by_both_backends(backend) -> None:
    from kbplan.solvers import run_backend

    pr = build_problem(scenario_from_data(rate_data(), "<test>"))
    assert pr.nx == 24
    run = run_backend(pr, backend)
    assert run.status == "converged", run.message
    assert run.hold == "foh" and run.u.shape == (pr.N + 1, 4)
    assert np.allclose(run.u[0], pr.u_hold)  # the move starts from the holding forces
    rates = np.abs(np.diff(run.u, axis=0)) / pr.dt
    assert rates.max() <= RATE * (1 + 1e-6)
    assert rates.max() >= 0.8 * RATE  # the bound binds: without it the plan would break it
    assert not [v for v in run.violations if "rate" in v]
    # the plan is a trajectory of the planner's model (x, u) under those rates
    Z, V = pr.decisions(run.x, run.u)
    assert np.abs(pr.rollout(V) - Z).max() < 1e-6


def test_both_backends_agree_on_the_rate_limited_problem() -> None:
    from kbplan.solvers import run_backend

    pr = build_problem(scenario_from_data(rate_data(), "<test>"))
    a, b = run_backend(pr, "ddp"), run_backend(pr, "ipopt:baumgarte")
    assert a.cost == pytest.approx(b.cost, rel=0.05)


def numpy_rk4_lin(model, x0, Ua, Ub, dt_plan, h):
    """Independent integration: numpy RK4 on model.xdot, u linear from Ua[k] to Ub[k] over
    interval k."""
    n = int(round(dt_plan / h))
    x = x0.copy()
    nodes = [x.copy()]
    for ua, ub in zip(Ua, Ub, strict=True):
        def u(s, ua=ua, ub=ub):
            return ua + (ub - ua) * s / dt_plan
        for i in range(n):
            t = i * h
            k1 = model.xdot(x, u(t))
            k2 = model.xdot(x + h / 2 * k1, u(t + h / 2))
            k3 = model.xdot(x + h / 2 * k2, u(t + h / 2))
            k4 = model.xdot(x + h * k3, u(t + h))
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        nodes.append(x.copy())
    return np.array(nodes)


def foh_plan(pr, rng):
    V = rng.normal(size=(pr.N, 4)) * 0.3
    Z = pr.rollout(V)
    X, U = pr.controls(Z, V)
    run = make_run(pr, "test", "rollout", X, U, status="converged", message="", iterations=0,
                   solve_time_s=0.0, setup_time_s=0.0, history={})
    run.name = "test"
    return run


def test_foh_execution_matches_an_independent_integration(rng) -> None:
    pr = build_problem(scenario_from_data(rate_data(0.5), "<test>"))
    run = foh_plan(pr, rng)
    assert run.hold == "foh"
    sim = simulate(run, pr, SimSettings(feedback="none", dt=1e-3))
    ref = numpy_rk4_lin(pr.model, pr.x0, run.u[:-1], run.u[1:], pr.dt, 5e-4)
    assert np.abs(ref - pr.x0).max() > 1e-3  # it moved
    assert np.abs(sim.x[::100] - ref).max() < 1e-7
    # the applied controls are the plan's, linear between the nodes
    t = sim.t
    for j in range(4):
        assert np.allclose(sim.u[:, j], np.interp(t, run.t, run.u[:, j]), atol=1e-6)
    # a zoh reading of the same samples would be another motion (the test can tell)
    ref_zoh = numpy_rk4_lin(pr.model, pr.x0, run.u[:-1], run.u[:-1], pr.dt, 5e-4)
    assert np.abs(ref_zoh - ref).max() > 1e-5


def test_rate_feedback_keeps_the_rate_bound_and_prediction_undoes_the_delay(rng) -> None:
    """Feedback on the rates keeps the applied forces continuous and inside u_rate_max; on
    the nominal crane the predictor is exact, so a delayed, predicting execution is the
    undelayed one shifted by nothing."""
    from kbplan.solvers import run_backend

    pr = build_problem(scenario_from_data(rate_data(), "<test>"))
    run = run_backend(pr, "ddp")
    assert run.gains is not None and run.gains.shape == (pr.N, 4, 24)
    sims = {kw: simulate(run, pr, SimSettings(mass_scale=1.1, **dict(kw)))
            for kw in ((), (("delay_s", 0.1), ("predict", True)))}
    base = sims[()]
    rate = np.abs(np.diff(base.u, axis=0)).max(axis=0) / 1e-3
    assert rate.max() <= RATE * (1 + 1e-9)
    nominal = simulate(run, pr, SimSettings())
    pred = simulate(run, pr, SimSettings(delay_s=0.1, predict=True))
    assert np.abs(pred.x - nominal.x).max() < 1e-9
    late = simulate(run, pr, SimSettings(delay_s=0.1))
    assert np.abs(late.x - nominal.x).max() > 1e-4  # without prediction the delay shows
    track = simulate(run, pr, SimSettings(feedback="track", mass_scale=1.1))
    assert track.gains_source == "track"
    assert np.abs(np.diff(track.u, axis=0)).max() / 1e-3 <= RATE * (1 + 1e-9)
    assert track.metrics["deviation_max_m"] < base.metrics["deviation_max_m"]


@pytest.mark.slow
def test_shipped_executable_scenario_survives_its_verify_cases() -> None:
    """The Must-show of the executable scenario (planned in reduced coordinates): converged,
    every verify case keeps every hard constraint (rates included, at 1 ms), terminal error
    <= 2 cm at mass x0.9..x1.1, within 5 cm of the plan at nominal mass, per-step model
    error <= 1 mm."""
    from pathlib import Path

    from kbplan.ocp.scenario import load_scenario
    from kbplan.sim.verify import model_error, run_verify
    from kbplan.solvers import run_backend

    root = Path(__file__).resolve().parents[1]
    pr = build_problem(load_scenario(root / "scenarios/static_obstacles_executable.yaml"))
    assert pr.reduced  # planned in reduced coordinates, executed on the full continuous crane
    run = run_backend(pr, "ddp")
    assert run.x.shape == (pr.N + 1, 20)
    assert run.ok, run.violations
    assert model_error(pr, run).max() <= 1e-3
    sims = {s.name: s for s in run_verify(run, pr)}
    # executions are judged as the plan (issue 10), the goal tolerance included; the 0.1 s
    # delay with 10 % more payload is a stability case with its own 5 cm tolerance (it ends
    # 3.1 cm off, docs/execution.md): every case keeps every hard constraint, and so the plan
    # is solved
    assert all(s.feasible for s in sims.values()), {n: s.violations for n, s in sims.items()}
    assert sims["delay0.1_predict_mass1.1"].metrics["terminal_error_m"] <= 0.05
    for s in sims.values():
        assert s.clearance_parts is not None
        assert s.metrics["min_clearance_cable_m"] >= pr.scenario.obstacles.d_safe
    for name in ("mass0.9", "nominal", "mass1.1"):
        assert sims[name].metrics["terminal_error_m"] <= 0.02
    assert sims["nominal"].metrics["deviation_max_m"] <= 0.05


def test_smooth_preset_is_a_time_integral() -> None:
    """The smooth stage cost scales with dt: the same motion at dt and dt/2 costs the same
    (to the quadrature error), while the paper's sum doubles."""
    costs = {}
    for preset in ("paper", "smooth"):
        for dt in (0.1, 0.05):
            data = rate_data(1.0)
            data["task"].update(dt=dt, hold="zoh")
            del data["bounds"], data["weights"]
            data["weights"] = {"preset": preset, "Q": 1.0, "Qf": [0.0] * 20, "R": [0.0] * 4}
            pr = build_problem(scenario_from_data(data, "<test>"))
            t = np.arange(pr.N + 1) * dt
            X = np.tile(pr.x0, (pr.N + 1, 1))
            X[:, 9] = 0.1 * np.sin(np.pi * t)  # a sway of the same shape in time
            U = np.tile(pr.u_hold, (pr.N, 1))
            costs[preset, dt] = pr.cost_without_barrier(X, U)
    assert costs["smooth", 0.05] == pytest.approx(costs["smooth", 0.1], rel=0.02)
    assert costs["paper", 0.05] == pytest.approx(2 * costs["paper", 0.1], rel=0.05)


def test_rate_report_takes_the_magnitude_of_a_falling_force() -> None:
    """The executed force-rate report is |du/dt|: a force falling at twice the limit is
    reported at 2x and violates the bound, as a rising one does; one within it passes."""
    from kbplan.ocp.constraints import RateBound, Trajectory

    con = RateBound("u2", 2, RATE)
    t = np.linspace(0.0, 0.01, 11)
    X = np.zeros((len(t), 20))
    for sign in (-1.0, 1.0):
        U = np.zeros((len(t), 4))
        U[:, 2] = 1e5 + sign * 2 * RATE * t
        traj = Trajectory(t, X, U, np.zeros((len(t), 0, 3)))
        assert con.max_rate(traj) == pytest.approx(2 * RATE, rel=1e-9)
        assert con.violations(traj, 1e-6) and "exceeds u_rate_max" in con.violations(traj,
                                                                                     1e-6)[0]
        U[:, 2] = 1e5 + sign * 0.5 * RATE * t
        assert con.violations(Trajectory(t, X, U, np.zeros((len(t), 0, 3))), 1e-6) == []


def test_planner_keeps_the_rate_bound_shrunk_by_its_margin() -> None:
    """margins.rate_fraction = 0.1: the planner's rate rows (of the normalized rate, the
    decision of a foh stage) are negative at 95 % of u_rate_max and positive at 85 % (the
    planned bound is 90 %), for either sign; the reports judge the full bound."""
    data = rate_data()
    data["margins"] = {"rate_fraction": 0.1}
    pr = build_problem(scenario_from_data(data, "<test>"))
    g = pr.symbolic["g"]
    rows = [i for i, c in enumerate(pr.constraints) if type(c).__name__ == "RateBound"]
    assert len(rows) == 4 and all(pr.constraints[i].limit == RATE for i in rows)

    def rate_rows(frac: float) -> np.ndarray:
        v = np.zeros(4)
        v[2] = frac  # rates normalized by u_rate_max
        full = np.asarray(g(pr.z0, v, pr.w, 0.0)).ravel()
        at = np.asarray(g(pr.z0, np.zeros(4), pr.w, 0.0)).ravel()
        return full[np.abs(full - at) > 1e-12]  # the rows the rate moves: u2's two

    for sign in (1.0, -1.0):
        assert rate_rows(sign * 0.95).min() < 0
        assert rate_rows(sign * 0.85).min() > 0


def test_valve_rate_is_the_pressure_build_up_of_the_default_cylinders() -> None:
    """bounds.u_rate_max: valve is dF/dt = A B Q / V of the documented cylinder (2.0e6 N/s,
    kbplan.ocp.hydraulics), for each of the four drives."""
    from kbplan.ocp.constraints import rate_limits
    from kbplan.ocp.hydraulics import VALVE_RATE_MAX, cylinder_force_rate

    rate = cylinder_force_rate()
    assert rate == pytest.approx(np.pi * 0.1**2 * 1.6e9 * (86e-3 / 60) / 0.036, rel=1e-12)
    assert rate == pytest.approx(2.0e6, rel=0.01)
    assert VALVE_RATE_MAX == pytest.approx((rate,) * 4, rel=0.01)
    data = rate_data()
    data["bounds"] = {"u_rate_max": "valve"}
    assert rate_limits(scenario_from_data(data, "<test>")) == VALVE_RATE_MAX
