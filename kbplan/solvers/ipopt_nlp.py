"""The NLP Ipopt solves (``kbplan.solvers.ipopt``): the same optimal control problem as DDP,
in three transcriptions, with exact sparse derivatives assembled per block.


Same horizon N and step dt as DDP, the same objective (10) without barrier terms (controls
normalized, v = u / u_scale) and the same inequalities, here as hard constraints::

    min  sum_{k<N} l(x_k, v_k) + l_f(x_N)
    s.t. g(x_k, v_k) >= 0  (k < N),   g_state(x_N) >= 0,   x_0 = problem.x0,   dynamics

l, l_f are ``problem.symbolic["stage"]`` / ``["terminal"]`` output ``l_nobarrier``; g, g_state
are ``problem.symbolic["g"]`` / ``["g_state"]`` (normalized, unsaturated; the obstacle rows exist
only when the scenario's ``obstacles.avoid`` is true). The start x_0 is a constant, not a
variable. The dynamics depend on the formulation:

``dae`` (the paper's comparison): explicit Euler on the index-3 DAE (2)-(3), variables
q_k, q'_k (k = 1..N), v_k and lambda_k (k < N)::

    q_{k+1} = q_k + dt q'_k
    M(q_k) (q'_{k+1} - q'_k) / dt + Phi_q(q_k)^T lambda_k = F(q_k, q'_k) + B u_k
    Phi(q_k) = 0                                      for k = 2 .. N
    Phi_q(q_N) q'_N = 0

  Phi(q_0) = 0 is a constant row (x_0 is fixed) and Phi(q_1) is fixed as well, because
  q_1 = q_0 + dt q'_0 is; imposing either makes the constraint Jacobian rank-deficient, so the
  position constraints start at k = 2. lambda_k first acts on q_{k+2}; lambda_{N-1} would
  reach only q'_N, an extra control that could move the terminal velocity off the constraint
  manifold to lower the terminal cost. The velocity-level row at N (eq. 4) closes that gap.

``dae_index1``: the same variables, with the acceleration-level constraint (5)
Phi_q(q_k) q''_k + gamma(q_k, q'_k) = 0, q''_k = (q'_{k+1} - q'_k) / dt, for k < N in place of
(3). Position and velocity constraints hold only at the fixed start: their violation drifts.

``baumgarte``: the very discrete model DDP uses, x_{k+1} = step(x_k, v_k u_scale) (Baumgarte
(6), explicit Euler (9) or RK4 as the scenario says), variables x_k and v_k only.

Scaling (it does not change the solution): the multipliers are variables in units of
``LAMBDA_SCALE`` N; each dynamic row i is multiplied by dt / M_ii(q_0), so it reads as a velocity
change. Ipopt stops at ``tol`` (its scaled NLP error) with the unscaled constraint violation
below ``tol`` too (``constr_viol_tol``).

Derivatives: the NLP is a few kinds of blocks (first stage, stages, terminal), each an SX
function of its few local variables. The exact sparse Jacobian, gradient and Hessian of the
Lagrangian are derived per block once and mapped over the horizon in MX, then scattered into
the global sparse matrices; they are handed to nlpsol as ``jac_g``, ``grad_f`` and ``hess_lag``.
Symbolic work does not grow with N, and evaluation costs what the blocks cost (the
alternatives measured: docs/speed.md).

Start: the open-loop rollout of the holding controls (as DDP), lambda_k = multipliers(x_k, u_k)
of the Baumgarte model along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.model import basic_functions
from kbplan.errors import KbplanError
from kbplan.ocp.problem import Problem

FORMULATIONS = ("dae", "dae_index1", "baumgarte")
LAMBDA_SCALE = 1e5  # N; multipliers are optimized as lambda / LAMBDA_SCALE


def foh_refused(formulation: str) -> str:
    return (f"ipopt:{formulation} holds the controls over each interval; with task.hold: foh "
            "use ipopt:baumgarte (the planner's own model)")


@dataclass
class _Block:
    """A kind of NLP block: ``fun(y, t) -> (r, f)``, SX, with ``n`` instances.

    ``idx`` (ny, n) holds the positions in z of each instance's local variables y and ``t``
    (n,) each instance's stage time (data: moving obstacles depend on it); the rows r of
    instance j are g[base + j * nr : base + (j + 1) * nr], bounded by ``lo`` / ``hi``.
    """

    name: str
    fun: ca.Function
    idx: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    t: np.ndarray


@dataclass
class IpoptNLP:
    """One transcription, ready for ``ca.nlpsol``.

    Variables z, stage by stage: [v_0, ell_0, x_1, v_1, ell_1, x_2, .., v_{N-1}, ell_{N-1}, x_N]
    (ell only for the DAE formulations). ``nlp`` is the MX problem {x, f, g}; ``derivatives``
    are the nlpsol options ``grad_f``, ``jac_g``, ``hess_lag``, assembled from per-block SX
    derivatives (exact, sparse), so no symbolic work grows with N.
    """

    formulation: str
    nlp: dict
    derivatives: dict
    z0: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    N: int
    x0: np.ndarray
    n_lambda: int
    nx: int = sym.NX  # the planner's state size (24 with first-order hold)

    @property
    def stage_width(self) -> int:
        return sym.NU + self.n_lambda + self.nx

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(X (N+1, nx), V (N, 4) normalized, Lambda (N, 4) in N or None) from z."""
        Z = np.asarray(z, dtype=float).reshape(self.N, self.stage_width)
        nu, nl = sym.NU, self.n_lambda
        X = np.vstack([self.x0, Z[:, nu + nl:]])
        L = Z[:, nu:nu + nl] * LAMBDA_SCALE if nl else None
        return X, Z[:, :nu].copy(), L

    def pack(self, X: np.ndarray, V: np.ndarray, L: np.ndarray | None) -> np.ndarray:
        parts = [np.asarray(V, dtype=float)]
        if self.n_lambda:
            parts.append(np.asarray(L, dtype=float) / LAMBDA_SCALE)
        parts.append(np.asarray(X, dtype=float)[1:])
        return np.hstack(parts).ravel()


def _problem_functions(prob: Problem) -> tuple[ca.Function, ...]:
    """Objective (10) terms and the inequalities with w fixed: l(x, v, t), lf(x, t), g(x, v, t),
    g_state(x, t) (SX; t the stage time)."""
    s = prob.symbolic
    x, v, t = ca.SX.sym("x", prob.nx), ca.SX.sym("v", sym.NU), ca.SX.sym("t")
    w = ca.DM(prob.w)
    l = ca.Function("l", [x, v, t], [s["stage"](x, v, w, t)[1]])
    lf = ca.Function("lf", [x, t], [s["terminal"](x, w, t)[1]])
    g = ca.Function("g", [x, v, t], [s["g"](x, v, w, t)])
    gf = ca.Function("gf", [x, t], [s["g_state"](x, w, t)])
    return l, lf, g, gf


def _interval_function(prob: Problem, formulation: str) -> ca.Function:
    """Per-interval equality residuals r(x_k, x_{k+1}, v_k, ell_k) = 0 (SX)."""
    m = prob.model
    f = basic_functions()
    p = ca.DM(m.p)
    dt = prob.dt
    x, xn = ca.SX.sym("x", prob.nx), ca.SX.sym("xn", prob.nx)
    v, ell = ca.SX.sym("v", sym.NU), ca.SX.sym("ell", sym.NC)
    u = v * ca.DM(prob.v_scale)
    if formulation == "baumgarte":
        step, _ = prob.step_functions_sx
        r = xn - step(x, u, p, ca.DM(prob.step_c))
        return ca.Function("interval", [x, xn, v, ell], [r])
    if prob.reduced:
        raise KbplanError(f"ipopt:{formulation} is a transcription of the full (q, q') model "
                          "with its multipliers; with task.coordinates: reduced use "
                          "ipopt:baumgarte (the planner's own model)")
    if prob.foh:
        raise KbplanError(foh_refused(formulation))
    q, qd, qn, qdn = x[:sym.NQ], x[sym.NQ:], xn[:sym.NQ], xn[sym.NQ:]
    M = f["M"](q, p)
    G = f["phi_q"](q, p)
    qdd = (qdn - qd) / dt
    row_scale = ca.DM(dt / np.diag(m.mass_matrix(prob.x0[:sym.NQ])))
    dyn = row_scale * (M @ qdd + G.T @ (LAMBDA_SCALE * ell) - f["F"](q, qd, p)
                       - ca.DM(m.B) @ u)
    rows = [qn - q - dt * qd, dyn]
    if formulation == "dae_index1":
        rows.append(G @ qdd + f["gamma"](q, qd, p))
    return ca.Function("interval", [x, xn, v, ell], [ca.vertcat(*rows)])


def _blocks(prob: Problem, formulation: str) -> tuple[list[_Block], int]:
    """The blocks of a transcription and the number of multiplier variables per stage."""
    N, nx, nu, nc = prob.N, prob.nx, sym.NU, sym.NC
    nl = 0 if formulation == "baumgarte" else nc
    s = nu + nl + nx
    p = ca.DM(prob.model.p)
    f = basic_functions()
    l, lf, g, gf = _problem_functions(prob)
    interval = _interval_function(prob, formulation)
    n_eq = interval.size1_out(0)
    n_in = g.size1_out(0)
    iv = lambda k: k * s + np.arange(nu)  # noqa: E731
    ie = lambda k: k * s + nu + np.arange(nl)  # noqa: E731
    ix = lambda k: (k - 1) * s + nu + nl + np.arange(nx)  # noqa: E731  (k >= 1)

    x, xn = ca.SX.sym("x", nx), ca.SX.sym("xn", nx)
    v, ell = ca.SX.sym("v", nu), ca.SX.sym("ell", nl)
    tk = ca.SX.sym("t")
    ell_in = ell if nl else ca.SX.zeros(nc)
    times = prob.stage_times()

    def stage_block(name: str, ks: list[int], with_phi: bool, first: bool) -> _Block:
        xk = ca.DM(prob.z0) if first else x
        rows = [interval(xk, xn, v, ell_in)]
        lo = [np.zeros(n_eq)]
        if with_phi:
            rows.append(f["phi"](xk[:sym.NQ], p))
            lo.append(np.zeros(nc))
        rows.append(g(xk, v, tk))
        lo.append(np.zeros(n_in))
        lo = np.concatenate(lo)
        hi = np.where(np.arange(lo.size) < lo.size - n_in, 0.0, np.inf)
        y = ca.vertcat(v, ell, xn) if first else ca.vertcat(x, v, ell, xn)
        fun = ca.Function(name, [y, tk], [ca.vertcat(*rows), l(xk, v, tk)])
        idx = [np.concatenate(([] if first else [ix(k)]) + [iv(k), ie(k), ix(k + 1)])
               for k in ks]
        return _Block(name, fun, np.array(idx, dtype=int).T, lo, hi, times[ks])

    phi_from = 2 if formulation == "dae" else N + 1  # see the module docstring
    blocks = [stage_block("stage_first", [0], False, True)]
    if N > 1:
        blocks.append(stage_block("stage_nophi", list(range(1, min(phi_from, N))), False,
                                  False))
    if phi_from < N:
        blocks.append(stage_block("stage", list(range(phi_from, N)), True, False))
    blocks = [b for b in blocks if b.idx.shape[1] > 0]
    term, lo, hi = _terminal_function(prob, formulation, N >= phi_from, (f, lf, gf), x, tk, p)
    blocks.append(_Block("terminal", term, ix(N)[:, None], lo, hi, times[N:]))
    return blocks, nl


def _terminal_function(prob: Problem, formulation: str, with_phi: bool, fns: tuple,
                       x: ca.SX, tk: ca.SX, p: ca.DM) -> tuple[ca.Function, np.ndarray,
                                                               np.ndarray]:
    """The terminal block's function of (x_N, t_N): its rows (the dae formulation's Phi and
    Phi_q qd, the goal equalities of task.goal_constraint, the terminal inequalities) and the
    terminal cost; with the rows' lower and upper bounds."""
    f, lf, gf = fns
    rows = []
    if formulation == "dae":
        if with_phi:
            rows.append(f["phi"](x[:sym.NQ], p))
        rows.append(f["phi_q"](x[:sym.NQ], p) @ x[sym.NQ:])
    if "goal_lam" in prob.layout.slots:  # task.goal_constraint: the goal rows as equalities
        rows.append(prob.symbolic["goal"](x, ca.DM(prob.w)))
    n_term_eq = sum(r.shape[0] for r in rows)
    rows.append(gf(x, tk))
    n_term = sum(r.shape[0] for r in rows)
    lo = np.zeros(n_term)
    hi = np.where(np.arange(n_term) < n_term_eq, 0.0, np.inf)
    return ca.Function("terminal", [x, tk], [ca.vertcat(*rows), lf(x, tk)]), lo, hi


def _nz(A: ca.SX) -> ca.SX:
    """The structural nonzeros of A as a column, in column-major order."""
    return ca.vertcat(ca.SX(0, 1), *A.nonzeros())


def _scatter(n_out: int, targets: np.ndarray) -> ca.DM:
    """Sparse 0/1 matrix S (n_out x len(targets)): (S v)[i] = sum of v[t] with targets[t] = i."""
    t = np.asarray(targets, dtype=int)
    sp = ca.Sparsity.triplet(n_out, t.size, t.tolist(), list(range(t.size)))
    return ca.DM(sp, 1.0)


def _block_terms(b: _Block, z: ca.MX, lam_g: ca.MX, lam_f: ca.MX, base: int) -> dict:
    """One block's share of the NLP: its constraint rows and cost over all its stages, and
    the values with the (row, column) targets of its gradient, Jacobian and upper Hessian
    entries (``base``: the block's first row in g)."""
    ny, n = b.idx.shape
    nr = b.lo.size
    y = ca.SX.sym("y", ny)
    tb = ca.SX.sym("t")
    r, fb = b.fun(y, tb)
    sig = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", nr)
    J = ca.jacobian(r, y)
    gr = ca.gradient(fb, y)
    H = ca.triu(ca.hessian(sig * fb + ca.dot(lam, r), y)[0])
    F0 = ca.Function(b.name + "_g", [y, tb], [r, fb]).map(n)
    Fg = ca.Function(b.name + "_grad", [y, tb], [_nz(gr)]).map(n)
    Fj = ca.Function(b.name + "_jac", [y, tb], [_nz(J)]).map(n)
    F2 = ca.Function(b.name + "_d2", [y, lam, sig, tb], [_nz(H)]).map(n)
    Y = ca.reshape(z[b.idx.ravel(order="F").tolist()], ny, n)
    T = ca.DM(b.t).T
    Lam = ca.reshape(lam_g[base:base + nr * n], nr, n)
    rr, ff = F0(Y, T)
    out = {"g": ca.vec(rr), "f": ca.sum2(ff), "grad": None}
    if gr.nnz():
        grow = np.array(gr.sparsity().row())
        out["grad"] = (ca.vec(Fg(Y, T)), b.idx[grow, :].ravel(order="F"))
    jrow, jcol = np.array(J.sparsity().get_triplet())
    out["jac"] = (ca.vec(Fj(Y, T)),
                  (base + np.arange(n)[None, :] * nr + jrow[:, None]).ravel(order="F"),
                  b.idx[jcol, :].ravel(order="F"))
    hrow, hcol = np.array(H.sparsity().get_triplet())
    a, c = b.idx[hrow, :], b.idx[hcol, :]
    out["hess"] = (ca.vec(F2(Y, Lam, lam_f, T)), np.minimum(a, c).ravel(order="F"),
                   np.maximum(a, c).ravel(order="F"))
    return out


def _sparse(nrow: int, ncol: int, rows: list, cols: list, vals: list) -> ca.MX:
    """The nrow x ncol sparse MX matrix of the entries vals at (rows, cols) (the lists'
    parts concatenated); duplicates are summed."""
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    sp, pos = ca.Sparsity.triplet(nrow, ncol, rows.tolist(), cols.tolist(), True)
    return ca.MX(sp, _scatter(sp.nnz(), np.array(pos)) @ ca.vertcat(*vals))


def _assemble(blocks: list[_Block], nz: int) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """MX problem and exact sparse derivative functions from the blocks."""
    z = ca.MX.sym("x", nz)
    p = ca.MX.sym("p", 0, 1)
    lam_f = ca.MX.sym("lam_f")
    ng = sum(b.lo.size * b.idx.shape[1] for b in blocks)
    lam_g = ca.MX.sym("lam_g", ng)
    f_tot = 0
    g_parts, grad_vals, grad_t = [], [], []
    jac: tuple[list, list, list] = ([], [], [])  # (values, rows, columns) per block
    hess: tuple[list, list, list] = ([], [], [])
    base = 0
    for b in blocks:
        terms = _block_terms(b, z, lam_g, lam_f, base)
        g_parts.append(terms["g"])
        f_tot += terms["f"]
        if terms["grad"] is not None:
            grad_vals.append(terms["grad"][0])
            grad_t.append(terms["grad"][1])
        for parts, new in ((jac, terms["jac"]), (hess, terms["hess"])):
            for part, value in zip(parts, new, strict=True):
                part.append(value)
        base += b.lo.size * b.idx.shape[1]
    g_tot = ca.vertcat(*g_parts)
    jac_g = _sparse(ng, nz, jac[1], jac[2], jac[0])
    hess_l = _sparse(nz, nz, hess[1], hess[2], hess[0])
    grad = _scatter(nz, np.concatenate(grad_t)) @ ca.vertcat(*grad_vals)
    derivs = {
        "grad_f": ca.Function("nlp_grad_f", [z, p], [f_tot, grad], ["x", "p"],
                              ["f", "grad_f_x"]),
        "jac_g": ca.Function("nlp_jac_g", [z, p], [g_tot, jac_g], ["x", "p"],
                             ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [z, p, lam_f, lam_g], [hess_l],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }
    lbg = np.concatenate([np.tile(b.lo, b.idx.shape[1]) for b in blocks])
    ubg = np.concatenate([np.tile(b.hi, b.idx.shape[1]) for b in blocks])
    return {"x": z, "p": p, "f": f_tot, "g": g_tot}, derivs, lbg, ubg


def build_nlp(prob: Problem, formulation: str) -> IpoptNLP:
    """The NLP of one transcription (see the module docstring) with its initial guess."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation {formulation!r}: allowed {FORMULATIONS}")
    blocks, nl = _blocks(prob, formulation)
    N = prob.N
    nz = N * (sym.NU + nl + prob.nx)
    nlp, derivs, lbg, ubg = _assemble(blocks, nz)
    out = IpoptNLP(formulation, nlp, derivs, np.empty(0), lbg, ubg, N, prob.z0.copy(), nl,
                   prob.nx)
    m = prob.model
    V0 = prob.start_controls()
    X0 = prob.rollout(V0) if prob.foh else m.rollout(prob.x0, V0 * prob.u_scale)
    L0 = np.array([m.multipliers(X0[k], prob.u_hold) for k in range(N)]) if nl else None
    out.z0 = out.pack(X0, V0, L0)
    return out
