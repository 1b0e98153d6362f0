"""The crane's equations of motion, derived symbolically with CasADi.

Coordinates (paper Sec. 2), q in R^10::

    q = (theta1, theta2, theta3, d4, theta5, d6, theta7, d8, phi1, phi2)

theta1 slews the column about the vertical axis; every other body moves in the slewing boom
plane with coordinates (r, z): r radial, z up. theta2 is the inner boom's angle above the
horizontal, theta3 the outer boom's angle relative to the inner boom, d4 the extension. The inner
cylinder is pinned to the column at P and points at the absolute in-plane angle theta5; its rod
slides out by d6. The outer cylinder is pinned to the inner boom at E and points at
theta2 + theta7 (theta7 is relative to the inner boom); its rod slides out by d8. The payload
hangs from the boom tip on a rigid massless cable; phi1 is its sway out of the boom plane
(tangential), phi2 its sway in the boom plane (radial), both in the slewing frame.

The 4 loop-closure constraints Phi(q) = 0 say that each rod's end is at its pin on the boom.

Lagrange's equations with multipliers give (paper eq. 2)::

    M(q) q'' + Phi_q(q)^T lambda = F(q, q') + B u

with M = d2T/dq'2 and F = dT/dq - (d/dq dT/dq') q' - dV/dq. The Baumgarte-stabilized index-1
system (eq. 6) is solved by a Schur complement on Cholesky factors of M (no inverses); the
derivatives of q'' are obtained by implicit differentiation of the KKT residual with the same
factors, which keeps the generated code small.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from kbplan.crane.params import PARAM_INDEX

NQ = 10
NX = 20
NU = 4
NC = 4
Q_NAMES = ("theta1", "theta2", "theta3", "d4", "theta5", "d6", "theta7", "d8", "phi1", "phi2")
X_NAMES = Q_NAMES + tuple(f"{n}_dot" for n in Q_NAMES)
Q_UNITS = ("rad", "rad", "rad", "m", "rad", "m", "rad", "m", "rad", "rad")
X_UNITS = Q_UNITS + tuple(f"{u}/s" for u in Q_UNITS)
U_NAMES = ("slew_torque", "extension_force", "inner_cylinder_force", "outer_cylinder_force")
U_UNITS = ("N m", "N", "N", "N")
#: the state's parts: x = (q, q')
Q_PART = slice(0, NQ)
QD_PART = slice(NQ, NX)
#: the sway angles (phi1, phi2) in q, and their rates in x
SWAY = (Q_NAMES.index("phi1"), Q_NAMES.index("phi2"))
SWAY_ANGLES = slice(SWAY[0], SWAY[1] + 1)
SWAY_RATES = slice(NQ + SWAY[0], NQ + SWAY[1] + 1)
#: the coordinate each control acts on (B is a selection matrix)
U_COORD = (0, 3, 5, 7)
NP = len(PARAM_INDEX)
#: the 3D points of ``Kinematics.points``, in this order (for drawing the crane)
POINT_NAMES = (
    "base", "pivot", "knuckle", "ext_base", "tip", "payload",
    "inner_cyl_base", "inner_cyl_end", "outer_cyl_base", "outer_cyl_end",
)


def _rot(a: ca.SX) -> ca.SX:
    return ca.vertcat(ca.horzcat(ca.cos(a), -ca.sin(a)), ca.horzcat(ca.sin(a), ca.cos(a)))


def _dir(a: ca.SX) -> ca.SX:
    return ca.vertcat(ca.cos(a), ca.sin(a))


@dataclass
class Kinematics:
    """Planar points and body placements as SX expressions of q and p."""

    A: ca.SX
    knuckle: ca.SX
    tip2d: ca.SX
    tip: ca.SX
    payload: ca.SX
    bodies: list[tuple[str, ca.SX, ca.SX, ca.SX, ca.SX]]  # name, mass, com (world), angle, inertia
    phi: ca.SX
    points: dict[str, ca.SX]  # 3D points for drawing the crane


def kinematics(q: ca.SX, p: ca.SX) -> Kinematics:
    P = lambda name: p[PARAM_INDEX[name]]  # noqa: E731
    v2 = lambda name: ca.vertcat(P(name + "#0"), P(name + "#1"))  # noqa: E731
    th1, th2, th3, d4, th5, d6, th7, d8, ph1, ph2 = (q[i] for i in range(NQ))
    e_r = ca.vertcat(ca.cos(th1), ca.sin(th1), 0)
    e_t = ca.vertcat(-ca.sin(th1), ca.cos(th1), 0)
    e_z = ca.vertcat(0, 0, 1)

    def w(pt: ca.SX) -> ca.SX:  # planar (r, z) -> world
        return pt[0] * e_r + pt[1] * e_z

    A = v2("column.pivot")
    L2 = P("inner_boom.length")
    L3 = P("outer_boom.length")
    a3 = th2 + th3
    K = A + L2 * _dir(th2)
    tip2d = K + (L3 + d4) * _dir(a3)
    tip = w(tip2d)
    Lc = P("payload.cable_length")
    hang = ca.cos(ph1) * ca.sin(ph2) * e_r - ca.sin(ph1) * e_t - ca.cos(ph1) * ca.cos(ph2) * e_z
    payload = tip + Lc * hang

    # inner cylinder: barrel on the column at P, rod to the inner boom
    ic = "inner_cylinder."
    Pp = v2(ic + "base_pin")
    rod_end_i = Pp + (P(ic + "length_closed") + d6) * _dir(th5)
    pin_i = A + _rot(th2) @ v2(ic + "rod_pin")
    # outer cylinder: barrel on the inner boom at E, rod to the outer boom
    oc = "outer_cylinder."
    a7 = th2 + th7
    E = A + _rot(th2) @ v2(oc + "base_pin")
    rod_end_o = E + (P(oc + "length_closed") + d8) * _dir(a7)
    pin_o = K + _rot(a3) @ v2(oc + "rod_pin")
    phi = ca.vertcat(rod_end_i - pin_i, rod_end_o - pin_o)

    Lext = P("extension.length")
    bodies = [
        ("inner_boom", P("inner_boom.mass"), w(A + _rot(th2) @ v2("inner_boom.com")), th2,
         P("inner_boom.inertia")),
        ("outer_boom", P("outer_boom.mass"), w(K + _rot(a3) @ v2("outer_boom.com")), a3,
         P("outer_boom.inertia")),
        ("extension", P("extension.mass"), w(K + (L3 + d4 - Lext / 2) * _dir(a3)), a3,
         P("extension.inertia")),
        ("inner_barrel", P(ic + "barrel_mass"), w(Pp + P(ic + "barrel_com") * _dir(th5)), th5,
         P(ic + "barrel_inertia")),
        ("inner_rod", P(ic + "rod_mass"), w(Pp + (P(ic + "rod_com") + d6) * _dir(th5)), th5,
         P(ic + "rod_inertia")),
        ("outer_barrel", P(oc + "barrel_mass"), w(E + P(oc + "barrel_com") * _dir(a7)), a7,
         P(oc + "barrel_inertia")),
        ("outer_rod", P(oc + "rod_mass"), w(E + (P(oc + "rod_com") + d8) * _dir(a7)), a7,
         P(oc + "rod_inertia")),
    ]
    points = dict(zip(POINT_NAMES, (
        ca.vertcat(0, 0, 0), w(A), w(K), w(K + L3 * _dir(a3)), tip, payload,
        w(Pp), w(rod_end_i), w(E), w(rod_end_o)), strict=True))
    return Kinematics(A, K, tip2d, tip, payload, bodies, phi, points)


def energies(q: ca.SX, qd: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Kinetic and potential energy, J.

    Boom-plane bodies are slender: inertia ``I`` about every axis normal to their length, none
    about it. Their angular velocity is theta1' e_z + alpha' n (n normal to the boom plane), so
    the rotational energy is I/2 (theta1'^2 cos^2 alpha + alpha'^2).
    """
    kin = kinematics(q, p)
    g = p[PARAM_INDEX["gravity"]]
    th1d = qd[0]
    T = 0.5 * p[PARAM_INDEX["column.slew_inertia"]] * th1d**2
    V = p[PARAM_INDEX["column.mass"]] * g * p[PARAM_INDEX["column.com_height"]]
    for _, m, com, ang, inertia in kin.bodies:
        v = ca.jtimes(com, q, qd)
        angd = ca.jtimes(ang, q, qd)
        T += 0.5 * m * ca.dot(v, v) + 0.5 * inertia * (th1d**2 * ca.cos(ang) ** 2 + angd**2)
        V += m * g * com[2]
    mp = p[PARAM_INDEX["payload.mass"]]
    vp = ca.jtimes(kin.payload, q, qd)
    T += 0.5 * mp * ca.dot(vp, vp)
    V += mp * g * kin.payload[2]
    return T, V


def selection_B() -> ca.DM:
    B = ca.DM.zeros(NQ, NU)
    for j, i in enumerate(U_COORD):
        B[i, j] = 1.0
    return B


def _chol_lower(M: ca.SX) -> ca.SX:
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s = s - L[j][k] ** 2
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i + 1):
            out[i, j] = L[i][j]
    return out


def _fwd(L: ca.SX, b: ca.SX) -> ca.SX:
    """Solve L y = b (L lower triangular, b n x m)."""
    n = L.shape[0]
    rows = []
    for i in range(n):
        r = b[i, :]
        for k in range(i):
            r = r - L[i, k] * rows[k]
        rows.append(r / L[i, i])
    return ca.vertcat(*rows)


def _bwd(L: ca.SX, b: ca.SX) -> ca.SX:
    """Solve L^T y = b (L lower triangular)."""
    n = L.shape[0]
    rows: list = [None] * n
    for i in reversed(range(n)):
        r = b[i, :]
        for k in range(i + 1, n):
            r = r - L[k, i] * rows[k]
        rows[i] = r / L[i, i]
    return ca.vertcat(*rows)


class KKTSolver:
    """Solves [[M, G^T], [G, 0]] [a; l] = [r1; r2] by a Schur complement on Cholesky factors."""

    def __init__(self, M: ca.SX, G: ca.SX) -> None:
        self.L = _chol_lower(M)
        self.Y = _fwd(self.L, G.T)  # L^-1 G^T, 10 x 4
        self.Ls = _chol_lower(self.Y.T @ self.Y)  # chol(G M^-1 G^T)

    def solve(self, r1: ca.SX, r2: ca.SX) -> tuple[ca.SX, ca.SX]:
        a = _fwd(self.L, r1)
        lam = _bwd(self.Ls, _fwd(self.Ls, self.Y.T @ a - r2))
        acc = _bwd(self.L, a - self.Y @ lam)
        return acc, lam


@dataclass
class Dynamics:
    """SX expressions of the model for symbols q, qd, u, p, xi (xi1, xi2)."""

    q: ca.SX
    qd: ca.SX
    u: ca.SX
    p: ca.SX
    xi: ca.SX
    M: ca.SX
    F: ca.SX
    phi: ca.SX
    phi_q: ca.SX
    gamma: ca.SX  # (d/dt Phi_q) q'
    qdd: ca.SX
    lam: ca.SX
    dqdd_dx: ca.SX  # 10 x 20
    dqdd_du: ca.SX  # 10 x 4
    T: ca.SX
    V: ca.SX
    kin: Kinematics


def build_dynamics() -> Dynamics:
    """Derive M, F, Phi, the Baumgarte accelerations and their derivatives (all SX)."""
    q = ca.SX.sym("q", NQ)
    qd = ca.SX.sym("qd", NQ)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    xi = ca.SX.sym("xi", 2)
    T, V = energies(q, qd, p)
    dT_dqd = ca.gradient(T, qd)
    M = ca.jacobian(dT_dqd, qd)
    M = 0.5 * (M + M.T)
    F = ca.gradient(T, q) - ca.jacobian(dT_dqd, q) @ qd - ca.gradient(V, q)
    kin = kinematics(q, p)
    phi = kin.phi
    G = ca.jacobian(phi, q)
    gamma = ca.jtimes(G @ qd, q, qd)
    B = selection_B()

    def residual_rhs(qq: ca.SX, qqd: ca.SX, uu: ca.SX) -> tuple[ca.SX, ca.SX]:
        r1 = F + B @ uu
        r2 = -gamma - 2 * xi[0] * (G @ qqd) - xi[1] * phi
        return r1, r2

    r1, r2 = residual_rhs(q, qd, u)
    kkt = KKTSolver(M, G)
    qdd, lam = kkt.solve(r1, r2)

    # implicit differentiation: res(z, w) = K(q) z - r(w) = 0  =>  dz/dw = -K^-1 dres/dw
    zq = ca.SX.sym("zq", NQ)
    zl = ca.SX.sym("zl", NC)
    res = ca.vertcat(M @ zq + G.T @ zl - r1, G @ zq - r2)
    w = ca.vertcat(q, qd, u)
    dres = ca.jacobian(res, w)
    dres = ca.substitute(dres, ca.vertcat(zq, zl), ca.vertcat(qdd, lam))
    dacc, _ = kkt.solve(-dres[:NQ, :], -dres[NQ:, :])
    return Dynamics(q, qd, u, p, xi, M, F, phi, G, gamma, qdd, lam,
                    dacc[:, : 2 * NQ], dacc[:, 2 * NQ:], T, V, kin)


#: the independent coordinates q_r = q[Q_INDEPENDENT] = (theta1, theta2, theta3, d4, phi1,
#: phi2): the other four (theta5, d6, theta7, d8) follow from them by the loop closures
Q_INDEPENDENT = (0, 1, 2, 3, 8, 9)
NQR = len(Q_INDEPENDENT)
#: where the reduced state x_r = (q_r, q_r') sits in the full state x = (q, q')
X_INDEPENDENT = Q_INDEPENDENT + tuple(NQ + i for i in Q_INDEPENDENT)


def closed_loop_coordinates(qr: ca.SX, p: ca.SX) -> ca.SX:
    """q (10) of the independent coordinates q_r (6) in closed form: each cylinder points
    from its base pin at the rod's pin on the boom, and its extension is the distance less the
    closed length (Phi(q) = 0 exactly; the same geometry as ``kinematics``)."""
    P = lambda name: p[PARAM_INDEX[name]]  # noqa: E731
    v2 = lambda name: ca.vertcat(P(name + "#0"), P(name + "#1"))  # noqa: E731
    th1, th2, th3, d4, ph1, ph2 = (qr[i] for i in range(NQR))
    A = v2("column.pivot")
    ic, oc = "inner_cylinder.", "outer_cylinder."
    vi = A + _rot(th2) @ v2(ic + "rod_pin") - v2(ic + "base_pin")
    th5 = ca.atan2(vi[1], vi[0])
    d6 = ca.norm_2(vi) - P(ic + "length_closed")
    K = A + P("inner_boom.length") * _dir(th2)
    E = A + _rot(th2) @ v2(oc + "base_pin")
    vo = K + _rot(th2 + th3) @ v2(oc + "rod_pin") - E
    th7 = ca.atan2(vo[1], vo[0]) - th2
    d8 = ca.norm_2(vo) - P(oc + "length_closed")
    return ca.vertcat(th1, th2, th3, d4, th5, d6, th7, d8, ph1, ph2)


@dataclass
class ReducedDynamics:
    """The exact constrained dynamics in the independent coordinates (no Baumgarte term, no
    drift): with J = dq/dq_r, q' = J q_r', M_r = J^T M J and
    M_r q_r'' = J^T (F + B u - M J' q_r'), solved on Cholesky factors of M_r; the derivatives
    of q_r'' by implicit differentiation of that residual with the same factors."""

    qr: ca.SX
    qdr: ca.SX
    u: ca.SX
    p: ca.SX
    q: ca.SX  # q(q_r), 10
    qd: ca.SX  # q'(q_r, q_r') = J q_r', 10
    qddr: ca.SX  # 6
    dqddr_dx: ca.SX  # 6 x 12, x_r = (q_r, q_r')
    dqddr_du: ca.SX  # 6 x 4


def build_reduced_dynamics(d: Dynamics) -> ReducedDynamics:
    """The reduced dynamics of ``d``'s crane (its M and F evaluated on q(q_r))."""
    qr, qdr = ca.SX.sym("qr", NQR), ca.SX.sym("qdr", NQR)
    u, p = ca.SX.sym("u", NU), ca.SX.sym("p", NP)
    q = closed_loop_coordinates(qr, p)
    J = ca.jacobian(q, qr)
    qd = J @ qdr
    jdot_qd = ca.jtimes(qd, qr, qdr)  # J' q_r'
    M = ca.Function("M", [d.q, d.p], [d.M])(q, p)
    F = ca.Function("F", [d.q, d.qd, d.p], [d.F])(q, qd, p)
    Mr = J.T @ M @ J
    rhs = J.T @ (F + selection_B() @ u - M @ jdot_qd)
    L = _chol_lower(Mr)
    qddr = _bwd(L, _fwd(L, rhs))
    z = ca.SX.sym("z", NQR)
    w = ca.vertcat(qr, qdr, u)
    dres = ca.substitute(ca.jacobian(Mr @ z - rhs, w), z, qddr)
    dacc = _bwd(L, _fwd(L, -dres))
    return ReducedDynamics(qr, qdr, u, p, q, qd, qddr, dacc[:, :2 * NQR], dacc[:, 2 * NQR:])
