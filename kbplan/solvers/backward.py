"""The backward pass of Gauss-Newton DDP (iLQR; paper Sec. 3.3), for k = N-1 .. 0
(no second derivatives of f)::

    Q_x  = l_x  + A^T V'_x            Q_u  = l_u  + B^T V'_x
    Q_xx = l_xx + A^T V'_xx A         Q_uu = l_uu + B^T V'_xx B            Q_ux = l_ux + B^T V'_xx A
    K = -(Q_uu + mu I)^-1 Q_ux        d = -(Q_uu + mu I)^-1 Q_u
    V_x  = Q_x + K^T Q_uu d + K^T Q_u + Q_ux^T d
    V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K        (symmetrized)

``backward_pass`` is the numpy reference; ``backward_step`` the compiled step the solver maps
over the horizon. Arrays: A (N, 20, 20), B (N, 20, 4), K (N, 4, 20), d (N, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once
from kbplan.crane import symbolic as sym
from kbplan.ocp.problem import Problem
from kbplan.solvers.iterate import NotPositiveDefinite


@dataclass
class Derivatives:
    A: np.ndarray
    B: np.ndarray
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray
    lfx: np.ndarray
    lfxx: np.ndarray
    scale: np.ndarray  # B is in physical units; B * scale acts on normalized controls


def stack_blocks(M: ca.DM, rows: int, n: int) -> np.ndarray:
    """Horizontally concatenated (rows x cols*n) -> (n, rows, cols)."""
    a = np.asarray(M.full() if isinstance(M, ca.DM) else M)
    return a.reshape(rows, n, -1).transpose(1, 0, 2)


def backward_pass(D: Derivatives, mu: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Gains K (N, 4, 20), d (N, 4) and the expected-decrease terms (sum d^T Q_u,
    sum d^T Q_uu d / 2). Raises NotPositiveDefinite."""
    N = D.A.shape[0]
    nu = D.B.shape[2]
    K = np.empty((N, nu, D.A.shape[1]))
    d = np.empty((N, nu))
    Vx, Vxx = D.lfx.copy(), D.lfxx.copy()
    dv1 = dv2 = 0.0
    eye = mu * np.eye(nu)
    for k in range(N - 1, -1, -1):
        A, B = D.A[k], D.B[k] * D.scale[None, :]
        VxxA = Vxx @ A
        Qx = D.lx[k] + A.T @ Vx
        Qu = D.lu[k] + B.T @ Vx
        Qxx = D.lxx[k] + A.T @ VxxA
        Qux = D.lux[k] + B.T @ VxxA
        Quu = D.luu[k] + B.T @ Vxx @ B
        try:
            Lc = np.linalg.cholesky(Quu + eye)
        except np.linalg.LinAlgError:
            raise NotPositiveDefinite(f"Q_uu not positive definite at k = {k}") from None
        rhs = np.column_stack([Qu, Qux])
        sol = np.linalg.solve(Lc.T, np.linalg.solve(Lc, rhs))
        dk, Kk = -sol[:, 0], -sol[:, 1:]
        if not (np.all(np.isfinite(Kk)) and np.all(np.isfinite(dk))):
            raise NotPositiveDefinite(f"non-finite gains at k = {k}")
        K[k], d[k] = Kk, dk
        Vx = Qx + Kk.T @ Quu @ dk + Kk.T @ Qu + Qux.T @ dk
        Vxx = Qxx + Kk.T @ Quu @ Kk + Kk.T @ Qux + Qux.T @ Kk
        Vxx = 0.5 * (Vxx + Vxx.T)
        dv1 += float(dk @ Qu)
        dv2 += 0.5 * float(dk @ Quu @ dk)
    return K, d, dv1, dv2


def backward_step_function(patterns: dict[str, ca.Sparsity] | None = None,
                            nx: int = sym.NX, nu: int = sym.NU) -> ca.Function:
    """One backward step as an SX function (inputs from k+1, outputs for k), for mapaccum.

    ``patterns`` gives the sparsity of A, B, lxx, luu, lux (default dense): structural zeros
    (e.g. the identity blocks of an Euler step) then cost no arithmetic. The Cholesky factor of
    Q_uu is written out; its smallest pivot is returned so the caller can detect a Q_uu that is
    not positive definite. ``nx``, ``nu``: the sizes of state and decision.
    """
    pat = {"A": ca.Sparsity.dense(nx, nx), "B": ca.Sparsity.dense(nx, nu),
           "lxx": ca.Sparsity.dense(nx, nx), "luu": ca.Sparsity.dense(nu, nu),
           "lux": ca.Sparsity.dense(nu, nx), **(patterns or {})}
    Vx = ca.SX.sym("Vx", nx)
    Vxx = ca.SX.sym("Vxx", nx, nx)
    A = ca.SX.sym("A", pat["A"])
    Bp = ca.SX.sym("B", pat["B"])
    scale = ca.SX.sym("scale", nu)
    lx, lu = ca.SX.sym("lx", nx), ca.SX.sym("lu", nu)
    lxx, luu, lux = (ca.SX.sym(n, pat[n]) for n in ("lxx", "luu", "lux"))
    mu = ca.SX.sym("mu")
    B = Bp @ ca.diag(scale)
    VxxA = Vxx @ A
    Qx = lx + A.T @ Vx
    Qu = lu + B.T @ Vx
    Qux = lux + B.T @ VxxA
    Quu = luu + B.T @ Vxx @ B
    Quu = 0.5 * (Quu + Quu.T)
    Qr = Quu + mu * ca.SX.eye(nu)  # regularized: for the gains only
    # Cholesky of the regularized Q_uu with the pivots kept
    Lc = [[0] * nu for _ in range(nu)]
    pivots = []
    for j in range(nu):
        s = Qr[j, j] - sum(Lc[j][k] ** 2 for k in range(j))
        pivots.append(s)
        Lc[j][j] = ca.sqrt(ca.fmax(s, 1e-300))
        for i in range(j + 1, nu):
            Lc[i][j] = (Qr[i, j] - sum(Lc[i][k] * Lc[j][k] for k in range(j))) / Lc[j][j]
    L = ca.SX.zeros(nu, nu)
    for i in range(nu):
        for j in range(i + 1):
            L[i, j] = Lc[i][j]
    sol = -ca.solve(L.T, ca.solve(L, ca.horzcat(Qu, Qux)))  # triangular: exact elimination
    d, K = sol[:, 0], sol[:, 1:]
    Vx_n = Qx + K.T @ Quu @ d + K.T @ Qu + Qux.T @ d
    # Q_xx and V_xx are symmetric: only the lower triangle is computed, then mirrored
    QuuK = Quu @ K
    KtQux = K.T @ Qux
    Vxx_n = ca.SX.zeros(nx, nx)
    for i in range(nx):
        for j in range(i + 1):
            v = (lxx[i, j] + ca.dot(A[:, i], VxxA[:, j]) + ca.dot(K[:, i], QuuK[:, j])
                 + KtQux[i, j] + KtQux[j, i])
            Vxx_n[i, j] = v
            Vxx_n[j, i] = v
    dv = ca.vertcat(ca.dot(d, Qu), 0.5 * ca.dot(d, Quu @ d), ca.mmin(ca.vertcat(*pivots)))
    return ca.Function("ddp_backward_step",
                       [Vx, Vxx, A, Bp, scale, lx, lu, lxx, luu, lux, mu],
                       [Vx_n, Vxx_n, K, d, dv])


def backward_step(prob: Problem) -> ca.Function:
    """The compiled backward step of ``prob``'s planner (independent of N: kept in its step
    cache, shared by horizon copies). Only the dynamics' structural zeros are used: the cost
    Hessians stay dense, so one compiled step serves every cost (obstacle count, bounds) of an
    integrator and hold."""
    if "backward" not in prob.step_cache:
        nx, nu = prob.nx, prob.nv
        sj = prob.step_jac_function
        patterns = {"A": sj.sparsity_out(1), "B": sj.sparsity_out(2)}
        tag = "kbplan_ddp_backward" + ("" if nx == sym.NX else f"_nx{nx}")
        prob.step_cache["backward"] = compiled_once(
            tag, (prob.dynamics_tag, nx, nu),
            lambda: [backward_step_function(patterns, nx, nu)])
    return prob.step_cache["backward"]["ddp_backward_step"]
