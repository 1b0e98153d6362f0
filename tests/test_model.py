"""Physical checks of the crane model (kbplan.model / kbplan.symbolic).

Every check compares the model against an independent computation: finite differences of the
energies and constraints, closed-form physics from the crane parameters, conservation of energy
under our own RK4 integration, virtual work along feasible motions, the closed-form solution of
the Baumgarte error ODE, and the numpy inverse kinematics against the CasADi forward kinematics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from kbplan.errors import UnreachableError
from kbplan.model import CraneModel

P_START = (4.7321, 8.1962, 3.0)  # the paper's start payload position, m
P_GOAL = (-4.7321, 8.1962, 3.0)  # the paper's goal: the start slewed by 120 deg
NQ = 10


# -- helpers ---------------------------------------------------------------------------------
def fd_jacobian(f, x: np.ndarray, h: float) -> np.ndarray:
    """Central finite differences: J[..., j] = (f(x + h e_j) - f(x - h e_j)) / 2h."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((np.asarray(f(x + e), dtype=float) - np.asarray(f(x - e), dtype=float))
                    / (2 * h))
    return np.stack(cols, axis=-1)


def null_space(G: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the null space of G, by SVD."""
    _, s, vt = np.linalg.svd(G)
    rank = int(np.sum(s > 1e-12 * s[0]))
    return vt[rank:].T


def consistent_velocity(model: CraneModel, q: np.ndarray, rng: np.random.Generator,
                        speed: float) -> np.ndarray:
    """A random q' with Phi_q q' = 0, norm ``speed``, and clearly nonzero sway rates."""
    N = null_space(model.constraint_jacobian(q))
    assert N.shape[1] == 6  # 10 coordinates, 4 independent loop-closure constraints
    while True:
        qd = N @ rng.normal(size=N.shape[1])
        qd *= speed / np.linalg.norm(qd)
        if min(abs(qd[8]), abs(qd[9])) > 0.1 * speed:
            return qd


def rk4(f, x0: np.ndarray, dt: float, n: int) -> np.ndarray:
    """Classic RK4 of x' = f(x); returns the states (n + 1, len(x0))."""
    X = np.empty((n + 1, x0.size))
    X[0] = x = x0
    for k in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        X[k + 1] = x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


def reachable_rest_states(model: CraneModel, rng: np.random.Generator, make_payload_position,
                          n: int, max_tries: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to n pairs (payload position, rest state), skipping unreachable positions."""
    out = []
    for _ in range(max_tries):
        p = make_payload_position(rng)
        try:
            out.append((p, model.rest_state(p)))
        except UnreachableError:
            continue
        if len(out) == n:
            break
    return out


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _dir(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def planar_bodies(model: CraneModel, q: np.ndarray) -> list[tuple[float, np.ndarray, float, float]]:
    """(mass, com (r, z), absolute angle, transverse inertia) of the boom-plane bodies.

    Written from the crane parameters and the coordinate definitions in the module docstring of
    kbplan.symbolic, in plain numpy (the model builds these with CasADi).
    """
    c = model.crane
    th2, th3, d4, th5, d6, th7, d8 = q[1:8]
    A = np.array(c.column.pivot)
    K = A + c.inner_boom.length * _dir(th2)
    a3, a7 = th2 + th3, th2 + th7
    Pp = np.array(c.inner_cylinder.base_pin)
    E = A + _rot(th2) @ np.array(c.outer_cylinder.base_pin)
    ic, oc = c.inner_cylinder, c.outer_cylinder
    ext_com = K + (c.outer_boom.length + d4 - c.extension.length / 2) * _dir(a3)
    return [
        (c.inner_boom.mass, A + _rot(th2) @ np.array(c.inner_boom.com), th2, c.inner_boom.inertia),
        (c.outer_boom.mass, K + _rot(a3) @ np.array(c.outer_boom.com), a3, c.outer_boom.inertia),
        (c.extension.mass, ext_com, a3, c.extension.inertia),
        (ic.barrel_mass, Pp + ic.barrel_com * _dir(th5), th5, ic.barrel_inertia),
        (ic.rod_mass, Pp + (ic.rod_com + d6) * _dir(th5), th5, ic.rod_inertia),
        (oc.barrel_mass, E + oc.barrel_com * _dir(a7), a7, oc.barrel_inertia),
        (oc.rod_mass, E + (oc.rod_com + d8) * _dir(a7), a7, oc.rod_inertia),
    ]


def payload_in_slewing_frame(model: CraneModel, q: np.ndarray) -> np.ndarray:
    """Payload (radial, tangential, z) from the tip and the two sway angles, numpy."""
    c = model.crane
    th2, th3, d4, ph1, ph2 = q[1], q[2], q[3], q[8], q[9]
    tip = (np.array(c.column.pivot) + c.inner_boom.length * _dir(th2)
           + (c.outer_boom.length + d4) * _dir(th2 + th3))
    L = c.payload.cable_length
    return np.array([tip[0] + L * math.cos(ph1) * math.sin(ph2), -L * math.sin(ph1),
                     tip[1] - L * math.cos(ph1) * math.cos(ph2)])


# -- 1. mass matrix ----------------------------------------------------------------------------
def test_mass_matrix_symmetric_positive_definite(model, make_q, rng):
    worst_asym, min_eig = 0.0, np.inf
    for _ in range(150):
        q = make_q(rng)
        M = model.mass_matrix(q)
        assert M.shape == (NQ, NQ)
        assert np.all(np.isfinite(M))
        asym = np.linalg.norm(M - M.T) / np.linalg.norm(M)
        assert asym < 1e-9
        w = np.linalg.eigvalsh(0.5 * (M + M.T))
        assert w[0] > 0, f"M not positive definite at q={q}: eigenvalues {w}"
        np.linalg.cholesky(M)  # raises LinAlgError if not positive definite
        worst_asym, min_eig = max(worst_asym, asym), min(min_eig, w[0])
    print(f"asym {worst_asym:.3g} min eig {min_eig:.4g}")
    assert min_eig > 0


def test_mass_matrix_entries_from_parameters(model, make_q, rng):
    """Entries of M that follow from the parameters alone (each coordinate's own inertia)."""
    c = model.crane
    mp, L = c.payload.mass, c.payload.cable_length
    for _ in range(30):
        q = make_q(rng)
        M = model.mass_matrix(q)
        # d4 moves the extension and the payload rigidly along the outer boom
        assert M[3, 3] == pytest.approx(c.extension.mass + mp, rel=1e-12)
        # d6 / d8 move only the rod of their cylinder along the cylinder axis
        assert M[5, 5] == pytest.approx(c.inner_cylinder.rod_mass, rel=1e-12)
        assert M[7, 7] == pytest.approx(c.outer_cylinder.rod_mass, rel=1e-12)
        # spherical pendulum: |d hang/d phi1| = 1, |d hang/d phi2| = cos(phi1), orthogonal
        assert M[8, 8] == pytest.approx(mp * L**2, rel=1e-12)
        assert M[9, 9] == pytest.approx(mp * L**2 * math.cos(q[8]) ** 2, rel=1e-12)
        assert abs(M[8, 9]) < 1e-9 * M[8, 8]
        # slew inertia: column + m rho^2 + I cos^2(alpha) per slender body + payload m rho^2
        Jz = c.column.slew_inertia
        for m, com, ang, inertia in planar_bodies(model, q):
            Jz += m * com[0] ** 2 + inertia * math.cos(ang) ** 2
        pay = payload_in_slewing_frame(model, q)
        Jz += mp * (pay[0] ** 2 + pay[1] ** 2)
        assert M[0, 0] == pytest.approx(Jz, rel=1e-12)


def test_potential_energy_from_parameters(model, make_q, rng):
    c = model.crane
    g = c.gravity
    for _ in range(30):
        q = make_q(rng)
        V = c.column.mass * g * c.column.com_height
        V += sum(m * g * com[1] for m, com, _, _ in planar_bodies(model, q))
        V += c.payload.mass * g * payload_in_slewing_frame(model, q)[2]
        qd = rng.normal(size=NQ)
        assert model.energy(q, qd)[1] == pytest.approx(V, rel=1e-12)
        assert model.energy(q, np.zeros(NQ))[0] == 0.0


# -- 2. M and F against the energies -----------------------------------------------------------
def test_kinetic_energy_is_half_qd_M_qd(model, make_q, rng):
    for _ in range(50):
        q = make_q(rng)
        qd = rng.normal(scale=0.5, size=NQ)
        T, _ = model.energy(q, qd)
        assert T == pytest.approx(0.5 * qd @ model.mass_matrix(q) @ qd, rel=1e-10)
        assert T > 0


def test_bias_forces_are_lagrange_expression_by_fd(model, make_q, rng):
    """F = dT/dq - (d(M q')/dq) q' - dV/dq, all three by central FD of energy and mass_matrix."""
    h = 1e-6
    worst = {"F": 0.0, "velocity part": 0.0, "gravity part": 0.0}
    for _ in range(20):
        q = make_q(rng)
        qd = rng.normal(scale=0.5, size=NQ)
        dT = fd_jacobian(lambda qq, qd=qd: model.energy(qq, qd)[0], q, h)
        dV = fd_jacobian(lambda qq, qd=qd: model.energy(qq, qd)[1], q, h)
        dMqd = fd_jacobian(lambda qq, qd=qd: model.mass_matrix(qq) @ qd, q, h)  # (10, 10)
        F = model.bias_forces(q, qd)
        F0 = model.bias_forces(q, np.zeros(NQ))
        errs = {
            "F": np.linalg.norm(F - (dT - dMqd @ qd - dV)) / np.linalg.norm(F),
            # gravity dominates F: check the Coriolis / centrifugal part on its own scale
            "velocity part": np.linalg.norm((F - F0) - (dT - dMqd @ qd))
            / np.linalg.norm(F - F0),
            "gravity part": np.linalg.norm(F0 + dV) / np.linalg.norm(dV),
        }
        for k, e in errs.items():
            assert e < 1e-5, f"{k}: relative error {e:.3g} at q={q}, qd={qd}"
            worst[k] = max(worst[k], e)
        # the velocity part is a quadratic form in q'
        F3 = model.bias_forces(q, 3 * qd)
        np.testing.assert_allclose(F3 - F0, 9 * (F - F0), rtol=1e-9,
                                   atol=1e-9 * np.linalg.norm(F - F0))
    print(worst)


def test_gravity_does_no_work_along_slew_and_sway_at_rest(model, make_q, rng):
    for _ in range(20):
        q = make_q(rng)
        q[8:] = 0.0
        F0 = model.bias_forces(q, np.zeros(NQ))
        scale = np.linalg.norm(F0)
        assert abs(F0[0]) < 1e-12 * scale  # slew: V does not depend on theta1
        assert np.all(np.abs(F0[8:]) < 1e-12 * scale)  # payload hangs straight down
        # horizontal-extension work: dV/dd4 = (m_ext + m_payload) g sin(outer boom angle)
        c = model.crane
        dVdd4 = (c.extension.mass + c.payload.mass) * c.gravity * math.sin(q[1] + q[2])
        assert -F0[3] == pytest.approx(dVdd4, rel=1e-10, abs=1e-10 * scale)


# -- 3. constraint Jacobian and gamma ------------------------------------------------------------
def test_constraint_jacobian_and_gamma_by_fd(model, make_q, rng):
    worst_G, worst_g1, worst_g2 = 0.0, 0.0, 0.0
    for _ in range(30):
        q = make_q(rng)
        q += rng.normal(scale=0.01, size=NQ)  # off the constraint manifold too
        qd = rng.normal(scale=0.5, size=NQ)
        G = model.constraint_jacobian(q)
        G_fd = fd_jacobian(model.constraints, q, 1e-6)
        e = np.abs(G - G_fd).max() / np.abs(G).max()
        assert e < 1e-8
        worst_G = max(worst_G, e)
        gamma = model.constraint_gamma(q, qd)
        # (d/dt Phi_q) q' along the motion q + s q'
        h = 1e-6
        g1 = (model.constraint_jacobian(q + h * qd) - model.constraint_jacobian(q - h * qd)) \
            / (2 * h) @ qd
        # ... equivalently the second derivative of Phi along that straight line
        h2 = 1e-4
        g2 = (model.constraints(q + h2 * qd) - 2 * model.constraints(q)
              + model.constraints(q - h2 * qd)) / h2**2
        scale = np.linalg.norm(gamma)
        e1 = np.linalg.norm(gamma - g1) / scale
        e2 = np.linalg.norm(gamma - g2) / scale
        assert e1 < 1e-7
        assert e2 < 1e-5
        worst_g1, worst_g2 = max(worst_g1, e1), max(worst_g2, e2)
    print("G gamma", worst_G, worst_g1, worst_g2)


# -- 4. consistent states --------------------------------------------------------------------
def test_joint_and_rest_states_satisfy_constraints(model, rng, make_payload_position):
    for _ in range(100):
        th1 = rng.uniform(-np.pi, np.pi)
        th2 = rng.uniform(-0.2, 1.2)
        th3 = rng.uniform(-2.0, 0.2)
        d4 = rng.uniform(0.0, 5.0)
        x = model.joint_state(th1, th2, th3, d4, check=False)
        assert x.shape == (20,)
        assert np.all(x[10:] == 0)
        assert np.linalg.norm(model.constraints(x[:10])) < 1e-12
    states = reachable_rest_states(model, rng, make_payload_position, 50, 200)
    assert len(states) == 50
    for _, x in states:
        assert np.linalg.norm(model.constraints(x[:10])) < 1e-12
    x = model.rest_state(P_START)
    assert np.linalg.norm(model.constraints(x[:10])) < 1e-12


# -- 5. energy balance -------------------------------------------------------------------------
def _energy_run(model, x0, u, dt, n):
    X = rk4(lambda x: model.xdot(x, u), x0, dt, n)
    E = np.array([sum(model.energy(x[:10], x[10:])) for x in X])
    T = np.array([model.energy(x[:10], x[10:])[0] for x in X])
    return X, E, T


def test_energy_conserved_without_controls(model, rng):
    x0 = model.rest_state(P_START)
    q0 = x0[:10]
    x0[10:] = consistent_velocity(model, q0, rng, speed=0.5)
    assert np.linalg.norm(model.constraint_jacobian(q0) @ x0[10:]) < 1e-12
    X, E, T = _energy_run(model, x0, np.zeros(4), 1e-3, 500)
    drift = np.abs(E - E[0]).max() / T.max()
    print(f"u=0: energy drift {drift:.3g} of max T {T.max():.4g} J, "
          f"max |Phi| {max(np.linalg.norm(model.constraints(x[:10])) for x in X):.3g}")
    assert drift < 1e-6


def test_energy_change_equals_work_of_constant_controls(model, rng):
    x0 = model.rest_state(P_START)
    q0 = x0[:10]
    x0[10:] = consistent_velocity(model, q0, rng, speed=0.3)
    u = model.holding_controls(x0) * np.array([1, 1, 1.1, 0.95]) + np.array([2e4, 5e3, 0, 0])
    dt, n = 1e-3, 500
    X, E, T = _energy_run(model, x0, u, dt, n)
    P = (model.B @ u) @ X[:, 10:].T  # power of the generalized forces B u
    W = np.concatenate([[0.0], np.cumsum(dt / 2 * (P[1:] + P[:-1]))])
    dE = E - E[0]
    err = np.abs(dE - W).max() / np.abs(W).max()
    Wx = (model.B @ u) @ (X[:, :10] - X[0, :10]).T
    print("exact work err", np.abs(dE - Wx).max() / np.abs(W).max())
    print(f"u const: |dE - W| {err:.3g} of max |W| {np.abs(W).max():.4g} J")
    assert err < 1e-4
