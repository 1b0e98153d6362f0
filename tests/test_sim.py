"""Execution on the continuous crane (kbplan.sim), against independent computations.

The plant is checked against a numpy RK4 of ``CraneModel.xdot`` (another function, another step
size); a plan made with RK4 at the plan's dt replays exactly; the TV-LQR gains equal the
finite-difference sensitivity of a dense solve of the same LQ problem; delay, saturation and
mass scale act as defined; the CLI writes the documented group.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.crane.params import PARAM_INDEX
from kbplan.ocp.evaluate import make_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario, scenario_from_data
from kbplan.sim import SimSettings, simulate
from kbplan.sim.lqr import linearize, lqr_weights, riccati_gains, tvlqr_gains

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def short_problem(integrator: str = "euler", horizon: float = 0.5):
    data = {
        "name": "sim_test", "profile": "paper",
        "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
                 "goal": {"payload": [4.0, 8.5, 3.2]},
                 "horizon": horizon, "dt": 0.1, "integrator": integrator},
        "obstacles": {"spheres": [{"center": [0.0, 10.0, 3.0], "radius": 0.9}]},
    }
    return build_problem(scenario_from_data(data, "<test>"))


def a_plan(problem, rng: np.random.Generator, gains: np.ndarray | None = None):
    """A Run whose X is the discrete model's rollout of holding controls plus a wiggle."""
    N = problem.N
    U = problem.u_hold + rng.normal(size=(N, 4)) * np.array([2e3, 5e2, 2e3, 2e3])
    X = problem.model.rollout(problem.x0, U)
    run = make_run(problem, "test", "rollout", X, U, status="converged", message="",
                   iterations=0, solve_time_s=0.0, setup_time_s=0.0, history={}, gains=gains)
    run.name = "test"
    return run


def numpy_rk4(model, x0, U, dt_plan, h):
    """Independent integration: RK4 in numpy on model.xdot, controls held per interval."""
    n = int(round(dt_plan / h))
    x = x0.copy()
    nodes = [x.copy()]
    for u in U:
        for _ in range(n):
            k1 = model.xdot(x, u)
            k2 = model.xdot(x + h / 2 * k1, u)
            k3 = model.xdot(x + h / 2 * k2, u)
            k4 = model.xdot(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        nodes.append(x.copy())
    return np.array(nodes)


def test_open_loop_matches_an_independent_integration(rng) -> None:
    pr = short_problem()
    run = a_plan(pr, rng)
    sim = simulate(run, pr, SimSettings(feedback="none", dt=1e-3))
    ref = numpy_rk4(pr.model, pr.x0, run.u, pr.dt, 5e-4)
    got = sim.x[::100]
    assert got.shape == ref.shape
    scale = np.abs(ref - pr.x0).max()
    assert scale > 1e-3  # the crane really moved
    assert np.abs(got - ref).max() < 1e-7
    # and the Euler plan is not the continuous crane (the test could tell them apart)
    assert np.abs(run.x - ref).max() > 1e-4


def test_rk4_plan_replays_exactly_at_the_plan_step(rng) -> None:
    pr = short_problem("rk4")
    run = a_plan(pr, rng, gains=rng.normal(size=(pr.N, 4, 20)) * 1e5)
    for fb in ("none", "gains"):  # on the plan, feedback adds nothing
        sim = simulate(run, pr, SimSettings(feedback=fb, dt=pr.dt, saturate=False))
        assert np.abs(sim.x - run.x).max() < 1e-9
        assert sim.metrics["deviation_max_m"] < 1e-9
        assert np.abs(sim.u[:-1] - run.u).max() < 1e-6


def test_feedback_corrects_a_perturbed_plant(rng) -> None:
    pr = short_problem("rk4", horizon=1.0)
    run = a_plan(pr, rng)
    s_open = simulate(run, pr, SimSettings(feedback="none", mass_scale=1.2))
    s_fb = simulate(run, pr, SimSettings(feedback="lqr", mass_scale=1.2))
    assert s_fb.gains_source == "tvlqr"
    assert s_fb.metrics["deviation_max_m"] < 0.5 * s_open.metrics["deviation_max_m"]


def test_mass_and_cable_scale_change_the_plant(rng) -> None:
    pr = short_problem("rk4")
    N = pr.N
    hold = np.tile(pr.u_hold, (N, 1))
    run = make_run(pr, "test", "hold", np.tile(pr.x0, (N + 1, 1)), hold, status="converged",
                   message="", iterations=0, solve_time_s=0.0, setup_time_s=0.0, history={})
    run.name = "hold"
    same = simulate(run, pr, SimSettings(feedback="none"))
    assert np.abs(same.x - pr.x0).max() < 1e-6  # the holding forces hold the nominal crane
    heavy = simulate(run, pr, SimSettings(feedback="none", mass_scale=1.1))
    assert heavy.payload[-1, 2] < heavy.payload[0, 2] - 1e-3  # a heavier payload sinks
    longer = simulate(run, pr, SimSettings(feedback="none", cable_scale=1.5))
    L = pr.model.p[PARAM_INDEX["payload.cable_length"]]
    assert longer.payload[0, 2] == pytest.approx(same.payload[0, 2] - 0.5 * L, abs=1e-9)


def test_delay_shifts_the_applied_controls(rng) -> None:
    pr = short_problem()
    run = a_plan(pr, rng)
    sim = simulate(run, pr, SimSettings(feedback="none", delay_s=0.05, saturate=False))
    t, U = sim.t, sim.u
    before = t < 0.05 - 1e-12
    assert np.allclose(U[before], pr.u_hold)
    for k in range(pr.N):
        sel = (t >= k * pr.dt + 0.05 - 1e-12) & (t < (k + 1) * pr.dt + 0.05 - 1e-12) & \
            (np.arange(len(t)) < len(t) - 1)
        assert np.allclose(U[sel], run.u[k])


def test_saturation_clips_to_the_bounds(rng) -> None:
    pr = short_problem()
    run = a_plan(pr, rng)
    run.u = run.u.copy()
    run.u[2, 2] = 2e6  # beyond the bound
    sim = simulate(run, pr, SimSettings(feedback="none"))
    hi = np.array(pr.scenario.bounds.u_max)
    assert sim.u[:, 2].max() <= hi[2]
    assert sim.metrics["saturated_fraction"] == pytest.approx(0.2)
    raw = simulate(run, pr, SimSettings(feedback="none", saturate=False))
    assert raw.u[:, 2].max() == 2e6
    assert any("inner_cylinder_force" in v for v in raw.violations)


def test_tvlqr_gains_against_finite_differences_of_a_dense_lq_solve(rng) -> None:
    pr = short_problem("rk4")
    run = a_plan(pr, rng)
    A, B = linearize(pr, run.x, run.u)
    Q, Qf, R = lqr_weights(pr)
    K = riccati_gains(A, B, Q, Qf, R)
    assert np.allclose(K, tvlqr_gains(pr, run.x, run.u))
    N, nx, nu = B.shape

    def du0(dx0: np.ndarray) -> np.ndarray:
        # dense LQ: dx_k = Phi_k dx0 + G_k du; minimize the quadratic in du by least squares
        Phi, G = [np.eye(nx)], [np.zeros((nx, N * nu))]
        for k in range(N):
            Phi.append(A[k] @ Phi[-1])
            Gk = A[k] @ G[-1]
            Gk[:, k * nu:(k + 1) * nu] += B[k]
            G.append(Gk)
        rows, rhs = [], []
        for k in range(1, N + 1):
            w = np.sqrt(Qf if k == N else Q)[:, None]
            rows.append(w * G[k])
            rhs.append(-(w * (Phi[k] @ dx0[:, None])).ravel())
        rows.append(np.diag(np.sqrt(np.tile(R, N))))
        rhs.append(np.zeros(N * nu))
        sol, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        return sol[:nu]

    eps = 1e-4
    base = du0(np.zeros(nx))
    Kfd = np.column_stack([(du0(eps * e) - base) / eps for e in np.eye(nx)])
    assert np.allclose(Kfd, K[0], rtol=1e-5, atol=1e-6 * np.abs(K[0]).max())


def test_bad_settings_are_reported() -> None:
    pr = short_problem()
    run = a_plan(pr, np.random.default_rng(0))
    from kbplan.errors import KbplanError

    for s in (SimSettings(dt=0.003), SimSettings(delay_s=0.0005), SimSettings(feedback="x"),
              SimSettings(mass_scale=float("nan"))):
        with pytest.raises(KbplanError):
            simulate(run, pr, s)


def test_cli_simulate_writes_the_group(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    sc = tmp_path / "s.yaml"
    base = load_scenario(ROOT / "scenarios" / "paper_static_obstacles.yaml")
    text = (ROOT / "scenarios" / "paper_static_obstacles.yaml").read_text()
    sc.write_text(text)
    out = tmp_path / "r.h5"
    r = runner.invoke(app, ["solve", str(sc), "--no-plots", "-q", "--out", str(out)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", str(out), "--mass-scale", "1.1", "--feedback", "gains"])
    assert r.exit_code in (0, 3), r.output
    assert "Traceback" not in r.output
    with h5py.File(out, "r") as f:
        g = f["ddp/simulations/gains_mass1.1"]
        assert g.attrs["mass_scale"] == 1.1 and g.attrs["feedback"] == "gains"
        assert g.attrs["gains_source"] == "ddp" and g.attrs["hold"] == "zoh"
        n = base.task.N * 100 + 1
        assert g["x"].shape == (n, 20) and g["u"].shape == (n, 4) and g["payload"].shape == (n, 3)
        assert list(g["x"].attrs["names"])[0] in ("theta1", b"theta1")
        feasible = bool(g.attrs["feasible"])
        assert (r.exit_code == 0) == feasible
        assert feasible == (len(g.attrs["violations"]) == 0)
        # the stored payload path is the stored motion's (mass scale leaves the cable alone)
        pr = build_problem(base)
        x, pay = g["x"][()], g["payload"][()]
        for i in (0, 1234, n - 1):
            assert np.allclose(pr.model.payload_position(x[i, :10]), pay[i], atol=1e-12)
    r = runner.invoke(app, ["simulate", str(out), "--run", "nope"])
    assert r.exit_code == 1 and "no such run" in r.output
    r = runner.invoke(app, ["simulate", str(out), "--dt", "0.003"])
    assert r.exit_code == 1 and "must divide" in r.output


def test_plant_run_is_the_step_by_step_plant_bit_for_bit(rng) -> None:
    from kbplan.sim.execute import plant_intervals, plant_run, plant_step

    pr = short_problem()
    step, p = plant_step(), pr.model.p
    c = np.array([1e-3, *pr.model.xi])
    Ua = pr.u_hold + rng.normal(size=(3, 7, 4)) * 3e3
    Ub = pr.u_hold + rng.normal(size=(3, 7, 4)) * 3e3
    X0 = pr.x0 + rng.normal(size=(3, 20)) * 1e-3
    ref = np.empty((3, 7, 20))
    for k in range(3):
        x = X0[k]
        for i in range(7):
            x = np.asarray(step(x, Ua[k, i], Ub[k, i], p, c)).ravel()
            ref[k, i] = x
    assert np.abs(ref[:, -1] - X0).max() > 1e-6  # the crane moved
    np.testing.assert_array_equal(plant_run(X0[1], Ua[1], Ub[1], p, c), ref[1])
    np.testing.assert_array_equal(plant_intervals(X0, Ua, Ub, p, c), ref)


def test_feedback_execution_is_the_step_by_step_control_law_bit_for_bit(rng) -> None:
    """simulate integrates each interval in one call; the same law written out step by step
    (feedback at the nodes, clipped, one plant call per 1 ms) gives the same bits."""
    from kbplan.sim.execute import plant_parameters, plant_step

    pr = short_problem("rk4")
    K = rng.normal(size=(pr.N, 4, 20)) * 2e5
    run = a_plan(pr, rng, gains=K)
    s = SimSettings(feedback="gains", mass_scale=1.3)
    sim = simulate(run, pr, s)
    step, p = plant_step(), plant_parameters(pr, 1.3)
    c = np.array([1e-3, *pr.model.xi])
    lo, hi = np.array(pr.scenario.bounds.u_min), np.array(pr.scenario.bounds.u_max)
    x = pr.x0.copy()
    X, U = [x], []
    for k in range(pr.N):
        u = np.clip(run.u[k] + K[k] @ (x - run.x[k]), lo, hi)
        for _ in range(100):
            x = np.asarray(step(x, u, u, p, c)).ravel()
            X.append(x)
            U.append(u)
    assert np.abs(np.array(U) - run.u.repeat(100, axis=0)).max() > 1.0  # feedback acted
    np.testing.assert_array_equal(sim.x, np.array(X))
    np.testing.assert_array_equal(sim.u[:-1], np.array(U))


def test_a_diverging_execution_ends_in_nan_after_the_first_bad_state(rng) -> None:
    pr = short_problem(horizon=1.0)
    run = a_plan(pr, rng)
    run.u = pr.u_hold + (run.u - pr.u_hold) * 1e4  # far beyond what the crane survives
    sim = simulate(run, pr, SimSettings(feedback="none", saturate=False, dt=0.01,
                                        mass_scale=0.2, stop=False))
    finite = np.all(np.isfinite(sim.x), axis=1)
    first = int(np.argmin(finite))
    assert 0 < first < len(sim.t) - 1 and first % 10  # inside an interval (10 steps)
    assert not finite[first:].any()
    assert np.isfinite(sim.u[first - 1]).all() and np.isnan(sim.u[first:]).all()
    assert sim.metrics["diverged_at_s"] == pytest.approx(sim.t[first])


def holding_plan(offset: float = 0.0):
    """A foh problem with the valve's rate bound (6 t, reduced coordinates, 3 s) and a plan
    that holds the crane still at its start, slewed by ``offset`` rad: executed from the
    start, the tracker first has to take the crane ``offset`` round."""
    data = {"name": "hold_test",
            "crane": {"preset": "default", "overrides": {"payload": {"mass": 6000.0}}},
            "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
                     "goal": {"payload": [4.7321, 8.1962, 3.0]}, "horizon": 3.0, "dt": 0.1,
                     "integrator": "rk4", "hold": "foh", "coordinates": "reduced"},
            "bounds": {"u_rate_max": "valve"}}
    pr = build_problem(scenario_from_data(data, "<test>"))
    X = np.tile(pr.x0, (pr.N + 1, 1))
    X[:, 0] += offset
    run = make_run(pr, "hold", "rollout", X, np.tile(pr.u_hold, (pr.N + 1, 1)),
                   status="converged", message="", iterations=0, solve_time_s=0.0,
                   setup_time_s=0.0, history={})
    run.name = "hold"
    return pr, run


@pytest.mark.usefixtures("uncompiled")  # holding_plan: see test_robust.py
def test_a_high_gain_tracker_diverges_against_the_rate_limit_the_shipped_one_holds(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The mechanism of the diverging executions: a high-gain proportional tracking law
    (position weight 1e6, the earlier law) asks for force rates past the valve's 2 MN/s on a
    19 cm slew error, the clipped rates pump the sway and the motion runs away until a
    stroke leaves its range, where the execution stops, named; the shipped law (low
    proportional gains and integral action) takes the crane round within the bounds."""
    import kbplan.sim.lqr as lqr

    pr, run = holding_plan(0.02)
    held = simulate(run, pr, SimSettings(feedback="track"))
    assert not held.stopped and held.metrics["saturated_fraction"] == 0.0
    assert held.metrics["max_sway_deg"] < 10.0
    assert held.metrics["deviation_max_m"] < 0.25  # the 19 cm it started off, not more
    monkeypatch.setattr(lqr, "TRACK_Q_POS", 1e6)
    monkeypatch.setattr(lqr, "TRACK_Q_I", 0.0)
    monkeypatch.setattr(lqr, "TRACK_TERMINAL", 10.0)
    sim = simulate(run, pr, SimSettings(feedback="track"))
    assert sim.metrics["saturated_fraction"] > 0.01
    assert sim.stopped.startswith("stopped: stroke d") and sim.violations[0] == sim.stopped
    t_stop = sim.metrics["stopped_at_s"]
    assert 0.0 < t_stop < 3.0 and f"at t = {t_stop:.3f} s" in sim.stopped
    i = int(np.argmin(np.all(np.isfinite(sim.x), axis=1)))  # the first sample not simulated
    assert sim.t[i - 1] == pytest.approx(t_stop)
    assert np.isnan(sim.x[i:]).all() and np.isnan(sim.u[i - 1:]).all()
    name = sim.stopped.split()[2]
    lo, hi = getattr(pr.scenario.bounds, name)
    z = sim.x[:i, {"d4": 3, "d6": 5, "d8": 7}[name]]
    assert not (lo <= z[-1] <= hi) and np.all((z[:-1] >= lo - 1e-6) & (z[:-1] <= hi + 1e-6))
    assert np.isnan(sim.metrics["terminal_error_m"])  # no end to judge, no absurd figure
    assert sim.attrs()["stopped"] == sim.stopped
    free = simulate(run, pr, SimSettings(feedback="track", stop=False))
    assert free.metrics["max_sway_deg"] > 90.0  # unstopped it runs away


@pytest.mark.usefixtures("uncompiled")  # holding_plan: see test_robust.py
def test_the_verify_cases_share_one_tracking_law_and_match_each_case_alone(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A feedback law depends on the plan alone: the verify cases design it once, and each
    case's motion is bit for bit the one it has executed alone (its own law designed)."""
    import kbplan.sim.execute as ex
    from kbplan.sim.verify import run_verify, verify_settings

    pr, run = holding_plan(0.02)
    cases = verify_settings(pr)
    assert len(cases) == 5 and {c.feedback for c in cases} == {"track"}
    calls: list[int] = []
    real = ex.tracking_law
    monkeypatch.setattr(ex, "tracking_law", lambda *a: calls.append(1) or real(*a))
    sims = run_verify(run, pr)
    assert len(calls) == 1 and [s.name for s in sims] == [c.name for c in cases]
    c, sim = cases[-1], sims[-1]  # the heavier payload, delayed: the last to share the law
    alone = simulate(run, pr, c)
    np.testing.assert_array_equal(sim.x, alone.x)
    np.testing.assert_array_equal(sim.u, alone.u)
    assert sim.violations == alone.violations and len(calls) == 2


@pytest.mark.usefixtures("uncompiled")  # holding_plan: see test_robust.py
def test_the_integral_action_removes_the_offset_of_another_payload_mass(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Holding still at payload mass x1.1: the holding forces differ by 10 %; a proportional
    law keeps an offset, the shipped law's integral takes it out by the end."""
    import kbplan.sim.lqr as lqr

    pr, run = holding_plan()
    with_i = simulate(run, pr, SimSettings(feedback="track", mass_scale=1.1))
    monkeypatch.setattr(lqr, "TRACK_Q_I", 0.0)
    without = simulate(run, pr, SimSettings(feedback="track", mass_scale=1.1))
    assert without.metrics["terminal_error_m"] > 0.02
    assert with_i.metrics["terminal_error_m"] < without.metrics["terminal_error_m"] / 3


def test_goal_is_judged_on_the_executed_payload_geometry() -> None:
    """With the plant's cable 1.3x the nominal 2 m, a crane held at the goal pose hangs its
    payload 0.6 m below the goal: the executed motion misses the goal (terminal error 0.6 m,
    a violation), though the nominal crane's payload in the same state is on it."""
    from conftest import holding_run

    here = [4.7321, 8.1962, 3.0]
    data = {"name": "goal_test", "profile": "paper",
            "task": {"start": {"payload": here}, "goal": {"payload": here},
                     "horizon": 0.3, "dt": 0.1, "integrator": "rk4", "goal_tolerance": 0.1}}
    pr = build_problem(scenario_from_data(data, "<test>"))
    run = holding_run(pr)
    assert pr.model.p[PARAM_INDEX["payload.cable_length"]] == 2.0
    same = simulate(run, pr, SimSettings(feedback="none"))
    assert same.violations == [] and same.metrics["terminal_error_m"] < 1e-6
    longer = simulate(run, pr, SimSettings(feedback="none", cable_scale=1.3))
    assert longer.metrics["terminal_error_m"] == pytest.approx(0.6, abs=1e-6)
    assert any("goal missed" in v for v in longer.violations), longer.violations
