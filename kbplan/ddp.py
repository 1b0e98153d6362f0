"""Gauss-Newton DDP (iLQR) with a relaxed log barrier (paper Sec. 3.3).

Problem: minimize  sum_{k<N} l(x_k, v_k) + l_f(x_N)  subject to  x_{k+1} = f(x_k, v_k),
with v the controls normalized by their bounds and l, l_f holding the barrier terms.

Backward pass (Gauss-Newton: no second derivatives of f), for k = N-1 .. 0::

    Q_x  = l_x  + A^T V'_x            Q_u  = l_u  + B^T V'_x
    Q_xx = l_xx + A^T V'_xx A         Q_uu = l_uu + B^T V'_xx B + mu I     Q_ux = l_ux + B^T V'_xx A
    K = -Q_uu^-1 Q_ux                 d = -Q_uu^-1 Q_u
    V_x  = Q_x + K^T Q_uu d + K^T Q_u + Q_ux^T d
    V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K        (symmetrized)

mu follows a Levenberg-Marquardt schedule: 0 while Q_uu is positive definite, the paper's
eps = 1e-5 at the first failure, times 10 on every further failure, divided by 10 after a
successful step, clamped to [reg_min, reg_max]. Forward pass:
v_k = v_bar_k + K_k (x_k - x_bar_k) + alpha d_k, rolled out in one compiled call per alpha.

Arrays: X (N+1, 20), V (N, 4), A (N, 20, 20), B (N, 20, 4), K (N, 4, 20), d (N, 4).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import symbolic as sym
from .problem import Problem

PAPER_ALPHAS = (1.0, 0.05, 0.0025)
BACKTRACK_ALPHAS = tuple(0.5**i for i in range(11))


class NotPositiveDefinite(Exception):
    """Q_uu is not positive definite (or not finite) at some step."""


@dataclass
class DDPOptions:
    max_iter: int = 2000  # 1 .. 100000; the paper's limit
    tol: float = 1e-6  # > 0; relative cost change and expected decrease
    line_search: str = "backtracking"  # "backtracking" (Armijo on expected decrease) | "paper"
    reg_init: float = 1e-5  # the paper's eps, the first regularization applied
    reg_min: float = 1e-9
    reg_max: float = 1e9
    schedule: str = "fixed"  # "fixed" (the paper's) | "shrink" (omega, delta -> smaller)
    shrink_factor: float = 0.2
    omega_min: float = 1e-4
    armijo: float = 1e-4


@dataclass
class Iterate:
    X: np.ndarray
    V: np.ndarray
    cost: float  # with barrier


@dataclass
class DDPResult:
    X: np.ndarray
    V: np.ndarray
    K: np.ndarray | None
    status: str  # converged | max_iter | failed | interrupted
    message: str
    iterations: int
    solve_time_s: float
    history: dict[str, list[float]] = field(default_factory=dict)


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


def _stack(M: ca.DM, rows: int, n: int) -> np.ndarray:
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
        A, B = D.A[k], D.B[k]
        VxxA = Vxx @ A
        Qx = D.lx[k] + A.T @ Vx
        Qu = D.lu[k] + B.T @ Vx
        Qxx = D.lxx[k] + A.T @ VxxA
        Qux = D.lux[k] + B.T @ VxxA
        Quu = D.luu[k] + B.T @ Vxx @ B + eye
        try:
            Lc = np.linalg.cholesky(Quu)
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


class DDPSolver:
    """DDP on one Problem. Holds compiled, horizon-mapped functions; no per-solve state."""

    def __init__(self, prob: Problem, opts: DDPOptions | None = None) -> None:
        self.prob = prob
        self.opts = opts or DDPOptions()
        N = prob.N
        m = prob.model
        step_jac = m.step_jac_function
        step = m.step_function
        c = prob.compiled
        self.N = N
        self._jac_map = step_jac.map(N)
        self._stage_map = c["stage_derivs"].map(N)
        self._terminal = c["terminal_derivs"]
        self._terminal_val = c["terminal"]
        self._stage_val_map = c["stage"].map(N)
        sg = prob.symbolic
        self._g_map = sg["g"].map(N)
        self._gx = sg["g_state"]
        # the feedback rollout, one call per line-search trial
        x = ca.MX.sym("x", sym.NX)
        xb = ca.MX.sym("xb", sym.NX)
        vb = ca.MX.sym("vb", sym.NU)
        Kf = ca.MX.sym("K", sym.NU * sym.NX)
        dk = ca.MX.sym("d", sym.NU)
        alpha = ca.MX.sym("alpha")
        w = ca.MX.sym("w", prob.layout.n)
        vv = vb + ca.reshape(Kf, sym.NU, sym.NX) @ (x - xb) + alpha * dk
        scale = ca.DM(prob.u_scale)
        xn = step(x, vv * scale, ca.DM(m.p), ca.DM(m.c))
        lk = c["stage"](x, vv, w)[0]
        fb = ca.Function("fb", [x, xb, vb, Kf, dk, alpha, w], [xn, vv, lk])
        self._roll = fb.mapaccum("roll", N)
        phi = ca.Function("phi_only", [ca.MX.sym("q", 10)], [0])  # placeholder for typing
        del phi
        self._scale = prob.u_scale

    # ----------------------------------------------------------------------------------------
    def derivatives(self, X: np.ndarray, V: np.ndarray, w: np.ndarray) -> Derivatives:
        N, m = self.N, self.prob.model
        _, A, B = self._jac_map(X[:-1].T, (V * self._scale).T, m.p, m.c)
        A = _stack(A, sym.NX, N)
        B = _stack(B, sym.NX, N) * self._scale[None, None, :]
        out = self._stage_map(X[:-1].T, V.T, w)
        lx = np.asarray(out[1].full()).T
        lu = np.asarray(out[2].full()).T
        lxx = _stack(out[3], sym.NX, N)
        luu = _stack(out[4], sym.NU, N)
        lux = _stack(out[5], sym.NU, N)
        _, lfx, lfxx = self._terminal(X[-1], w)
        return Derivatives(A, B, lx, lu, lxx, luu, lux, np.asarray(lfx.full()).ravel(),
                           np.asarray(lfxx.full()))

    def rollout(self, X: np.ndarray, V: np.ndarray, K: np.ndarray, d: np.ndarray,
                alpha: float, w: np.ndarray) -> Iterate:
        N = self.N
        Kf = K.transpose(0, 2, 1).reshape(N, -1).T  # column-major flatten of each 4x20
        Xn, Vn, L = self._roll(X[0], X[:-1].T, V.T, Kf, d.T, alpha, w)
        Xn = np.vstack([X[0], np.asarray(Xn.full()).T])
        lf = float(self._terminal_val(Xn[-1], w)[0])
        return Iterate(Xn, np.asarray(Vn.full()).T, float(np.sum(L.full())) + lf)

    def initial(self, V0: np.ndarray, w: np.ndarray) -> Iterate:
        N = self.N
        X0 = np.tile(self.prob.x0, (N + 1, 1))
        return self.rollout(X0, V0, np.zeros((N, sym.NU, sym.NX)), np.zeros((N, sym.NU)),
                            0.0, w)

    def cost_parts(self, X: np.ndarray, V: np.ndarray, w: np.ndarray) -> tuple[float, float]:
        """(total with barrier, objective (10) without barrier)."""
        ls, lnb = self._stage_val_map(X[:-1].T, V.T, w)
        lf, lfnb = self._terminal_val(X[-1], w)
        return float(np.sum(ls.full()) + lf), float(np.sum(lnb.full()) + lfnb)

    def violation(self, X: np.ndarray, V: np.ndarray) -> float:
        """Worst normalized hard-constraint violation max(0, -min g_j), every node."""
        g = np.asarray(self._g_map(X[:-1].T, V.T, self.prob.w).full())
        gN = np.asarray(self._gx(X[-1], self.prob.w).full())
        return float(max(0.0, -g.min(initial=np.inf), -gN.min(initial=np.inf)))

    def max_phi(self, X: np.ndarray) -> float:
        m = self.prob.model
        return float(max(np.linalg.norm(m.constraints(x[:10])) for x in X))

    # ----------------------------------------------------------------------------------------
    def solve(
        self,
        V0: np.ndarray | None = None,
        progress: Callable[[dict], None] | None = None,
    ) -> DDPResult:
        """Run DDP from the holding controls (or V0); Ctrl-C keeps the best iterate."""
        o = self.opts
        prob = self.prob
        t0 = time.perf_counter()
        if V0 is None:
            V0 = np.tile(prob.u_hold / prob.u_scale, (self.N, 1))
        omega = float(prob.scenario.barrier.omega)
        delta = float(prob.scenario.barrier.delta)
        w = prob.with_barrier(omega, delta)
        hist: dict[str, list[float]] = {k: [] for k in (
            "cost", "cost_no_barrier", "max_violation", "max_phi", "alpha", "reg", "omega",
            "time_s")}
        cur = self.initial(V0, w)
        if not np.isfinite(cur.cost):
            return DDPResult(cur.X, cur.V, None, "failed",
                             "the initial rollout is not finite", 0, time.perf_counter() - t0,
                             hist)
        K = None
        mu = 0.0
        it = 0
        status, message = "max_iter", f"reached max_iter = {o.max_iter}"

        def log(alpha: float) -> None:
            tot, nb = self.cost_parts(cur.X, cur.V, w)
            row = {"iter": it, "cost": tot, "cost_no_barrier": nb,
                   "max_violation": self.violation(cur.X, cur.V), "max_phi": self.max_phi(cur.X),
                   "alpha": alpha, "reg": mu, "omega": float(w[prob.layout.slots["omega"]][0]),
                   "time_s": time.perf_counter() - t0}
            for k in hist:
                hist[k].append(row[k])
            if progress is not None:
                progress(row)

        alphas = PAPER_ALPHAS if o.line_search == "paper" else BACKTRACK_ALPHAS
        log(0.0)
        try:
            while it < o.max_iter:
                D = self.derivatives(cur.X, cur.V, w)
                try:
                    K, d, dv1, dv2 = backward_pass(D, mu)
                except NotPositiveDefinite:
                    mu = max(mu * 10, o.reg_init, o.reg_min)
                    if mu > o.reg_max:
                        status, message = "failed", "regularization exceeded reg_max"
                        break
                    continue
                accepted = None
                for a in alphas:
                    trial = self.rollout(cur.X, cur.V, K, d, a, w)
                    expected = -(a * dv1 + a * a * dv2)
                    actual = cur.cost - trial.cost
                    if not np.isfinite(trial.cost):
                        continue
                    ok = actual > 0 if o.line_search == "paper" else (
                        actual >= o.armijo * expected and actual > -1e-12 * abs(cur.cost))
                    if ok and actual >= 0:
                        accepted = (a, trial, actual, expected)
                        break
                small = -dv1 < o.tol * max(1.0, abs(cur.cost))
                if accepted is None:
                    if small:
                        status, message = self._next_stage(w)
                        if status == "continue":
                            w = self._shrink(w)
                            cur = Iterate(cur.X, cur.V, self.cost_parts(cur.X, cur.V, w)[0])
                            continue
                        break
                    mu = max(mu * 10, o.reg_init)
                    if mu > o.reg_max:
                        status, message = "failed", "line search failed at reg_max"
                        break
                    continue
                a, trial, actual, _ = accepted
                it += 1
                rel = actual / max(1e-12, abs(cur.cost))
                cur = trial
                mu = mu / 10 if mu / 10 >= o.reg_min else 0.0
                log(a)
                if rel < o.tol or small:
                    status, message = self._next_stage(w)
                    if status == "continue":
                        w = self._shrink(w)
                        cur = Iterate(cur.X, cur.V, self.cost_parts(cur.X, cur.V, w)[0])
                        continue
                    break
        except KeyboardInterrupt:
            status, message = "interrupted", f"interrupted by the user after {it} iterations"
        if status == "max_iter" and it < o.max_iter:
            status = "failed"
        return DDPResult(cur.X, cur.V, K, status, message, it, time.perf_counter() - t0, hist)

    def _next_stage(self, w: np.ndarray) -> tuple[str, str]:
        o = self.opts
        om = float(w[self.prob.layout.slots["omega"]][0])
        if o.schedule == "shrink" and om * o.shrink_factor >= o.omega_min * (1 - 1e-9):
            return "continue", ""
        return "converged", "converged: relative cost change and expected decrease below tol"

    def _shrink(self, w: np.ndarray) -> np.ndarray:
        o = self.opts
        sl = self.prob.layout.slots
        om = float(w[sl["omega"]][0]) * o.shrink_factor
        de = max(float(w[sl["delta"]][0]) * math.sqrt(o.shrink_factor), 1e-4)
        return self.prob.with_barrier(om, de)
