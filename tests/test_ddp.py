"""The DDP solver: derivatives, backward pass, line search, and the paper's Sec. 4.2 results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers.backward import backward_step_function
from kbplan.solvers.ddp import (
    DDPSolver,
    Derivatives,
    backward_pass,
)
from kbplan.solvers.ddp import solve as run_ddp

STATIC = "scenarios/paper_static_obstacles.yaml"
FREE = "scenarios/paper_no_obstacles.yaml"


def opts(problem, schedule: str = "fixed", **settings):
    """(settings, barrier) of the problem's scenario with a barrier schedule and changes."""
    sc = problem.scenario
    return (sc.solver.ddp.model_copy(update=settings),
            sc.barrier.model_copy(update={"schedule": schedule}))


@pytest.fixture(scope="module")
def problem():
    return build_problem(load_scenario(STATIC))


@pytest.fixture(scope="module")
def solver(problem):
    return DDPSolver(problem, *opts(problem))


@pytest.fixture(scope="module")
def nominal(problem, solver):
    """A mid-solve iterate (a few iterations in): a generic trajectory with active barriers."""
    res = DDPSolver(problem, *opts(problem, max_iter=4)).solve()
    return res.X, res.V


def _open_loop_cost(solver, problem, X0, V):
    return solver.metrics(np.tile(X0, (solver.N + 1, 1)), V, problem.w)[0]


def test_cost_gradient_matches_finite_differences(problem, solver, nominal):
    """Costate recursion p_k = l_x + A^T p_{k+1} on the derivatives gives dJ/dv_k = l_u + B^T p."""
    X, V = nominal
    D = solver.derivatives(X, V, problem.w)
    p = D.lfx.copy()
    grad = np.zeros_like(V)
    for k in range(solver.N - 1, -1, -1):
        B = D.B[k] * D.scale[None, :]
        grad[k] = D.lu[k] + B.T @ p
        p = D.lx[k] + D.A[k].T @ p
    rng = np.random.default_rng(3)
    for k in rng.choice(solver.N, size=6, replace=False):
        for j in range(4):
            h = 1e-7  # small: the relaxed barrier is only C1 at delta (FD error ~ h)
            Vp, Vm = V.copy(), V.copy()
            Vp[k, j] += h
            Vm[k, j] -= h
            fd = (_open_loop_cost(solver, problem, X[0], Vp)
                  - _open_loop_cost(solver, problem, X[0], Vm)) / (2 * h)
            assert fd == pytest.approx(grad[k, j], rel=2e-4, abs=1e-4 * np.abs(grad).max())


def test_compiled_backward_pass_matches_numpy_reference(problem, solver, nominal):
    X, V = nominal
    D = solver.derivatives(X, V, problem.w)
    for mu in (0.0, 1e-3):
        K_ref, d_ref, dv1_ref, dv2_ref = backward_pass(D, mu)
        Kf, d, dv1, dv2 = solver.backward(X, V, problem.w, mu)
        np.testing.assert_allclose(solver.gains(Kf), K_ref, atol=1e-9 * np.abs(K_ref).max())
        np.testing.assert_allclose(d, d_ref, atol=1e-9)
        assert dv1 == pytest.approx(dv1_ref, rel=1e-9)
        assert dv2 == pytest.approx(dv2_ref, rel=1e-9)


def test_expected_decrease_is_first_order_exact(problem, solver, nominal):
    X, V = nominal
    Kf, d, dv1, dv2 = solver.backward(X, V, problem.w, 0.0)
    J0 = solver.metrics(X, V, problem.w)[0]
    assert dv1 < 0
    ratios = []
    for a in (1e-3, 1e-4):
        trial = solver.rollout(X, V, Kf, d, a, problem.w)
        ratios.append((J0 - trial.cost) / -(a * dv1 + a * a * dv2))
    assert ratios[-1] == pytest.approx(1.0, abs=2e-2)


def _random_lq(rng, N=6, nx=20, nu=4):
    A = np.eye(nx) + 0.1 * rng.standard_normal((N, nx, nx))
    B = rng.standard_normal((N, nx, nu))
    def spd(n):
        M = rng.standard_normal((n, n))
        return M @ M.T + n * np.eye(n)
    H = [spd(nx + nu) for _ in range(N)]
    Q = np.array([h[:nx, :nx] for h in H])
    R = np.array([h[nx:, nx:] for h in H])
    S = np.array([h[nx:, :nx] for h in H])
    q, r = rng.standard_normal((N, nx)), rng.standard_normal((N, nu))
    P, pf = spd(nx), rng.standard_normal(nx)
    x0 = rng.standard_normal(nx)
    return A, B, Q, R, S, q, r, P, pf, x0


def _dense_lq(A, B, Q, R, S, q, r, P, pf, x0):
    """Exact minimizer of the LQ problem by one dense KKT solve over all u (x eliminated)."""
    N, nx, nu = B.shape
    # x_k = Phi_k x0 + sum_j G_kj u_j
    Phi = [np.eye(nx)]
    G = [np.zeros((nx, N * nu))]
    for k in range(N):
        Phi.append(A[k] @ Phi[k])
        Gk = A[k] @ G[k]
        Gk[:, k * nu:(k + 1) * nu] += B[k]
        G.append(Gk)
    H = np.zeros((N * nu, N * nu))
    g = np.zeros(N * nu)
    for k in range(N):
        Eu = np.zeros((nu, N * nu))
        Eu[:, k * nu:(k + 1) * nu] = np.eye(nu)
        xc, Gx = Phi[k] @ x0, G[k]
        H += Gx.T @ Q[k] @ Gx + Eu.T @ R[k] @ Eu + Eu.T @ S[k] @ Gx + Gx.T @ S[k].T @ Eu
        g += Gx.T @ (Q[k] @ xc + q[k]) + Eu.T @ (S[k] @ xc + r[k])
    H += G[N].T @ P @ G[N]
    g += G[N].T @ (P @ Phi[N] @ x0 + pf)
    return np.linalg.solve(H, -g).reshape(N, nu), H, G, Phi


def test_one_backward_pass_solves_lq_problem_exactly():
    """On a linear-quadratic problem one DDP iteration from u = 0 is the exact optimum, and the
    first gain equals the optimum's sensitivity to x0 (both against a dense solve)."""
    rng = np.random.default_rng(11)
    A, B, Q, R, S, q, r, P, pf, x0 = _random_lq(rng)
    N, nx, nu = B.shape
    X = [x0]
    for k in range(N):
        X.append(A[k] @ X[k])
    X = np.array(X)
    D = Derivatives(A, B, np.array([Q[k] @ X[k] + q[k] for k in range(N)]),
                    np.array([S[k] @ X[k] + r[k] for k in range(N)]), Q, R, S,
                    P @ X[N] + pf, P, np.ones(nu))
    K, d, _, _ = backward_pass(D, 0.0)
    u_star, H, G, Phi = _dense_lq(A, B, Q, R, S, q, r, P, pf, x0)
    x, u_ddp = x0.copy(), []
    for k in range(N):
        uk = d[k] + K[k] @ (x - X[k])
        u_ddp.append(uk)
        x = A[k] @ x + B[k] @ uk
    np.testing.assert_allclose(np.array(u_ddp), u_star, rtol=1e-8, atol=1e-10)
    # sensitivity du0*/dx0 from the dense problem: u* = -H^-1 (M x0 + c)
    eps = 1e-6
    du0 = np.column_stack([
        (_dense_lq(A, B, Q, R, S, q, r, P, pf, x0 + eps * e)[0][0] - u_star[0]) / eps
        for e in np.eye(nx)])
    np.testing.assert_allclose(K[0], du0, rtol=1e-5, atol=1e-7)

    # the compiled backward step gives the same gains
    bw = backward_step_function().mapaccum("bw", N, 2)
    rev = lambda a: np.hstack(a[::-1]) if a.ndim == 3 else a[::-1].T  # noqa: E731
    _, _, Kc, dc, _ = bw(D.lfx, D.lfxx, rev(A), rev(B), np.ones(nu), rev(D.lx), rev(D.lu),
                         rev(Q), rev(R), rev(S), 0.0)
    Kc = np.asarray(Kc.full()).reshape(nu, N, nx).transpose(1, 0, 2)[::-1]
    np.testing.assert_allclose(Kc, K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(dc.full()).T[::-1], d, rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def static_run(problem):
    return run_ddp(problem)


def test_accepted_steps_never_increase_the_cost(problem):
    res = DDPSolver(problem, *opts(problem)).solve()
    c = np.array(res.history["cost"])
    assert len(c) == res.iterations + 1
    assert np.all(np.diff(c) <= 1e-12 * np.abs(c[:-1]))


def test_paper_static_obstacles(problem, static_run):
    """Sec. 4.2: every sphere cleared by d_safe, sway within 10 deg and settled, bounds held,
    goal reached to 10 cm (the paper's cost on the default crane, at the paper's force scale,
    ends 8 cm off; the light crane's test below holds 2 cm), and the trajectory is a
    trajectory of the discrete model."""
    run = static_run
    sc = problem.scenario
    assert run.status == "converged", run.message
    assert run.violations == []
    assert run.clearance.min(axis=0).min() >= sc.obstacles.d_safe - 1e-9
    # clearance independently: the payload from the stored states
    for k in range(0, problem.N + 1, 7):
        p = problem.model.payload_position(run.x[k, :10])
        for i, s in enumerate(sc.obstacles.spheres):
            dist = np.linalg.norm(p - np.array(s.center)) - s.radius
            assert dist == pytest.approx(run.clearance[k, i], abs=1e-12)
    assert np.abs(run.x[:, 8:10]).max() <= math.radians(10) + 1e-9
    assert np.degrees(np.abs(run.x[-1, 8:10]).max()) <= 0.5
    b = sc.bounds
    for name, i in (("d4", 3), ("d6", 5), ("d8", 7)):
        lo, hi = getattr(b, name)
        assert lo - 1e-9 <= run.x[:, i].min() and run.x[:, i].max() <= hi + 1e-9
    assert np.all(run.u >= np.array(b.u_min)) and np.all(run.u <= np.array(b.u_max))
    goal = np.array(sc.task.goal.payload)
    assert np.linalg.norm(run.payload[-1] - goal) <= 0.10
    for k in range(problem.N):
        xn = problem.model.step(run.x[k], run.u[k])
        np.testing.assert_allclose(run.x[k + 1], xn, rtol=1e-9, atol=1e-9)


def test_without_obstacle_terms_the_payload_hits_obstacle_1():
    """The paper's point: without the barrier terms the plan collides with obstacle 1."""
    prob = build_problem(load_scenario(FREE))
    run = run_ddp(prob)
    assert run.status == "converged"
    assert run.clearance[:, 0].min() < 0  # inside sphere 1 at some node
    assert run.violations == []  # the spheres are only reported in this scenario


def test_shrinking_barrier_lowers_the_objective(problem):
    fixed = run_ddp(problem, "fixed")
    shrink = run_ddp(problem, "shrink")
    assert shrink.cost < fixed.cost
    assert fixed.history["omega"][-1] == pytest.approx(problem.scenario.barrier.omega)
    assert shrink.history["omega"][-1] < fixed.history["omega"][-1]


def test_paper_line_search_also_converges(problem):
    res = DDPSolver(problem, *opts(problem, line_search="paper")).solve()
    assert res.status == "converged"
    assert set(res.history["alpha"][1:]) <= {1.0, 0.05, 0.0025}


def test_the_cable_kept_clear():
    """Beyond the paper: with the cable kept clear too (a payload-only warm start), coal's
    verified clearance of the cable capsule is >= d_safe from every sphere at every 10 ms,
    where the paper's payload-only plan lets the cable cut through a sphere."""
    sc = load_scenario("scenarios/static_obstacles_cable.yaml")
    run = run_ddp(build_problem(sc))
    assert run.status == "converged" and run.violations == []
    cp = run.clearance_parts
    j = cp.parts.index("cable")
    assert cp.min_per_pair()[j].min() >= sc.obstacles.d_safe
    # both solves' accepted steps are counted: one logged row per step after the start row
    assert run.iterations == len(run.history["cost"]) - 1
    paper = run_ddp(build_problem(load_scenario(STATIC)))
    pc = paper.clearance_parts
    assert pc.min_per_pair()[pc.parts.index("cable")].min() < 0
    assert len(run.history["cost"]) == run.iterations + 1


def test_paper_static_obstacles_light_crane_reaches_the_goal_to_2cm() -> None:
    """On the light crane (a tenth of the paper's forces) the same task ends within 2 cm."""
    from pathlib import Path

    from kbplan.solvers import run_backend

    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "scenarios" / "paper_static_obstacles.yaml",
                       ["crane.preset=light"])
    pr = build_problem(sc)
    run = run_backend(pr, "ddp")
    assert run.ok, run.violations
    goal = np.array(sc.task.goal.payload)
    assert np.linalg.norm(run.payload[-1] - goal) <= 0.02
