"""The crane model as numpy-in, numpy-out functions (paper Sec. 2 and 3.1).

``CraneModel`` wraps the symbolic derivation of :mod:`kbplan.crane.symbolic`: the mass matrix, bias
forces, constraints, the Baumgarte ODE, a discrete step and its Jacobians (compiled C, cached),
forward and inverse kinematics, energies and the static holding controls.

State x = (q, q') in R^20, control u in R^4 in physical units (N m, N, N, N).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from functools import cache

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once, mapped
from kbplan.crane import symbolic as sym
from kbplan.crane.params import CraneParams, JointLimits, default_crane
from kbplan.errors import UnreachableError

INTEGRATORS = ("euler", "rk4")
#: the planner's coordinates: full (q, q') with the Baumgarte ODE, or reduced (q_r, q_r'),
#: the independent coordinates with the exact constrained dynamics (``sym.ReducedDynamics``)
COORDINATES = ("full", "reduced")


@cache
def _dynamics() -> sym.Dynamics:
    return sym.build_dynamics()


def dynamics() -> sym.Dynamics:
    """The crane's symbolic dynamics (built once per process)."""
    return _dynamics()


def basic_functions() -> dict[str, ca.Function]:
    """The crane's compiled-once basic functions (points, constraint residual, ...) by
    name."""
    return _basic_functions()


@cache
def _basic_functions() -> dict[str, ca.Function]:
    d = _dynamics()
    q, qd, u, p, xi = d.q, d.qd, d.u, d.p, d.xi
    x = ca.vertcat(q, qd)
    pts = d.kin.points
    return {
        "M": ca.Function("M", [q, p], [d.M]),
        "F": ca.Function("F", [q, qd, p], [d.F]),
        "phi": ca.Function("phi", [q, p], [d.phi]),
        "phi_q": ca.Function("phi_q", [q, p], [d.phi_q]),
        "gamma": ca.Function("gamma", [q, qd, p], [d.gamma]),
        "energy": ca.Function("energy", [q, qd, p], [d.T, d.V]),
        "payload": ca.Function("payload", [q, p], [d.kin.payload]),
        "tip": ca.Function("tip", [q, p], [d.kin.tip]),
        "points": ca.Function("points", [q, p], [ca.horzcat(*pts.values()).T]),
        "xdot_lam": ca.Function("xdot_lam", [x, u, p, xi], [ca.vertcat(qd, d.qdd), d.lam]),
    }


POINT_NAMES = sym.POINT_NAMES


@cache
def _ode_with_jacobians() -> ca.Function:
    """ode(x, u, p, xi) -> (x', dx'/dx, dx'/du), SX."""
    d = _dynamics()
    x = ca.vertcat(d.q, d.qd)
    zeros, eye = ca.SX.zeros(sym.NQ, sym.NQ), ca.SX.eye(sym.NQ)
    f_expr = ca.vertcat(d.qd, d.qdd)
    fx_expr = ca.vertcat(ca.horzcat(zeros, eye), d.dqdd_dx)
    fu_expr = ca.vertcat(ca.SX.zeros(sym.NQ, sym.NU), d.dqdd_du)
    return ca.Function("ode", [x, d.u, d.p, d.xi], [f_expr, fx_expr, fu_expr])


@cache
def _reduced_dynamics() -> sym.ReducedDynamics:
    return sym.build_reduced_dynamics(_dynamics())


@cache
def _reduced_ode_with_jacobians() -> ca.Function:
    """ode(x_r, u, p, xi) -> (x_r', dx_r'/dx_r, dx_r'/du), SX; x_r = (q_r, q_r') (12). xi
    (the Baumgarte gains) is an input for the same signature as the full ODE, unused: the
    reduced dynamics keep the loops closed exactly."""
    r = _reduced_dynamics()
    n = sym.NQR
    x = ca.vertcat(r.qr, r.qdr)
    xi = ca.SX.sym("xi", 2)
    f = ca.vertcat(r.qdr, r.qddr)
    fx = ca.vertcat(ca.horzcat(ca.SX.zeros(n, n), ca.SX.eye(n)), r.dqddr_dx)
    fu = ca.vertcat(ca.SX.zeros(n, sym.NU), r.dqddr_du)
    return ca.Function("ode_r", [x, r.u, r.p, xi], [f, fx, fu])


@cache
def reduced_full_state() -> ca.Function:
    """full(x_r, p) -> x (20): the full state (q, q') of a reduced one (q_r, q_r'), on the
    constraint manifold (Phi = 0, Phi_q q' = 0), SX."""
    r = _reduced_dynamics()
    return ca.Function("full_state", [ca.vertcat(r.qr, r.qdr), r.p],
                       [ca.vertcat(r.q, r.qd)], ["xr", "p"], ["x"])


def state_size(coordinates: str) -> int:
    """The size of the crane state in ``coordinates``: 20 (full) or 12 (reduced)."""
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates {coordinates!r}: allowed {COORDINATES}")
    return sym.NX if coordinates == "full" else 2 * sym.NQR


def reduced_state(X: np.ndarray) -> np.ndarray:
    """The reduced states (q_r, q_r') of full ones X (..., 20): a selection."""
    return np.asarray(X, dtype=float)[..., list(sym.X_INDEPENDENT)]


def _integrate_interval(integrator: str, substeps: int, x: ca.SX, u_at: Callable,
                        du_at: Callable, nw: int, dx_dw: ca.SX, p: ca.SX, xi: ca.SX,
                        dt: ca.SX, ode: ca.Function | None = None) -> tuple[ca.SX, ca.SX]:
    """x after one interval of ``substeps`` steps of the integrator, and its Jacobian with
    respect to the decision vector w (size ``nw``). ``u_at(s)`` is the control at the
    fraction s of the interval (0..1), ``du_at(s)`` its Jacobian (4, nw); ``dx_dw`` is dx/dw
    at the start. The Jacobians are chained from the ODE's (implicit-differentiation) ones;
    ``ode`` (default the full Baumgarte ODE) has the signature of ``_ode_with_jacobians``."""
    ode = ode if ode is not None else _ode_with_jacobians()
    h = dt / substeps
    S = dx_dw
    for i in range(substeps):
        s0 = ca.DM(i / substeps)
        if integrator == "euler":
            k, kx, ku = ode(x, u_at(s0), p, xi)
            S = S + h * (kx @ S + ku @ du_at(s0))
            x = x + h * k
            continue
        sm, s1 = ca.DM((i + 0.5) / substeps), ca.DM((i + 1.0) / substeps)
        ks, dks = [], []
        xa, Sa = x, S
        for j, (frac, sc) in enumerate(((s0, 0.0), (sm, 0.5), (sm, 0.5), (s1, 1.0))):
            if j:
                xa, Sa = x + sc * h * ks[-1], S + sc * h * dks[-1]
            k, kx, ku = ode(xa, u_at(frac), p, xi)
            ks.append(k)
            dks.append(kx @ Sa + ku @ du_at(frac))
        x = x + h / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        S = S + h / 6 * (dks[0] + 2 * dks[1] + 2 * dks[2] + dks[3])
    return x, S


@cache
def step_functions(integrator: str, substeps: int = 1,
                   coordinates: str = "full") -> tuple[ca.Function, ca.Function]:
    """SX functions ``step(x, u, p, c)`` and ``step_jac(x, u, p, c) -> (x+, A, B)``: one
    planning interval with u held (zoh), in ``substeps`` steps of the integrator; x the full
    state (20) or with ``coordinates="reduced"`` the reduced one (12).

    ``c = (dt, xi1, xi2)``. The Jacobians of RK4 are chained from the ODE's Jacobians.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator {integrator!r}: allowed {INTEGRATORS}")
    if substeps != 1 or coordinates != "full":
        return _substep_functions(integrator, substeps, coordinates)
    c = ca.SX.sym("c", 3)
    dt = c[0]
    ode = _ode_with_jacobians()
    xs, us, ps = ca.SX.sym("x", sym.NX), ca.SX.sym("u", sym.NU), ca.SX.sym("p", sym.NP)
    xi = c[1:]
    I20 = ca.SX.eye(sym.NX)
    if integrator == "euler":
        k, kx, ku = ode(xs, us, ps, xi)
        xn, A, B = xs + dt * k, I20 + dt * kx, dt * ku
    else:
        k1, J1, U1 = ode(xs, us, ps, xi)
        k2, J2, U2 = ode(xs + dt / 2 * k1, us, ps, xi)
        k3, J3, U3 = ode(xs + dt / 2 * k2, us, ps, xi)
        k4, J4, U4 = ode(xs + dt * k3, us, ps, xi)
        d1x, d1u = J1, U1
        d2x, d2u = J2 @ (I20 + dt / 2 * d1x), J2 @ (dt / 2 * d1u) + U2
        d3x, d3u = J3 @ (I20 + dt / 2 * d2x), J3 @ (dt / 2 * d2u) + U3
        d4x, d4u = J4 @ (I20 + dt * d3x), J4 @ (dt * d3u) + U4
        xn = xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        A = I20 + dt / 6 * (d1x + 2 * d2x + 2 * d3x + d4x)
        B = dt / 6 * (d1u + 2 * d2u + 2 * d3u + d4u)
    step = ca.Function("step", [xs, us, ps, c], [xn], ["x", "u", "p", "c"], ["xnext"])
    step_jac = ca.Function("step_jac", [xs, us, ps, c], [xn, A, B],
                           ["x", "u", "p", "c"], ["xnext", "A", "B"])
    return step, step_jac


def _ode(coordinates: str) -> ca.Function:
    state_size(coordinates)  # checks the name
    return _ode_with_jacobians() if coordinates == "full" else _reduced_ode_with_jacobians()


def _substep_functions(integrator: str, substeps: int,
                       coordinates: str = "full") -> tuple[ca.Function, ca.Function]:
    nx = state_size(coordinates)
    xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", sym.NU), ca.SX.sym("p", sym.NP)
    c = ca.SX.sym("c", 3)
    nw = nx + sym.NU
    dx_dw = ca.horzcat(ca.SX.eye(nx), ca.SX.zeros(nx, sym.NU))
    du = ca.horzcat(ca.SX.zeros(sym.NU, nx), ca.SX.eye(sym.NU))
    xn, S = _integrate_interval(integrator, substeps, xs, lambda s: us, lambda s: du, nw,
                                dx_dw, ps, c[1:], c[0], _ode(coordinates))
    A, B = S[:, :nx], S[:, nx:]
    step = ca.Function("step", [xs, us, ps, c], [xn], ["x", "u", "p", "c"], ["xnext"])
    step_jac = ca.Function("step_jac", [xs, us, ps, c], [xn, A, B],
                           ["x", "u", "p", "c"], ["xnext", "A", "B"])
    return step, step_jac


@cache
def foh_step_functions(integrator: str, substeps: int = 1,
                       coordinates: str = "full") -> tuple[ca.Function, ca.Function]:
    """The planning interval with first-order hold, as a step of the augmented state.

    z = (x, u / u_scale) (24; reduced coordinates: x = x_r, 16), decision r (the control
    rates, N/s and N m/s, 4); over the interval u(t) = u_k + t r, so u_{k+1} = u_k + dt r.
    ``step(z, r, p, c) -> z+`` and ``step_jac(z, r, p, c) -> (z+, A, B)``,
    c = (dt, xi1, xi2, u_scale (4)).
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator {integrator!r}: allowed {INTEGRATORS}")
    nx, nu = state_size(coordinates), sym.NU
    nz = nx + nu
    zs, rs, ps = ca.SX.sym("z", nz), ca.SX.sym("r", nu), ca.SX.sym("p", sym.NP)
    c = ca.SX.sym("c", 3 + nu)
    dt, xi, us = c[0], c[1:3], c[3:]
    x, un = zs[:nx], zs[nx:]
    u0 = un * us
    nw = nz + nu
    dx_dw = ca.horzcat(ca.SX.eye(nx), ca.SX.zeros(nx, 2 * nu))
    du0 = ca.horzcat(ca.SX.zeros(nu, nx), ca.diag(us), ca.SX.zeros(nu, nu))
    dr = ca.horzcat(ca.SX.zeros(nu, nz), ca.SX.eye(nu))
    xn, S = _integrate_interval(integrator, substeps, x, lambda s: u0 + (s * dt) * rs,
                                lambda s: du0 + (s * dt) * dr, nw, dx_dw, ps, xi, dt,
                                _ode(coordinates))
    unn = un + dt * rs / us
    zn = ca.vertcat(xn, unn)
    # structural zeros (ca.SX(n, m), not the dense ca.SX.zeros): the backward pass then
    # skips the products with the lower-left block of A
    dun = ca.horzcat(ca.SX(nu, nx), ca.SX.eye(nu), ca.diag(dt / us))
    J = ca.vertcat(S, dun)
    A, B = J[:, :nz], J[:, nz:]
    step = ca.Function("step", [zs, rs, ps, c], [zn], ["x", "u", "p", "c"], ["xnext"])
    step_jac = ca.Function("step_jac", [zs, rs, ps, c], [zn, A, B],
                           ["x", "u", "p", "c"], ["xnext", "A", "B"])
    return step, step_jac


def dynamics_tag(integrator: str, substeps: int, hold: str, coordinates: str = "full") -> str:
    """The planner step's name, e.g. ``rk4_s2_foh_red``: its compiled library's and every
    cache key's that depends on the step."""
    tag = integrator + (f"_s{substeps}" if substeps != 1 else "")
    return tag + ("_foh" if hold == "foh" else "") + ("_red" if coordinates == "reduced" else "")


def compiled_steps(integrator: str, substeps: int = 1, hold: str = "zoh",
                   coordinates: str = "full") -> tuple[ca.Function, ca.Function]:
    """The planner step and its Jacobians, compiled once per process; with
    ``KBPLAN_NO_COMPILE`` set, CasADi's virtual machine (remembered apart from the compiled
    ones, so switching it for a while leaves the compiled functions in place)."""
    return _compiled_steps(integrator, substeps, hold, coordinates,
                           bool(os.environ.get("KBPLAN_NO_COMPILE")))


@cache
def _compiled_steps(integrator: str, substeps: int, hold: str, coordinates: str,
                    uncompiled: bool) -> tuple[ca.Function, ca.Function]:
    fs = foh_step_functions if hold == "foh" else step_functions
    lib = compiled_once("kbplan_dyn_" + dynamics_tag(integrator, substeps, hold, coordinates),
                        (integrator, substeps, hold, coordinates),
                        lambda: list(fs(integrator, substeps, coordinates)))
    return lib["step"], lib["step_jac"]


class CraneModel:
    """The crane of one scenario: parameters, integrator, dt and Baumgarte gains."""

    def __init__(
        self,
        crane: CraneParams | None = None,
        *,
        dt: float = 0.1,
        xi: Sequence[float] = (10.0, 20.0),
        integrator: str = "euler",
        limits: JointLimits | None = None,
        outer_angle: float = 0.0,
        substeps: int = 1,
    ) -> None:
        self.crane = crane or default_crane()
        self.p = self.crane.vector()
        self.dt = float(dt)
        self.xi = np.asarray(xi, dtype=float)
        self.integrator = integrator
        self.substeps = int(substeps)
        self.limits = limits or JointLimits()
        self.outer_angle = float(outer_angle)
        self.c = np.array([self.dt, *self.xi])
        self._f = _basic_functions()
        self.B = np.asarray(sym.selection_B())

    # -- compiled step (compiled on first use, cached per integrator) --------------------------
    @property
    def step_function(self) -> ca.Function:
        """CasADi ``step(x, u, p, c)``, compiled."""
        return compiled_steps(self.integrator, self.substeps)[0]

    @property
    def step_jac_function(self) -> ca.Function:
        """CasADi ``step_jac(x, u, p, c) -> (x+, A, B)``, compiled."""
        return compiled_steps(self.integrator, self.substeps)[1]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One discrete step of the scenario's integrator: x_{k+1}, shape (20,)."""
        return np.asarray(self.step_function(x, u, self.p, self.c)).ravel()

    def step_jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_{k+1}, A = dx+/dx (20, 20), B = dx+/du (20, 4))."""
        xn, A, B = self.step_jac_function(x, u, self.p, self.c)
        return np.asarray(xn).ravel(), np.asarray(A), np.asarray(B)

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (N+1, 20) from x0 under controls U (N, 4), open loop."""
        X = np.empty((len(U) + 1, sym.NX))
        X[0] = x0
        for k, u in enumerate(U):
            X[k + 1] = self.step(X[k], u)
        return X

    # -- continuous model ----------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q), (10, 10), kg and kg m^2."""
        return np.asarray(self._f["M"](q, self.p))

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """F(q, q') of eq. (2): Coriolis, centrifugal and gravity terms, (10,)."""
        return np.asarray(self._f["F"](q, qd, self.p)).ravel()

    def constraints(self, q: np.ndarray) -> np.ndarray:
        """Phi(q), (4,), m."""
        return np.asarray(self._f["phi"](q, self.p)).ravel()

    def constraints_many(self, Q: np.ndarray) -> np.ndarray:
        """Phi of many configurations Q (n, 10) in one call: (n, 4), m."""
        Q = np.asarray(Q, dtype=float)
        return np.asarray(mapped(self._f["phi"], len(Q))(Q.T, self.p)).T

    def constraint_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Phi_q(q), (4, 10)."""
        return np.asarray(self._f["phi_q"](q, self.p))

    def constraint_gamma(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(d/dt Phi_q) q', (4,)."""
        return np.asarray(self._f["gamma"](q, qd, self.p)).ravel()

    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The Baumgarte ODE (eq. 6): (q', q''), (20,)."""
        return np.asarray(self._f["xdot_lam"](x, u, self.p, self.xi)[0]).ravel()

    def multipliers(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """lambda of eq. (6), (4,)."""
        return np.asarray(self._f["xdot_lam"](x, u, self.p, self.xi)[1]).ravel()

    def energy(self, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential), J; potential zero at z = 0."""
        T, V = self._f["energy"](q, qd, self.p)
        return float(T), float(V)

    def payload_position(self, q: np.ndarray) -> np.ndarray:
        """Payload position in the world frame, (3,), m."""
        return np.asarray(self._f["payload"](q, self.p)).ravel()

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self._f["tip"](q, self.p)).ravel()

    def crane_points_many(self, Q: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """The crane points of many configurations Q (n, 10): (n, len(POINT_NAMES), 3); with
        the crane parameter vector ``p`` (default this crane's: a simulated plant's may scale
        the cable)."""
        Q = np.asarray(Q, dtype=float)
        if len(Q) == 0:
            return np.zeros((0, len(POINT_NAMES), 3))
        f = mapped(self._f["points"], len(Q))
        P = np.asarray(f(Q.T, self.p if p is None else p))  # (len(POINT_NAMES), 3 n)
        return P.reshape(len(POINT_NAMES), len(Q), 3).transpose(1, 0, 2)

    def crane_points(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """3D points of the crane for drawing: base, pivot, knuckle, tip, payload, cylinders."""
        P = np.asarray(self._f["points"](q, self.p))
        return dict(zip(POINT_NAMES, P, strict=True))

    # -- inverse kinematics and statics --------------------------------------------------------
    def cylinder_coordinates(self, th2: float, th3: float) -> tuple[float, float, float, float]:
        """(theta5, d6, theta7, d8) that close both hydraulic loops, in closed form."""
        c = self.crane
        A = np.array(c.column.pivot)

        def R(a: float) -> np.ndarray:
            return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

        v = A + R(th2) @ np.array(c.inner_cylinder.rod_pin) - np.array(c.inner_cylinder.base_pin)
        th5 = float(np.arctan2(v[1], v[0]))
        d6 = float(np.hypot(*v) - c.inner_cylinder.length_closed)
        K = A + c.inner_boom.length * np.array([np.cos(th2), np.sin(th2)])
        E = A + R(th2) @ np.array(c.outer_cylinder.base_pin)
        v = K + R(th2 + th3) @ np.array(c.outer_cylinder.rod_pin) - E
        th7 = float(np.arctan2(v[1], v[0]) - th2)
        d8 = float(np.hypot(*v) - c.outer_cylinder.length_closed)
        return th5, d6, th7, d8

    def joint_state(self, th1: float, th2: float, th3: float, d4: float,
                    check: bool = True) -> np.ndarray:
        """Consistent rest state (q, 0) for given boom coordinates, payload hanging."""
        th5, d6, th7, d8 = self.cylinder_coordinates(th2, th3)
        if check:
            problems = []
            for name, val in (("d4", d4), ("d6", d6), ("d8", d8)):
                lo, hi = getattr(self.limits, name)
                if not lo - 1e-9 <= val <= hi + 1e-9:
                    problems.append(f"{name} = {val:.4g} m is outside its bounds [{lo}, {hi}]")
            if problems:
                raise UnreachableError("; ".join(problems))
        x = np.zeros(sym.NX)
        x[:10] = [th1, th2, th3, d4, th5, d6, th7, d8, 0.0, 0.0]
        return x

    def rest_state(self, payload_xyz: Sequence[float],
                   outer_angle: float | None = None) -> np.ndarray:
        """Inverse kinematics: a consistent rest state with the payload at ``payload_xyz``.

        The redundant degree of freedom is fixed by the rule: the outer boom keeps the absolute
        angle ``outer_angle`` (default 0, horizontal), and the inner boom points forward (the
        smaller of the two extensions that reach). Raises UnreachableError saying why.
        ``outer_angle`` (rad) overrides the model's rule for this one pose.
        """
        outer = self.outer_angle if outer_angle is None else float(outer_angle)
        px, py, pz = (float(v) for v in payload_xyz)
        if not all(np.isfinite([px, py, pz])):
            raise UnreachableError(f"the payload position ({px}, {py}, {pz}) is not finite")
        c = self.crane
        radius = float(np.hypot(px, py))
        if radius < 1e-6:
            raise UnreachableError("the payload is on the slewing axis, where the slew angle is "
                                   "undefined")
        th1 = float(np.arctan2(py, px))
        tip = np.array([radius, pz + c.payload.cable_length])
        cvec = tip - np.array(c.column.pivot)
        reach = c.inner_boom.length + c.outer_boom.length + self.limits.d4[1]
        dist = float(np.hypot(cvec[0], cvec[1]))  # hypot: no overflow for huge coordinates
        if not dist <= 100 * reach:  # far beyond: say so before squares overflow
            raise UnreachableError(
                f"({px:g}, {py:g}, {pz:g}) is out of reach: the boom tip would be {dist:.4g} m "
                f"from the inner boom's pivot, and the booms reach at most {reach:g} m")
        e = np.array([np.cos(outer), np.sin(outer)])
        ce = float(cvec @ e)
        disc = ce**2 - float(cvec @ cvec) + c.inner_boom.length**2
        if disc < 0:
            gap = np.sqrt(float(cvec @ cvec) - ce**2) - c.inner_boom.length
            raise UnreachableError(
                f"({px:g}, {py:g}, {pz:g}) is out of reach with the outer boom at "
                f"{np.degrees(outer):g} deg: its line passes {gap:.3g} m beyond "
                "the inner boom's reach")
        s = ce - np.sqrt(disc)
        d4 = s - c.outer_boom.length
        k = cvec - s * e
        th2 = float(np.arctan2(k[1], k[0]))
        th3 = outer - th2
        try:
            return self.joint_state(th1, th2, th3, float(d4))
        except UnreachableError as err:
            raise UnreachableError(
                f"({px:g}, {py:g}, {pz:g}) needs theta2 = {np.degrees(th2):.1f} deg, "
                f"d4 = {d4:.3f} m: {err}") from None

    def holding_controls(self, x: np.ndarray) -> np.ndarray:
        """Static controls that keep a rest state at rest: solves B u - Phi_q^T lambda = -F."""
        q = x[:10]
        F = self.bias_forces(q, np.zeros(10))
        G = self.constraint_jacobian(q)
        A = np.hstack([self.B, -G.T])
        sol, *_ = np.linalg.lstsq(A, -F, rcond=None)
        return sol[: sym.NU]
