"""Gauss-Newton DDP (iLQR) with a relaxed log barrier (paper Sec. 3.3).

Problem: minimize  sum_{k<N} l(x_k, v_k) + l_f(x_N)  subject to  x_{k+1} = f(x_k, v_k),
with v the controls normalized by their bounds and l, l_f holding the barrier terms.

Backward pass (Gauss-Newton: no second derivatives of f), for k = N-1 .. 0::

    Q_x  = l_x  + A^T V'_x            Q_u  = l_u  + B^T V'_x
    Q_xx = l_xx + A^T V'_xx A         Q_uu = l_uu + B^T V'_xx B            Q_ux = l_ux + B^T V'_xx A
    K = -(Q_uu + mu I)^-1 Q_ux        d = -(Q_uu + mu I)^-1 Q_u
    V_x  = Q_x + K^T Q_uu d + K^T Q_u + Q_ux^T d
    V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K        (symmetrized)

The rules of the iteration are small pure functions (each tested on its own):
``reg_increase`` / ``reg_after_step`` (the Levenberg-Marquardt schedule of mu: 0 while Q_uu is
positive definite, the paper's eps = ``reg_init`` at the first failure, times 10 on every further
failure; after an accepted step divided by 10, or, when the step was short (alpha <
``short_step``: the quadratic model overreached), raised to at least ``reg_step``; clamped to
[reg_min, reg_max]), ``stage_converged`` and ``undamp`` (a stage converges only on a step taken
with mu <= eps), ``step_accepted`` (the line search's acceptance, Armijo on the expected
decrease), ``extrapolate`` (an accepted full step whose decrease beat the model's is doubled
while the cost falls, up to ``max_alpha``: the Gauss-Newton model can be too curved along d) and
``last_stage`` / ``shrink_barrier`` (the barrier schedule; stages before the last converge to
``tol_stage``; the ``interior`` schedule drives omega to ``omega_final``, each stage ending on
``centered``: its plan meets the KKT conditions of the hard-constrained problem, measured by
``kbplan.ocp.kkt``) and ``goal_update`` (the augmented Lagrangian of the goal rows of
``task.goal_constraint``, updated at each stage's end). Every option comes from
the scenario schema (``DDPSettings``, ``Barrier``). Forward pass:
v_k = v_bar_k + K_k (x_k - x_bar_k) + alpha d_k, rolled out in one compiled call per alpha.

Arrays: X (N+1, 20), V (N, 4), A (N, 20, 20), B (N, 20, 4), K (N, 4, 20), d (N, 4).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.model import _dynamics
from kbplan.ocp.evaluate import Run, make_run
from kbplan.ocp.kkt import kkt_residual
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Barrier, DDPSettings

PAPER_ALPHAS = (1.0, 0.05, 0.0025)
BACKTRACK_ALPHAS = tuple(0.5**i for i in range(10))  # 1 .. 2^-9
HISTORY_KEYS = ("cost", "cost_no_barrier", "max_violation", "max_phi", "alpha", "trials", "reg",
                "omega", "time_s")


def rollout_diverged_message(prob: Problem) -> str:
    """Why the open-loop rollout from the start controls blew up, and what helps."""
    t = prob.scenario.task
    msg = (f"the initial rollout is not finite: from the holding controls the simulated crane "
           f"diverges over the {t.horizon:g} s horizon ({t.N} steps of {t.dt:g} s, "
           f"{t.integrator})")
    if t.integrator == "euler":
        msg += ("; explicit Euler amplifies the payload's sway modes a little every step, which "
                "compounds over a long horizon. Use task.integrator: rk4 (or a smaller task.dt)")
    else:
        msg += "; try a smaller task.dt"
    return msg


class NotPositiveDefinite(Exception):
    """Q_uu is not positive definite (or not finite) at some step."""


@dataclass
class Iterate:
    X: np.ndarray
    V: np.ndarray
    metrics: tuple[float, ...]  # (cost, cost without barrier, max violation, max ||Phi||)
    gmin: float = math.inf  # the least barrier row (normalized; < 0: a planning bound crossed)

    @property
    def cost(self) -> float:
        """The cost with barrier terms."""
        return self.metrics[0]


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
    w: np.ndarray | None = None  # the runtime parameters of the last stage (barrier, goal rows)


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


def _backward_step_function(patterns: dict[str, ca.Sparsity] | None = None,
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


class _Buffered:
    """Calls a CasADi Function on numpy arrays through its zero-copy buffer interface.

    A dense r x c CasADi matrix is column-major, i.e. the memory of a C-contiguous numpy array
    of shape (c, r): inputs are passed, and outputs returned, in that transposed layout.
    Outputs are views of buffers reused on the next call.
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.buf, self._eval = f.buffer()
        self.out = [np.zeros((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
        for i, a in enumerate(self.out):
            assert f.sparsity_out(i).is_dense(), f"{f.name()}: output {i} must be dense"
            self.buf.set_res(i, memoryview(a))
        self._keep: list[np.ndarray] = [np.empty(0)] * f.n_in()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for i, a in enumerate(args):
            a = np.ascontiguousarray(a, dtype=float)
            if a.size != self.f.nnz_in(i):
                raise ValueError(f"{self.f.name()}: input {i} has {a.size} values, "
                                 f"needs {self.f.nnz_in(i)}")
            self._keep[i] = a
            self.buf.set_arg(i, memoryview(a))
        self._eval()
        return [o[0] if self.f.size2_out(i) == 1 else o for i, o in enumerate(self.out)]


# --- the rules of the iteration: pure functions of numbers and the options ---------------

def reg_increase(mu: float, s: DDPSettings) -> float:
    """The regularization after a failure (Q_uu not positive definite, or no step found):
    times 10, at least ``reg_init`` and ``reg_min``. The caller gives up above ``reg_max``."""
    return max(mu * 10, s.reg_init, s.reg_min)


def reg_after_step(mu: float, alpha: float, s: DDPSettings) -> float:
    """The regularization after an accepted step of length ``alpha``: a short step (the
    quadratic model overreached) raises it to at least ``reg_step`` (at most ``reg_max``); a
    full one lowers it tenfold, to 0 below ``reg_min``."""
    if alpha < s.short_step:
        return min(max(mu * 10, s.reg_step), s.reg_max)
    return mu / 10 if mu / 10 >= s.reg_min else 0.0


def stage_converged(expected: float, cost: float, rel_change: float | None,
                    s: DDPSettings, last: bool = True) -> bool:
    """A barrier stage is done when the first-order expected change ``expected`` (sum d^T Q_u,
    <= 0) is below the tolerance relative to the cost (at least 1), or the relative cost
    change of an accepted step (None: no step) is below it. The tolerance is ``tol`` for the
    last stage (``last``), ``tol_stage`` (when set) for the stages before it: their solution
    is only the next stage's start."""
    tol = s.tol if last or s.tol_stage is None else s.tol_stage
    return -expected < tol * max(1.0, abs(cost)) or (
        rel_change is not None and rel_change < tol)


def undamp(mu_used: float, s: DDPSettings) -> float | None:
    """A converged-looking step taken with mu above ``reg_init`` proves nothing (a damped
    model takes small steps anywhere): the lower regularization to judge again with, or None
    when the step was undamped enough to count."""
    return mu_used / 10 if mu_used > s.reg_init else None


LineSearch = Literal["backtracking", "paper"]


def step_accepted(actual: float, alpha: float, dv1: float, dv2: float, rule: LineSearch,
                  armijo: float) -> bool:
    """Does a finite trial with cost decrease ``actual`` pass? ``paper``: any decrease.
    ``backtracking`` (Armijo): at least ``armijo`` times the decrease the quadratic model
    expects for ``alpha``, -(alpha dv1 + alpha^2 dv2)."""
    if rule == "paper":
        return actual > 0
    return actual >= 0 and actual >= armijo * -(alpha * dv1 + alpha * alpha * dv2)


def extrapolate(alpha: float, actual: float, dv1: float, dv2: float,
                s: DDPSettings) -> float | None:
    """The longer step to try after an accepted one of length ``alpha`` >= 1 whose cost
    decrease ``actual`` beat the quadratic model's, -(alpha dv1 + alpha^2 dv2), by more than
    ``extrapolate`` times (the Gauss-Newton model's curvature is too high along d: the step
    stops short): 2 alpha, up to ``max_alpha``; None when no longer step is tried."""
    if alpha < 1.0 or 2 * alpha > s.max_alpha * (1 + 1e-12):
        return None
    expected = -(alpha * dv1 + alpha * alpha * dv2)
    return 2 * alpha if expected > 0 and actual > s.extrapolate * expected else None


def last_stage(omega: float, b: Barrier) -> bool:
    """True when no further barrier stage follows one at ``omega``: always for the fixed
    (paper) schedule; for ``shrink`` when the next omega would fall below ``omega_min``; for
    ``interior`` once omega has reached ``omega_final``."""
    if b.schedule == "interior":
        return omega <= b.omega_final * (1 + 1e-9)
    return b.schedule != "shrink" or omega * b.shrink_factor < b.omega_min * (1 - 1e-9)


def centered(expected: float, omega: float, b: Barrier, last: bool = False) -> bool:
    """An interior stage is done when the plan is near the central path of its omega: the
    Newton decrement of the barrier problem scaled by 1 / omega, -dv1 / omega (``expected``
    = dv1 = sum d^T Q_u), is below ``center_tol`` (``center_tol_final`` for the ``last``
    stage, whose plan is the result). Stopping on a cost change instead leaves the plan far from the
    path, and the next, smaller omega then crawls (ill-conditioned)."""
    return -expected <= (b.center_tol_final if last else b.center_tol) * omega


def shrink_barrier(omega: float, delta: float, b: Barrier) -> tuple[float, float]:
    """(omega, delta) of the next stage. ``shrink``: both times ``shrink_factor`` (delta at
    least 1e-6). ``interior``: the monotone rule omega <- max(omega_final, k omega) with
    k = ``shrink_factor``, delta in proportion (so the relaxed region, where a row's dual
    estimate would exceed 2 omega / delta, shrinks with omega: the barrier tends to the exact
    log barrier). Ipopt's superlinear min(k omega, omega^1.5) took 116 iterations on the
    executable scenario against 69 (a primal barrier recentres slowly after a large cut)."""
    if b.schedule == "interior":
        nxt = max(b.omega_final, omega * b.shrink_factor)
        return nxt, max(delta * nxt / omega, 1e-300)
    return omega * b.shrink_factor, max(delta * b.shrink_factor, 1e-6)


def goal_update(lam: np.ndarray, rho: float, c: np.ndarray, prev: float,
                s: DDPSettings) -> tuple[np.ndarray, float]:
    """The augmented Lagrangian's update after a stage whose goal rows are ``c`` (the last
    stage's were ``prev`` in the max norm): lam <- lam + rho c (the first-order multiplier
    update), and rho times ``goal_rho_factor`` (at most ``goal_rho_max``) when |c| fell by
    less than ``goal_decrease`` times ``prev``."""
    lam = lam + rho * c
    if float(np.max(np.abs(c))) > s.goal_decrease * prev:
        rho = min(rho * s.goal_rho_factor, s.goal_rho_max)
    return lam, rho


# --- compiled pieces ---------------------------------------------------------------------

def _wrapper_key(prob: Problem, kind: str, threads: int = 1) -> tuple:
    """Everything a horizon wrapper depends on: the generated code's key, the integrator, the
    horizon and its dt, and the numbers it holds as constants (the step's constants, the
    decision scale). The crane's parameters are not among them: both wrappers take them from
    w."""
    f = lambda a: tuple(np.asarray(a, dtype=float).ravel().tolist())  # noqa: E731
    return (kind, prob.code_key, prob.dynamics_tag, prob.N, prob.dt, threads,
            f(prob.step_c), f(prob.v_scale))


def _wrapped(prob: Problem, kind: str, threads: int,
             build: Callable[[], ca.Function]) -> _Buffered:
    """A solver's own buffers around the process's wrapper for ``prob`` (an MX function around
    the compiled pieces, built once per :func:`_wrapper_key`: building one, a mapaccum over N,
    costs more than a short solve)."""
    return _Buffered(remembered("ddp_wrapper", _wrapper_key(prob, kind, threads), build))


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
            lambda: [_backward_step_function(patterns, nx, nu)])
    return prob.step_cache["backward"]["ddp_backward_step"]


def _iteration_function(prob: Problem, threads: int = 1) -> _Buffered:
    """``_iteration_casadi`` in its own buffers (the function built once per wrapper key)."""
    return _wrapped(prob, "iteration", threads, lambda: _iteration_casadi(prob, threads))


def _iteration_casadi(prob: Problem, threads: int = 1) -> ca.Function:
    """Derivatives of the whole horizon and the backward pass, fused into one call:
    (Xr, Vr, xN, w, mu) -> (K, d, info). The inputs come in reverse time order
    (x_{N-1} .. x_0), so the backward recursion needs no reordering; K (4 x 20N) and d (4 x N)
    come back in reverse time order too, each 4x20 block 80 contiguous numbers. The stages'
    derivatives are evaluated on ``threads`` threads (each stage on its own: the same numbers
    on any count)."""
    N, c = prob.N, prob.compiled
    nx, nu = prob.nx, prob.nv
    scale = ca.DM(prob.v_scale)
    sj, sd = prob.step_jac_function, c["stage_derivs"]
    assert all(sd.sparsity_out(i).is_dense() for i in (3, 4, 5))
    bw = backward_step(prob).mapaccum("backward", N, 2)
    Xr = ca.MX.sym("Xr", nx, N)
    Vr = ca.MX.sym("Vr", nu, N)
    xN = ca.MX.sym("xN", nx)
    w = ca.MX.sym("w", prob.layout.n)
    mu = ca.MX.sym("mu")
    threads = min(threads, N)

    def over_stages(f: ca.Function) -> ca.Function:  # the same numbers on any thread count
        return f.map(N, "thread", threads) if threads > 1 else f.map(N)

    # the crane's parameters from w, as the rollout takes them: a changed estimate (the
    # closed loop's payload mass) reaches the step Jacobians and the rollouts alike
    _, A, B = over_stages(sj)(Xr, Vr * ca.repmat(scale, 1, N), prob.layout.sym(w, "p"),
                              ca.DM(prob.step_c))
    times = prob.stage_times()
    Tr = ca.DM(times[N - 1::-1]).T  # stage times in the same reverse order
    _, lx, lu, lxx, luu, lux = over_stages(sd)(Xr, Vr, w, Tr)
    _, lfx, lfxx = c["terminal_derivs"](xN, w, times[N])
    _, _, K, d, dv = bw(lfx, lfxx, A, B, scale, lx, lu, lxx, luu, lux, mu)
    info = ca.vertcat(ca.sum2(dv[0, :]), ca.sum2(dv[1, :]), ca.mmin(dv[2, :]))
    return ca.Function("ddp_iteration", [Xr, Vr, xN, w, mu], [K, d, info])


def _rollout_step_library(prob: Problem) -> dict[str, ca.Function]:
    """The compiled feedback step and terminal info of ``_rollout_function`` (independent of
    N: built once per problem structure, ``code_key``, and shared by its horizon copies)."""
    return compiled_once(prob.cache_tag(f"kbplan_roll_{prob.dynamics_tag}", base=True),
                         (prob.base_key, prob.dynamics_tag, len(prob.step_c)),
                         lambda: _rollout_step_functions(prob))


def _rollout_step_functions(prob: Problem) -> list[ca.Function]:
    nx, nu = prob.nx, prob.nv
    dyn = _dynamics()
    sg = prob.base_symbolic  # the obstacles' terms are added by _rollout_casadi
    step_sx = prob.step_functions_sx[0]
    x = ca.SX.sym("x", nx)
    xb = ca.SX.sym("xb", nx)
    vb = ca.SX.sym("vb", nu)
    Kk = ca.SX.sym("K", nu * nx)
    dk = ca.SX.sym("d", nu)
    alpha = ca.SX.sym("alpha")
    ws = ca.SX.sym("w", prob.base_layout.n)
    ts = ca.SX.sym("t")
    cs = ca.SX.sym("c", len(prob.step_c))
    ps = prob.base_layout.sym(ws, "p")
    phi_norm = ca.Function("phi_norm", [dyn.q, dyn.p], [ca.norm_2(dyn.phi)])
    vv = vb + ca.reshape(Kk, nu, nx) @ (x - xb) + alpha * dk
    vscale = prob.base_layout.sym(ws, "u_scale") if not prob.foh else ca.DM(prob.v_scale)
    xn = step_sx(x, vv * vscale, ps, cs)
    lk, lnb = sg["stage"](x, vv, ws, ts)
    q = prob.full_state_sx(x, ps)[:10]  # x[:10] unless in reduced coordinates
    info_k = ca.vertcat(lk, lnb, ca.mmin(sg["g"](x, vv, ws, ts)), phi_norm(q, ps))
    fb = ca.Function("ddp_feedback_step", [x, xb, vb, Kk, dk, alpha, ws, ts, cs],
                     [xn, vv, info_k])
    lf, lfnb = sg["terminal"](x, ws, ts)
    tinfo = ca.Function("ddp_terminal_info", [x, ws, ts], [
        ca.vertcat(lf, lfnb, ca.mmin(sg["g_state"](x, ws, ts)), phi_norm(q, ps))])
    return [fb, tinfo]


def _rollout_function(prob: Problem) -> _Buffered:
    """``_rollout_casadi`` in its own buffers (the function built once per wrapper key)."""
    return _wrapped(prob, "rollout", 1, lambda: _rollout_casadi(prob))


def _rollout_casadi(prob: Problem) -> ca.Function:
    """The feedback rollout with everything the iteration log needs: one compiled C function
    per step (dynamics inlined), mapped over the horizon, one call per trial:
    (x0, Xb, Vb, K, d, alpha, w, c) -> (X_1..N, V, per-step info, terminal info)."""
    N = prob.N
    nx, nu = prob.nx, prob.nv
    if "rollout" not in prob.step_cache:
        prob.step_cache["rollout"] = _rollout_step_library(prob)
    lib = prob.step_cache["rollout"]
    roll = lib["ddp_feedback_step"].mapaccum("roll", N)
    x0 = ca.MX.sym("x0", nx)
    Xb = ca.MX.sym("Xb", nx, N)
    Vb = ca.MX.sym("Vb", nu, N)
    Km = ca.MX.sym("K", nu * nx, N)
    dm = ca.MX.sym("d", nu, N)
    am = ca.MX.sym("alpha")
    cm = ca.MX.sym("c", len(prob.step_c))
    w = ca.MX.sym("w", prob.layout.n)
    times = prob.stage_times()
    wb = w[:prob.base_layout.n]
    Xn, Vn, info = roll(x0, Xb, Vb, Km, dm, ca.repmat(am, 1, N), ca.repmat(wb, 1, N),
                        ca.DM(times[:N]).T, ca.repmat(cm, 1, N))
    terms = prob.obstacle_terms()
    if terms:  # each obstacle's barrier and least row at the stages' states x_0..x_N-1
        Xs = ca.horzcat(x0, Xn[:, :N - 1])
        sh = prob.shared_sym(w)
        rows = [info[i, :] for i in range(info.shape[0])]
        for fs, sl in terms:
            lo, go = fs["obst_value"].map(N)(Xs, sh, w[sl], ca.DM(times[:N]).T)
            rows[0] = rows[0] + lo
            rows[2] = ca.fmin(rows[2], go)
        info = ca.vertcat(*rows)
    ti = lib["ddp_terminal_info"](Xn[:, N - 1], wb, times[N])
    return ca.Function("ddp_rollout", [x0, Xb, Vb, Km, dm, am, w, cm], [Xn, Vn, info, ti])


@dataclass
class _State:
    """What changes during a solve."""

    cur: Iterate
    w: np.ndarray
    mu: float = 0.0
    it: int = 0
    trials: int = 0
    goal_prev: float = math.inf  # the goal rows' largest magnitude at the last stage's end
    stages: int = 0  # barrier stages and goal updates completed
    holds: int = 0  # barrier.hold stages completed (delta shrunk alone)


#: at most this many threads for a solve's stage derivatives in this process, whatever
#: solver.ddp.threads asks (None: no cap). A sweep's worker sets 1 (kbplan/sweep/_plugin.py)
MAX_THREADS: int | None = None


class DDPSolver:
    """DDP on one Problem. Holds compiled, horizon-mapped functions; no per-solve state.

    ``settings`` and ``barrier`` are the scenario's schema objects (default: the problem's
    scenario's). Each iteration makes one call for all derivatives and the backward pass and
    one call per line-search trial, so no per-step Python work remains.
    """

    def __init__(self, prob: Problem, settings: DDPSettings | None = None,
                 barrier: Barrier | None = None) -> None:
        self.prob = prob
        self.settings = settings if settings is not None else prob.scenario.solver.ddp
        self.barrier = barrier if barrier is not None else prob.scenario.barrier
        self.N = prob.N
        self._scale = prob.v_scale
        self.threads = self.settings.threads if MAX_THREADS is None else min(
            self.settings.threads, MAX_THREADS)
        self._backward = _iteration_function(prob, self.threads)
        self._roll = _rollout_function(prob)

    # ----------------------------------------------------------------------------------------
    def derivatives(self, X: np.ndarray, V: np.ndarray, w: np.ndarray) -> Derivatives:
        """All derivatives along a trajectory as numpy arrays (for tests and inspection)."""
        N, c = self.N, self.prob.compiled
        p = w[self.prob.layout.slots["p"]]  # the crane's parameters from w, as the solver's
        _, A, B = self.prob.step_jac_function.map(N)(X[:-1].T, (V * self._scale).T, p,
                                                     self.prob.step_c)
        nx = self.prob.nx
        times = self.prob.stage_times()
        out = c["stage_derivs"].map(N)(X[:-1].T, V.T, w, times[None, :-1])
        _, lfx, lfxx = c["terminal_derivs"](X[-1], w, times[-1])
        return Derivatives(_stack(A, nx, N), _stack(B, nx, N),
                           np.asarray(out[1].full()).T, np.asarray(out[2].full()).T,
                           _stack(out[3], nx, N), _stack(out[4], sym.NU, N),
                           _stack(out[5], sym.NU, N), np.asarray(lfx.full()).ravel(),
                           np.asarray(lfxx.full()), self._scale)

    def backward(self, X: np.ndarray, V: np.ndarray, w: np.ndarray,
                 mu: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Derivatives and the compiled backward pass in one call.

        Returns Kf (N, 80: row k is K_k flattened column-major), d (N, 4) and the
        expected-decrease terms (sum d^T Q_u, sum d^T Q_uu d / 2). Raises NotPositiveDefinite.
        """
        K, d, info = self._backward(X[-2::-1], V[::-1], X[-1], w, np.array([mu]))
        dv1, dv2, piv = (float(v) for v in info)
        if not (piv > 0 and math.isfinite(dv1) and math.isfinite(dv2)):
            raise NotPositiveDefinite("Q_uu not positive definite or not finite")
        return K.reshape(self.N, -1)[::-1].copy(), d[::-1].copy(), dv1, dv2

    def gains(self, Kf: np.ndarray) -> np.ndarray:
        """K as (N, 4, nx) from the flattened layout (N, 4 nx)."""
        return Kf.reshape(len(Kf), self.prob.nx, sym.NU).transpose(0, 2, 1).copy()

    def rollout(self, X: np.ndarray, V: np.ndarray, Kf: np.ndarray, d: np.ndarray,
                alpha: float, w: np.ndarray) -> Iterate:
        """Closed-loop rollout v = v_bar + K (x - x_bar) + alpha d from X[0]."""
        Xn, Vn, info, ti = self._roll(X[0], X[:-1], V, Kf, d, np.array([alpha]), w,
                                      self.prob.step_c)
        cost = float(info[:, 0].sum() + ti[0])
        gmin = float(min(info[:, 2].min(), ti[2]))
        metrics = (cost, float(info[:, 1].sum() + ti[1]), float(max(0.0, -gmin)),
                   float(max(info[:, 3].max(), ti[3])))
        return Iterate(np.vstack([X[0], Xn]), Vn.copy(), metrics, gmin)

    def open_loop(self, x0: np.ndarray, V: np.ndarray, w: np.ndarray) -> Iterate:
        """The trajectory of the controls V from x0, with its metrics under w."""
        N = self.N
        return self.rollout(np.tile(x0, (N + 1, 1)), V, np.zeros((N, sym.NU * self.prob.nx)),
                            np.zeros((N, sym.NU)), 0.0, w)

    def metrics(self, X: np.ndarray, V: np.ndarray, w: np.ndarray) -> tuple[float, ...]:
        """(cost with barrier, objective (10) without, worst normalized violation, max ||Phi||)
        of the controls V from X[0]."""
        return self.open_loop(X[0], V, w).metrics

    def _omega(self, w: np.ndarray) -> float:
        return float(w[self.prob.layout.slots["omega"]][0])

    def _delta(self, w: np.ndarray) -> float:
        return float(w[self.prob.layout.slots["delta"]][0])

    # ----------------------------------------------------------------------------------------
    def solve(
        self,
        V0: np.ndarray | None = None,
        progress: Callable[[dict], None] | None = None,
    ) -> DDPResult:
        """Run DDP from the holding controls (or V0); Ctrl-C keeps the best iterate.

        A barrier stage ends when ``stage_converged`` (on a step ``undamp`` accepts); the
        ``shrink`` schedule then lowers omega (and delta) and goes on from the same trajectory
        until ``last_stage``.
        """
        prob, s = self.prob, self.settings
        t0 = time.perf_counter()
        if V0 is None:
            V0 = prob.start_controls()
        w = prob.with_barrier(self.barrier.omega, self.barrier.delta)
        if self.goal_rows:
            w[prob.layout.slots["goal_rho"]] = s.goal_rho
        hist: dict[str, list[float]] = {k: [] for k in HISTORY_KEYS}
        st = _State(self.open_loop(prob.z0, V0, w), w)
        if not np.isfinite(st.cur.cost):
            return DDPResult(st.cur.X, st.cur.V, None, "failed", rollout_diverged_message(prob),
                             0, time.perf_counter() - t0, hist)
        status, message = "max_iter", f"reached max_iter = {s.max_iter}"

        def log(alpha: float) -> None:
            row = dict(zip(("cost", "cost_no_barrier", "max_violation", "max_phi"),
                           st.cur.metrics, strict=True))
            row.update(iter=st.it, alpha=alpha, trials=st.trials, reg=st.mu,
                       time_s=time.perf_counter() - t0, omega=self._omega(st.w))
            for k in hist:
                hist[k].append(row[k])
            if progress is not None:
                progress(row)

        log(0.0)
        try:
            while st.it < s.max_iter:
                end = self._iterate(st, log)
                if end is not None:
                    status, message = end
                    break
        except KeyboardInterrupt:
            status, message = "interrupted", f"interrupted by the user after {st.it} iterations"
            n = min(len(v) for v in hist.values())  # a row may have been half recorded
            for v in hist.values():
                del v[n:]
        gains = None
        try:  # feedback gains about the final trajectory
            gains = self.gains(self.backward(st.cur.X, st.cur.V, st.w,
                                             max(st.mu, s.reg_min))[0])
        except (NotPositiveDefinite, KeyboardInterrupt):
            pass
        return DDPResult(st.cur.X, st.cur.V, gains, status, message, st.it,
                         time.perf_counter() - t0, hist, st.w)

    def _iterate(self, st: _State, log: Callable[[float], None]) -> tuple[str, str] | None:
        """One backward pass and line search, updating ``st``; (status, message) at the end."""
        s = self.settings
        try:
            K, d, dv1, dv2 = self.backward(st.cur.X, st.cur.V, st.w, st.mu)
        except NotPositiveDefinite:
            st.mu = reg_increase(st.mu, s)
            if st.mu > s.reg_max:
                return "failed", "Q_uu stays indefinite up to reg_max"
            return None
        cost = st.cur.cost
        alpha, trial, st.trials = self.line_search(st.cur, K, d, dv1, dv2, st.w)
        if trial is not None and s.max_alpha > 1:
            alpha, trial, more = self.lengthen(st.cur, K, d, dv1, dv2, st.w, alpha, trial)
            st.trials += more
        mu_used = st.mu
        rel = None
        if trial is not None:
            rel = (cost - trial.cost) / max(1e-12, abs(cost))
            st.cur, st.it = trial, st.it + 1
            st.mu = reg_after_step(st.mu, alpha, s)
            log(alpha)
        last = last_stage(self._omega(st.w), self.barrier)
        done = stage_converged(dv1, cost, rel, s, last)
        if self.barrier.schedule == "interior":
            done = centered(dv1, self._omega(st.w), self.barrier, last)
        if done:
            lower = undamp(mu_used, s)
            if lower is not None:
                st.mu = lower
                return None
        elif trial is None:
            st.mu = reg_increase(st.mu, s)
            if st.mu > s.reg_max:
                return "failed", "no descent step found up to reg_max"
            return None
        if not done:
            return None
        st.stages += 1
        goal_met = self._goal_step(st)
        if last and goal_met and self._hold(st):
            return None
        if last and goal_met:
            msg = "converged: cost change and expected decrease below tol"
            if st.holds:
                msg += (f", every row above delta = {self._delta(st.w):.3g} after {st.holds} "
                        "hold stage(s)")
            if self.goal_rows:
                msg += f", goal rows below solver.ddp.goal_tol = {s.goal_tol:g}"
            return "converged", msg
        if not last:
            omega, delta = shrink_barrier(self._omega(st.w), self._delta(st.w), self.barrier)
            st.w = st.w.copy()
            st.w[self.prob.layout.slots["omega"]] = omega
            st.w[self.prob.layout.slots["delta"]] = delta
        st.cur = self.open_loop(self.prob.z0, st.cur.V, st.w)
        return None

    def _hold(self, st: _State) -> bool:
        """``barrier.hold``: while a row of the converged plan is below delta (the relaxed
        region, where a plan may ride past a planning bound), shrink delta alone and go on
        from the same controls; False when every row is at least delta (the plan is then a
        point of the exact log barrier and keeps every planning bound) or no stage is left."""
        b = self.barrier
        delta = self._delta(st.w)
        if not b.hold or st.holds >= b.hold_stages or st.cur.gmin >= delta:
            return False
        st.w = st.w.copy()
        st.w[self.prob.layout.slots["delta"]] = delta * b.hold_factor
        st.holds += 1
        st.cur = self.open_loop(self.prob.z0, st.cur.V, st.w)
        return True

    @property
    def goal_rows(self) -> bool:
        """Does the problem carry the goal as constraint rows (``task.goal_constraint``)?"""
        return "goal_lam" in self.prob.layout.slots

    def goal_residual(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The goal rows c(x_N) of a trajectory (empty without ``task.goal_constraint``)."""
        if not self.goal_rows:
            return np.zeros(0)
        return np.asarray(self.prob.symbolic["goal"](X[-1], w)).ravel()

    def _goal_step(self, st: _State) -> bool:
        """At a stage's end: True when the goal rows are met (or absent); else the augmented
        Lagrangian's multiplier (and penalty) update of ``goal_update`` in ``st.w``."""
        if not self.goal_rows:
            return True
        s, L = self.settings, self.prob.layout.slots
        c = self.goal_residual(st.cur.X, st.w)
        size = float(np.max(np.abs(c)))
        if size <= s.goal_tol:
            return True
        lam, rho = goal_update(st.w[L["goal_lam"]], float(st.w[L["goal_rho"]][0]), c,
                               st.goal_prev, s)
        st.goal_prev = size
        st.w = st.w.copy()
        st.w[L["goal_lam"]], st.w[L["goal_rho"]] = lam, rho
        return False

    def lengthen(self, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float, dv2: float,
                 w: np.ndarray, alpha: float, trial: Iterate) -> tuple[float, Iterate, int]:
        """(alpha, trial, extra rollouts): the accepted step lengthened while ``extrapolate``
        asks for a longer one and its rollout is finite with a lower cost."""
        n = 0
        while (a := extrapolate(alpha, cur.cost - trial.cost, dv1, dv2, self.settings)):
            longer = self.rollout(cur.X, cur.V, K, d, a, w)
            n += 1
            if not longer.cost < trial.cost:  # also not finite
                break
            alpha, trial = a, longer
        return alpha, trial, n

    def line_search(self, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float, dv2: float,
                     w: np.ndarray) -> tuple[float, Iterate | None, int]:
        """(alpha, the accepted trial or None, rollouts made): the first alpha whose rollout
        is finite and passes ``step_accepted``. ``paper``: alpha of (1, 0.05, 0.0025);
        ``backtracking``: alpha = 1, 1/2, 1/4, ... down to 2^-9."""
        s = self.settings
        alphas = PAPER_ALPHAS if s.line_search == "paper" else BACKTRACK_ALPHAS
        for n, a in enumerate(alphas, start=1):
            trial = self.rollout(cur.X, cur.V, K, d, a, w)
            if not np.isfinite(trial.cost):
                continue
            if step_accepted(cur.cost - trial.cost, a, dv1, dv2, s.line_search, s.armijo):
                return a, trial, n
        return 0.0, None, len(alphas)


def solve(problem: Problem, variant: str | None = None,
          progress: Callable[[dict], None] | None = None) -> Run:
    """The DDP backend: ``variant`` is the barrier schedule (``fixed`` = ``paper`` | ``shrink``
    | ``interior``; default the scenario's). With clearance kept for parts beside the
    payload, a payload-only solve warm-starts the full one (unless ``solver.ddp.warm_start``
    is false; then, with ``retry_warm``, only when the direct solve's plan violates a hard
    constraint: the retry's plan is kept when it keeps every hard constraint or violates
    fewer, and the reported iterations and solve time are those of both solves)."""
    sc = problem.scenario
    barrier = sc.barrier if variant is None else sc.barrier.model_copy(
        update={"schedule": variant})
    t0 = time.perf_counter()
    solver = DDPSolver(problem, sc.solver.ddp, barrier)
    warm = None
    if problem.whole_crane and sc.solver.ddp.warm_start:
        # clearance of the cable and the booms is hard to reach from the holding controls:
        # plan with the payload's clearance alone first (the paper's problem), then the rest
        warm = DDPSolver(build_problem(sc, payload_only=True), sc.solver.ddp,
                         warm_barrier(barrier))
    setup = problem.setup_time_s + time.perf_counter() - t0
    res = _solve_warm(solver, warm, progress)
    run = _run_of(problem, res, setup, barrier)
    if warm is None and problem.whole_crane and sc.solver.ddp.retry_warm and \
            not run.feasible and res.status != "interrupted":
        # the direct solve can end in a plan that breaks a bound (a local minimum of the
        # relaxed barrier): the payload-only warm start finds another (executable scenario,
        # spheres moved by up to 0.3 m: 60 of 60 plans feasible against 44 of 60, docs/execution.md)
        t1 = time.perf_counter()
        warm = DDPSolver(build_problem(sc, payload_only=True), sc.solver.ddp,
                         warm_barrier(barrier))
        run.setup_time_s = setup = setup + time.perf_counter() - t1
        again = _solve_warm(solver, warm, progress)
        its, took = again.iterations, again.solve_time_s
        if again.status != "interrupted":
            retry = _run_of(problem, _chained(res, again, (
                f"; retried from the payload-only warm start after {res.iterations} "
                f"iterations of a plan that violated: {run.violations[0]}")), setup, barrier)
            if retry.feasible or len(retry.violations) < len(run.violations):
                return retry
        outcome = "was interrupted" if again.status == "interrupted" else "did no better"
        run.solve_time_s += took
        run.message += (f"; a retry from the payload-only warm start ({its} iterations, "
                        f"{took:.3f} s) {outcome}")
    return run


def warm_barrier(barrier: Barrier) -> Barrier:
    """The barrier of a payload-only warm start: the solve's own, but ``shrink`` for the
    ``interior`` schedule (the warm start only gives the full solve its first trajectory;
    the full solve starts again at the first omega)."""
    if barrier.schedule == "interior":
        return barrier.model_copy(update={"schedule": "shrink"})
    return barrier


def _chained(first: DDPResult, then: DDPResult, note: str) -> DDPResult:
    """``then`` as the continuation of ``first``: their iterations, solve times and histories
    (``first``'s, then ``then``'s after its start row) summed, ``note`` added to its
    message."""
    then.iterations += first.iterations
    then.solve_time_s += first.solve_time_s
    then.history = {k: first.history[k] + then.history[k][1:] for k in then.history}
    then.message += note
    return then


def _run_of(problem: Problem, res: DDPResult, setup: float, barrier: Barrier) -> Run:
    """The backend's Run of a DDP result (the plan in physical units, its gains, its checks)."""
    X, U = problem.controls(res.X, res.V)
    gains = None if res.K is None else problem.physical_gains(res.K)
    run = make_run(problem, "ddp", f"baumgarte-{problem.dynamics_tag}", X, U,
                   status=res.status, message=res.message, iterations=res.iterations,
                   solve_time_s=res.solve_time_s, setup_time_s=setup, history=res.history,
                   gains=gains)
    run.metrics["barrier_schedule_shrink"] = float(barrier.schedule == "shrink")
    if res.w is not None and np.all(np.isfinite(res.X)) and np.all(np.isfinite(res.V)):
        run.metrics.update(kkt_residual(problem, res.X, res.V, res.w).metrics())
    return run


def _solve_warm(solver: DDPSolver, warm: DDPSolver | None,
                progress: Callable[[dict], None] | None) -> DDPResult:
    """``solver.solve``, started from the solution of ``warm`` (one history, summed counts)."""
    if warm is None:
        return solver.solve(progress=progress)
    first = warm.solve(progress=progress)
    if first.status == "interrupted":
        return first
    return _chained(first, solver.solve(V0=first.V, progress=progress),
                    f" (warm start: {first.iterations} iterations with the payload alone)")
