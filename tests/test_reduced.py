"""Planning in the independent coordinates (``task.coordinates: reduced``).

Independent checks: the closed-form dependent coordinates close both loops (Phi = 0 and
Phi_q q' = 0, against the full model's own constraint functions); on that manifold the reduced
accelerations equal the full Baumgarte ODE's (whose stabilization terms vanish there) at random
consistent states and forces; the reduced ODE's and RK4 first-order-hold step's Jacobians
against central finite differences; the Problem's maps between the full state and the planner's
are inverse to each other, and its cost and constraint functions are the full problem's at the
mapped state. None of these compiles C (the SX functions are evaluated directly).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fd_jacobian

from kbplan.crane import symbolic as sym
from kbplan.crane.model import (
    _reduced_ode_with_jacobians,
    foh_step_functions,
    reduced_full_state,
    reduced_state,
)
from kbplan.errors import KbplanError, ScenarioError
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario

EXECUTABLE = "scenarios/static_obstacles_executable.yaml"
IDX = list(sym.Q_INDEPENDENT)


def random_reduced_states(model, rng, n):
    """n reduced states about the start pose: q_r within the joints' working range, rates of
    up to 0.5 rad/s (m/s)."""
    xr0 = reduced_state(model.rest_state([4.7321, 8.1962, 3.0]))
    out = []
    for _ in range(n):
        dq = rng.uniform(-1, 1, 6) * np.array([1.0, 0.3, 0.3, 1.0, 0.15, 0.15])
        dq[3] = rng.uniform(0.2, 4.0) - xr0[3]  # d4 inside its stroke
        out.append(np.concatenate([xr0[:6] + dq, rng.uniform(-0.5, 0.5, 6)]))
    return out


def test_closed_form_coordinates_close_both_loops(model, rng) -> None:
    """q(q_r) and q'(q_r, q_r') satisfy the full model's Phi(q) = 0 and Phi_q(q) q' = 0, keep
    q_r as they are, and reproduce the model's own rest state (cylinder_coordinates)."""
    full = reduced_full_state()
    for xr in random_reduced_states(model, rng, 20):
        x = np.asarray(full(xr, model.p)).ravel()
        q, qd = x[:10], x[10:]
        assert np.abs(model.constraints(q)).max() < 1e-12
        assert np.abs(model.constraint_jacobian(q) @ qd).max() < 1e-12
        assert np.array_equal(reduced_state(x), xr)
    x0 = model.rest_state([4.7321, 8.1962, 3.0])
    assert np.abs(np.asarray(full(reduced_state(x0), model.p)).ravel() - x0).max() < 1e-14


def test_reduced_accelerations_equal_the_baumgarte_odes_on_the_manifold(model, rng) -> None:
    """At consistent states the Baumgarte terms vanish, so the exact constrained dynamics in
    q_r and the full KKT solve must give the same q_r'' (to 1e-10 relative)."""
    ode = _reduced_ode_with_jacobians()
    full = reduced_full_state()
    for xr in random_reduced_states(model, rng, 20):
        u = model.holding_controls(model.rest_state([4.7321, 8.1962, 3.0])) \
            + rng.normal(0.0, 2e5, 4)
        x = np.asarray(full(xr, model.p)).ravel()
        a_full = model.xdot(x, u)[10:][IDX]
        f = np.asarray(ode(xr, u, model.p, model.xi)[0]).ravel()
        assert np.array_equal(f[:6], xr[6:])
        assert np.abs(f[6:] - a_full).max() <= 1e-10 * max(1.0, np.abs(a_full).max())
        # and a wrong model would be caught: the payload sway feels a changed force
        assert np.abs(np.asarray(ode(xr, 1.1 * u, model.p, model.xi)[0]).ravel()[6:]
                      - a_full).max() > 1e-6


def test_reduced_ode_jacobians_against_finite_differences(model, rng) -> None:
    ode = _reduced_ode_with_jacobians()
    for xr in random_reduced_states(model, rng, 3):
        u = rng.normal(0.0, 3e5, 4)
        _, fx, fu = (np.asarray(v) for v in ode(xr, u, model.p, model.xi))
        Ax = fd_jacobian(lambda z, u=u: ode(z, u, model.p, model.xi)[0], xr, 1e-6)
        Au = fd_jacobian(lambda v, xr=xr: ode(xr, v, model.p, model.xi)[0], u, 1.0)
        assert np.abs(fx - Ax).max() <= 1e-5 * max(1.0, np.abs(Ax).max())
        assert np.abs(fu - Au).max() <= 1e-5 * max(1e-6, np.abs(Au).max())


def test_reduced_foh_step_jacobian_against_finite_differences(model, rng) -> None:
    """The RK4 first-order-hold step of z_r = (x_r, u / u_scale) and its chained Jacobians."""
    step, jac = foh_step_functions("rk4", 1, "reduced")
    us = np.full(4, 1e6)
    c = np.concatenate([[0.1], model.xi, us])
    xr = random_reduced_states(model, rng, 1)[0]
    z = np.concatenate([xr, rng.uniform(-0.5, 0.5, 4)])
    r = rng.normal(0.0, 5e5, 4)
    zn, A, B = (np.asarray(v) for v in jac(z, r, model.p, c))
    assert np.array_equal(zn.ravel(), np.asarray(step(z, r, model.p, c)).ravel())
    assert np.allclose(zn.ravel()[12:], z[12:] + 0.1 * r / us, rtol=0, atol=1e-15)
    A_fd = fd_jacobian(lambda v: step(v, r, model.p, c), z, 1e-6)
    B_fd = fd_jacobian(lambda v: step(z, v, model.p, c), r, 10.0)
    assert np.abs(A - A_fd).max() <= 1e-6 * np.abs(A_fd).max()
    assert np.abs(B - B_fd).max() <= 1e-6 * np.abs(B_fd).max()


def test_one_reduced_step_is_the_full_step_on_the_manifold(model, rng) -> None:
    """From a consistent state, one RK4 foh step in q_r and one of the full Baumgarte model
    integrate the same motion (Baumgarte acts off the manifold only): they differ by the two
    discretizations' local errors, O(dt^5), so halving dt shrinks the difference more than
    16-fold, and the forces' part is the same."""
    step_r, _ = foh_step_functions("rk4", 1, "reduced")
    step_f, _ = foh_step_functions("rk4", 1)
    us = np.full(4, 1e6)
    un = model.holding_controls(model.rest_state([4.7321, 8.1962, 3.0])) / us
    for xr in random_reduced_states(model, rng, 3):
        x = np.asarray(reduced_full_state()(xr, model.p)).ravel()
        r = rng.normal(0.0, 2e5, 4)
        diff = []
        for dt in (0.1, 0.05, 0.025):
            c = np.concatenate([[dt], model.xi, us])
            zr = np.asarray(step_r(np.concatenate([xr, un]), r, model.p, c)).ravel()
            zf = np.asarray(step_f(np.concatenate([x, un]), r, model.p, c)).ravel()
            assert np.abs(zr[12:] - zf[20:]).max() < 1e-15
            diff.append(np.abs(zr[:12] - reduced_state(zf[:20])).max())
        assert diff[0] > 16 * diff[1] > 256 * diff[2]
        assert diff[2] < 1e-6


@pytest.fixture(scope="module")
def problems():
    full = build_problem(load_scenario(EXECUTABLE, ["task.coordinates=full"]))
    red = build_problem(load_scenario(EXECUTABLE, ["task.coordinates=reduced"]))
    return full, red


def test_problem_maps_between_full_and_planner_states(problems, rng) -> None:
    full, red = problems
    assert (red.nx, full.nx) == (16, 24)
    assert np.array_equal(red.z0[:12], reduced_state(full.x0))
    assert np.array_equal(red.z0[12:], full.z0[20:])
    # a consistent trajectory: the rest state map of random reduced states
    Xr = np.array(random_reduced_states(red.model, rng, red.N + 1))
    X = red.full_states(Xr)
    U = rng.normal(0.0, 3e5, (red.N + 1, 4))
    Z, V = red.decisions(X, U)
    assert Z.shape == (red.N + 1, 16) and np.array_equal(Z[:, :12], Xr)
    X2, U2 = red.controls(Z, V)
    assert np.abs(X2 - X).max() < 1e-14 and np.abs(U2 - U).max() < 1e-6
    assert np.abs(red.model.constraints_many(X2[:, :10])).max() < 1e-12
    # gains: on the full state, zero for the dependent coordinates; normalized_gains inverts
    K = rng.normal(size=(red.N, 4, 16))
    Kp = red.physical_gains(K)
    assert Kp.shape == (red.N, 4, 24)
    for j in (4, 5, 6, 7):
        assert not Kp[:, :, j].any() and not Kp[:, :, 10 + j].any()
    dz = rng.normal(size=16)
    dx = np.concatenate([np.zeros(20), dz[12:]])  # dz[12:] as physical force deviations
    dx[IDX] = dz[:6]
    dx[[10 + i for i in IDX]] = dz[6:12]
    # the law on the full state's deviation equals the planner's on its own (units aside)
    Kn = red.normalized_gains(Kp)
    assert np.allclose(Kn, K, rtol=1e-15, atol=0)
    assert np.allclose(Kp[0] @ dx, (K[0] * red.v_scale[:, None]) @ np.concatenate(
        [dz[:12], dz[12:] / red.u_scale]), rtol=1e-12)


def test_reduced_cost_and_constraints_are_the_full_ones_at_the_mapped_state(problems,
                                                                               rng) -> None:
    """The reduced problem's stage, terminal and constraint functions are those of the full
    problem composed with the closed-form map (defined once, on the full state)."""
    full, red = problems
    fs, rs = full.symbolic, red.symbolic
    for xr in random_reduced_states(red.model, rng, 5):
        zr = np.concatenate([xr, rng.uniform(-0.5, 0.5, 4)])
        zf = np.concatenate([red.full_states(zr[None, :])[0], zr[12:]])
        v, t = rng.normal(size=4), 1.3
        for name in ("stage", "g"):
            a = np.asarray(fs[name](zf, v, full.w, t)[0]).ravel()
            b = np.asarray(rs[name](zr, v, red.w, t)[0]).ravel()
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12)
        for name in ("terminal", "g_state"):
            a = np.asarray(fs[name](zf, full.w, t)[0]).ravel()
            b = np.asarray(rs[name](zr, red.w, t)[0]).ravel()
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12)
        # the gradient is the full one chained through the map (its Jacobian by differences)
        g = np.asarray(rs["stage_derivs"](zr, v, red.w, t)[1]).ravel()
        g_fd = fd_jacobian(lambda z, v=v: rs["stage"](z, v, red.w, 1.3)[0], zr, 1e-7).ravel()
        assert np.abs(g - g_fd).max() <= 1e-5 * max(1.0, np.abs(g_fd).max())


def test_reduced_coordinates_need_foh_and_refuse_the_dae_transcriptions(problems) -> None:
    with pytest.raises(ScenarioError, match="task.coordinates: reduced needs task.hold: foh"):
        load_scenario(EXECUTABLE, ["task.coordinates=reduced", "task.hold=zoh",
                                   "bounds.u_rate_max=null", "weights.R_rate=0"])
    with pytest.raises(ScenarioError, match="task.coordinates"):
        load_scenario(EXECUTABLE, ["task.coordinates=minimal"])
    from kbplan.solvers.ipopt import build_nlp

    _, red = problems
    with pytest.raises(KbplanError, match="task.coordinates: reduced use ipopt:baumgarte"):
        build_nlp(red, "dae")
