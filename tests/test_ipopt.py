"""The Ipopt backend (kbplan.solvers.ipopt) on a small version of the paper's Sec. 4.3 problem.

Every check is a property computed independently of the backend: the stored constraint
violation against Phi of the stored states, the clearance from the payload positions and the
sphere, the transcription's own discrete equations from the model's numpy functions, the
Baumgarte run against a replay through the model's step, the objective against DDP on the same
discrete model, and the hand-assembled derivatives against CasADi's automatic differentiation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import COMPARISON, small_overrides

from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers import ipopt as ib
from kbplan.solvers import run_backend
from kbplan.solvers.ddp import solve as run_ddp

SCENARIO = COMPARISON


@pytest.fixture(scope="module")
def problem() -> Problem:
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides()))
    assert prob.N == 20 and all(o.planned for o in prob.obstacles) and prob.obstacles
    return prob


@pytest.fixture(scope="module")
def runs(problem: Problem) -> dict:
    """One Ipopt run per formulation, solved on first use."""
    cache: dict = {}

    def get(formulation: str):
        if formulation not in cache:
            cache[formulation] = ib.solve(problem, formulation)
        return cache[formulation]

    return get


def clearance(problem: Problem, X: np.ndarray) -> np.ndarray:
    """Payload centre to the sphere's surface minus the payload radius, m, per node."""
    sph = problem.scenario.obstacles.spheres[0]
    P = np.array([problem.model.payload_position(x[:10]) for x in X])
    r_payload = problem.scenario.crane_params.payload.radius
    return np.linalg.norm(P - np.array(sph.center), axis=1) - sph.radius - r_payload


# -- agreement with DDP ------------------------------------------------------------------------
def test_baumgarte_matches_ddp_with_shrinking_barrier(problem, runs):
    """Same discrete model, same objective: Ipopt's hard constraints and DDP's shrinking
    barrier reach the same objective (DDP keeps a small barrier margin)."""
    ddp = run_ddp(problem, "shrink")
    ip = runs("baumgarte")
    assert ddp.status == "converged" and ip.status == "converged"
    assert abs(ip.cost - ddp.cost) <= 0.01 * ddp.cost, (ip.cost, ddp.cost)


# -- every formulation -------------------------------------------------------------------------
@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_converged_and_feasible(problem, runs, formulation):
    run = runs(formulation)
    assert run.status == "converged", run.message
    assert run.backend == "ipopt" and run.formulation == formulation
    assert run.violations == []
    assert run.x.shape == (problem.N + 1, 20) and run.u.shape == (problem.N, 4)
    np.testing.assert_array_equal(run.x[0], problem.x0)
    for key in ("cost", "max_violation"):
        h = run.history[key]
        assert len(h) == run.iterations + 1 and np.all(np.isfinite(h))
    assert run.history["max_violation"][-1] <= problem.scenario.solver.ipopt.tol
    assert run.setup_time_s > 0 and run.solve_time_s > 0


@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_stored_violation_is_phi_of_stored_states(problem, runs, formulation):
    run = runs(formulation)
    phi = np.array([np.linalg.norm(problem.model.constraints(x[:10])) for x in run.x])
    np.testing.assert_allclose(run.constraint_violation, phi, rtol=1e-12, atol=1e-15)
    if formulation == "dae":
        assert phi[2:].max() < 1e-6
        assert phi[:2].max() < 1e-12  # fixed start, at rest: q_1 = q_0


@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_obstacle_clearance(problem, runs, formulation):
    run = runs(formulation)
    c = clearance(problem, run.x)
    np.testing.assert_allclose(run.clearance[:, 0], c, atol=1e-12)
    d_plan = problem.scenario.obstacles.d_safe + problem.scenario.obstacles.plan_margin
    # the planner's rows hold at the nodes and at mid-step, q_k + dt/2 q'_k
    mid = clearance(problem, np.hstack([run.x[:-1, :10] + 0.5 * problem.dt * run.x[:-1, 10:],
                                        run.x[:-1, 10:]]))
    both = np.concatenate([c[:-1], mid])
    assert both.min() >= d_plan - 1e-6
    assert both.min() <= d_plan + 1e-3  # active: the sphere shapes the path
    # and the verified clearance (coal, 10 ms) keeps d_safe
    assert run.clearance_parts.min_per_pair()[run.clearance_parts.parts.index("payload"),
                                              0] >= problem.scenario.obstacles.d_safe


def test_obstacle_terms_matter():
    """Without obstacle constraints the optimal path comes closer than d_safe (so the clearance
    tests above test something)."""
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides(
        "obstacles.avoid=false")))
    run = ib.solve(prob, "dae")
    assert run.status == "converged"
    assert clearance(prob, run.x).min() < prob.scenario.obstacles.d_safe - 0.02


# -- the transcriptions' own equations -----------------------------------------------------------
def _euler_kinematics_hold(run, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Assert q_{k+1} = q_k + dt q'_k (both DAE transcriptions); return (q, q')."""
    q, qd = run.x[:, :10], run.x[:, 10:]
    np.testing.assert_allclose(q[1:], q[:-1] + dt * qd[:-1], rtol=0, atol=1e-8)
    return q, qd


def test_dae_satisfies_its_discrete_equations(problem, runs):
    run = runs("dae")
    m, dt = problem.model, problem.dt
    q, qd = _euler_kinematics_hold(run, dt)
    # M (q'_{k+1} - q'_k) / dt - F - B u lies in the range of Phi_q^T (that is -Phi_q^T lambda)
    for k in range(problem.N):
        r = m.mass_matrix(q[k]) @ (qd[k + 1] - qd[k]) / dt - m.bias_forces(q[k], qd[k]) \
            - m.B @ run.u[k]
        G = m.constraint_jacobian(q[k])
        lam, *_ = np.linalg.lstsq(G.T, -r, rcond=None)
        scale = np.linalg.norm(m.bias_forces(q[k], qd[k])) + np.linalg.norm(run.u[k])
        assert np.linalg.norm(r + G.T @ lam) <= 1e-5 * scale, k
    # consistent terminal velocity
    G = m.constraint_jacobian(q[-1])
    assert np.linalg.norm(G @ qd[-1]) < 1e-6


def test_dae_index1_holds_acceleration_constraint_and_drifts(problem, runs):
    run = runs("dae_index1")
    m, dt = problem.model, problem.dt
    q, qd = _euler_kinematics_hold(run, dt)
    for k in range(problem.N):
        acc = m.constraint_jacobian(q[k]) @ (qd[k + 1] - qd[k]) / dt \
            + m.constraint_gamma(q[k], qd[k])
        assert np.linalg.norm(acc) < 1e-5, k
    # Phi is not imposed: it drifts well above the index-3 transcription's
    assert run.constraint_violation[-1] > 1e3 * max(runs("dae").constraint_violation.max(),
                                                    1e-9)


def test_baumgarte_is_the_ddp_model(problem, runs):
    """The run replays exactly through the scenario's discrete step (what DDP integrates)."""
    run = runs("baumgarte")
    X = problem.model.rollout(problem.x0, run.u)
    np.testing.assert_allclose(run.x, X, rtol=0, atol=1e-6)


# -- the NLP itself --------------------------------------------------------------------------------
@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_initial_guess_is_the_holding_rollout(problem, formulation):
    nlp = ib.build_nlp(problem, formulation)
    X, V, L = nlp.unpack(nlp.z0)
    U = np.tile(problem.u_hold, (problem.N, 1))
    np.testing.assert_allclose(V * problem.u_scale, U, rtol=1e-12)
    np.testing.assert_allclose(X, problem.model.rollout(problem.x0, U), rtol=1e-12, atol=1e-14)
    if formulation == "baumgarte":
        assert L is None
    else:
        lam = [problem.model.multipliers(X[k], U[k]) for k in range(problem.N)]
        np.testing.assert_allclose(L, lam, rtol=1e-12)
    np.testing.assert_array_equal(nlp.pack(X, V, L), nlp.z0)
    assert nlp.lbg.shape == nlp.ubg.shape == (nlp.nlp["g"].shape[0],)


@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_assembled_derivatives_match_casadi(formulation):
    """grad_f, jac_g and hess_lag, assembled block by block, equal CasADi's AD of the whole
    MX problem at a random point (short horizon: the whole-problem AD is slow)."""
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides(
        "task.horizon=0.4")))
    nlp = ib.build_nlp(prob, formulation)
    z, f, g = nlp.nlp["x"], nlp.nlp["f"], nlp.nlp["g"]
    rng = np.random.default_rng(7)
    zv = nlp.z0 + 0.01 * rng.standard_normal(z.shape[0])
    lam_g = rng.standard_normal(g.shape[0])
    lam_f = 0.7
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", g.shape[0])
    ref = ca.Function("ref", [z, lf, lg],
                      [f, ca.gradient(f, z), g, ca.jacobian(g, z),
                       ca.triu(ca.hessian(lf * f + ca.dot(lg, g), z)[0])])
    f0, gr0, g0, J0, H0 = (np.asarray(ca.densify(v)) for v in ref(zv, lam_f, lam_g))
    d = nlp.derivatives
    f1, gr1 = d["grad_f"](zv, [])
    g1, J1 = d["jac_g"](zv, [])
    H1 = d["hess_lag"](zv, [], lam_f, lam_g)
    assert H1.sparsity().is_triu()
    for a, b in ((f1, f0), (gr1, gr0), (g1, g0), (J1, J0), (H1, H0)):
        a = np.asarray(ca.densify(a))
        np.testing.assert_allclose(a, b.reshape(a.shape), rtol=1e-9,
                                   atol=1e-9 * max(1.0, np.abs(b).max()))


def test_unknown_formulation(problem):
    with pytest.raises(ValueError, match="allowed"):
        ib.build_nlp(problem, "collocation")


# -- status, progress, interruption --------------------------------------------------------------
def test_progress_rows_follow_the_history(problem):
    rows: list[dict] = []
    run = run_backend(problem, "ipopt:dae", rows.append)
    assert run.status == "converged"
    assert [r["iter"] for r in rows] == list(range(run.iterations + 1))
    np.testing.assert_allclose([r["cost"] for r in rows], run.history["cost"], rtol=1e-9)
    assert rows[-1]["max_violation"] <= 1e-6


def test_max_iter_status():
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides(
        "solver.ipopt.max_iter=3")))
    run = ib.solve(prob, "dae")
    assert run.status == "max_iter" and run.iterations == 3
    assert len(run.history["cost"]) == 4


def test_interrupt_keeps_the_last_iterate(problem):
    seen: list[dict] = []

    def progress(row: dict) -> None:
        seen.append(row)
        if row["iter"] == 2:
            raise KeyboardInterrupt

    run = ib.solve(problem, "baumgarte", progress)
    assert run.status == "interrupted"
    assert run.iterations == 2
    assert run.cost == pytest.approx(seen[-1]["cost"], rel=1e-9)
    assert np.all(np.isfinite(run.x))


@pytest.mark.parametrize("formulation", ib.FORMULATIONS)
def test_solution_meets_every_inequality_row_of_its_nlp(problem, runs, formulation):
    """The NLP has exactly the problem's inequalities g >= 0 (every stage and the terminal
    state), each bounded [0, inf), and every other row an equality [0, 0]; the solution meets
    each inequality, evaluated from the problem's own g at the stored states and controls."""
    nlp = ib.build_nlp(problem, formulation)
    g, gs = problem.symbolic["g"], problem.symbolic["g_state"]
    N = problem.N
    n_in = N * g.size1_out(0) + gs.size1_out(0)
    ineq = np.isinf(nlp.ubg)
    assert int(ineq.sum()) == n_in
    assert np.all(nlp.lbg[ineq] == 0.0)
    assert np.all(nlp.lbg[~ineq] == 0.0) and np.all(nlp.ubg[~ineq] == 0.0)
    run = runs(formulation)
    V = run.u / problem.u_scale
    t = problem.stage_times()
    rows = [np.asarray(g(run.x[k], V[k], problem.w, t[k])).ravel() for k in range(N)]
    rows.append(np.asarray(gs(run.x[N], problem.w, t[N])).ravel())
    assert min(r.min() for r in rows) >= -1e-6
