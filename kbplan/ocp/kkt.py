"""The KKT residual of a plan for the hard-constrained problem (objective (10), no barrier).

The stated problem, in the planner's variables (states z, normalized decisions v)::

    min  sum_k l(z_k, v_k) + l_f(z_N)
    s.t. z_{k+1} = f(z_k, v_k),   g(z_k, v_k) >= 0,   g_f(z_N) >= 0,   [c(z_N) = 0]

with l, l_f objective (10) without barrier, g the hard rows (bounds, obstacles: the clearance
itself, unsaturated) and c the goal rows of ``task.goal_constraint``. Its Lagrangian is
L = J - sum lam^T g - lam_f^T g_f + nu^T c + sum p_{k+1}^T (f(z_k, v_k) - z_{k+1}).

The multipliers are estimated from the plan and the barrier it was solved with, not taken from
the solver: lam_j = -b'(s(g_j)) s'(g_j) (the dual estimate of the relaxed log barrier b with
omega, delta of ``w``; s the saturation of the row, if any), nu = lam_goal + rho c (the
augmented Lagrangian's first-order estimate). The costates follow from the backward
recursion of dL/dz_k = 0::

    p_N = l_f,z - G_f,z^T lam_f + C_z^T nu
    p_k = l_z - G_z^T lam_k + A_k^T p_{k+1}

and the residual of stationarity is dL/dv_k = l_v - G_v^T lam_k + B_k^T p_{k+1}. Reported are
its largest magnitude (stationarity), the largest |lam_j g_j| (complementarity), the largest
violation of a row, of a goal row and of the dynamics (primal infeasibility), and the most
negative multiplier (dual infeasibility; zero by construction of the barrier estimate).

For a plan of the barrier problem, dL/dv_k is the gradient of the barrier-augmented cost of
the rollout with respect to v_k (the adjoint method): the tests check it against finite
differences of that cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbplan.codegen import mapped, remembered
from kbplan.ocp.problem import Problem


@dataclass
class KKTResidual:
    """The KKT residual of one plan (each a max norm; rows in their normalized units,
    decisions normalized by their bounds)."""

    stationarity: float  # max |dL/dv_k|
    stationarity_rel: float  # the same over max(1, max |dJ/dv_k|), J's reduced gradient
    complementarity: float  # max |lam_j g_j|
    primal: float  # max(row violation, |goal row|, dynamics defect)
    dual: float  # max(0, -lam_j)
    row_violation: float  # max(0, -g_j) over every hard row
    goal: float  # max |c| (0 without task.goal_constraint)
    defect: float  # max |z_{k+1} - f(z_k, v_k)|
    grad: np.ndarray  # (N, nv): dL/dv_k

    def metrics(self) -> dict[str, float]:
        """The figures as Run metrics (``kkt_*``; stored in the HDF5 file)."""
        return {"kkt_stationarity": self.stationarity,
                "kkt_stationarity_rel": self.stationarity_rel,
                "kkt_complementarity": self.complementarity,
                "kkt_primal": self.primal, "kkt_dual": self.dual,
                "kkt_row_violation": self.row_violation, "kkt_goal": self.goal,
                "kkt_defect": self.defect}


def _functions(prob: Problem) -> dict[str, ca.Function]:
    """The per-stage pieces of the residual without the obstacles' rows, from the problem's
    symbolic functions without them (``base_symbolic``, on w's prefix of ``base_layout``;
    the obstacles' rows come from their compiled functions, :func:`_obstacle_terms`)."""
    sg = prob.base_symbolic
    nx, nv = prob.nx, prob.nv
    z, v = ca.SX.sym("z", nx), ca.SX.sym("v", nv)
    w, t = ca.SX.sym("w", prob.base_layout.n), ca.SX.sym("t")
    lnb = sg["stage"](z, v, w, t)[1]
    g, lam = sg["g_lam"](z, v, w, t)
    # the partial derivatives of l - lam^T g with lam held fixed (an input)
    lam_c = ca.SX.sym("lam", g.shape[0])
    lag = lnb - ca.dot(lam_c, g)
    stage = ca.Function("kkt_stage", [z, v, w, t, lam_c],
                        [ca.gradient(lag, z), ca.gradient(lag, v)])
    rows = ca.Function("kkt_rows", [z, v, w, t], [g, lam])
    lfnb = sg["terminal"](z, w, t)[1]
    gf, lamf = sg["g_state_lam"](z, w, t)
    lamf_c = ca.SX.sym("lamf", gf.shape[0])
    lagf = lfnb - ca.dot(lamf_c, gf)
    out = {"stage": stage, "rows": rows,
           "terminal_rows": ca.Function("kkt_terminal_rows", [z, w, t], [gf, lamf])}
    if "goal_lam" in prob.layout.slots:
        c = sg["goal"](z, w)
        W = lambda n: prob.base_layout.sym(w, n)  # noqa: E731
        nu = W("goal_lam") + W("goal_rho") * c
        nu_c = ca.SX.sym("nu", c.shape[0])  # held fixed: d(nu^T c)/dz = C_z^T nu
        lagf = lagf + ca.dot(nu_c, c)
        out["goal"] = ca.Function("kkt_goal", [z, w], [c, nu])
        out["terminal"] = ca.Function("kkt_terminal", [z, w, t, lamf_c, nu_c],
                                      [ca.gradient(lagf, z)])
    else:
        out["terminal"] = ca.Function("kkt_terminal", [z, w, t, lamf_c],
                                      [ca.gradient(lagf, z)])
    return out


def _dual_function(saturate: bool) -> ca.Function:
    """The barrier's dual estimate of one row (``barrier_duals``, the formula of the
    problem's own graphs) as a function of (g, omega, delta), built once per process."""
    from kbplan.ocp.barrier_terms import barrier_duals

    g, omega, delta = ca.SX.sym("g"), ca.SX.sym("omega"), ca.SX.sym("delta")
    return remembered("kkt_duals", saturate, lambda: ca.Function(
        "kkt_duals", [g, omega, delta], [barrier_duals([g], [saturate], omega, delta)]))


def _obstacle_terms(prob: Problem, Z: np.ndarray, w: np.ndarray, T: np.ndarray
                    ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """The planned obstacles' stage rows g (rows, N) and their dual estimates, and the sum
    of their Lagrangian terms' state gradients -G_z^T lam (nx, N): each obstacle's compiled
    barrier gradient (``obst_derivs``), which is that sum exactly (the barrier's slope is
    minus the dual estimate); no obstacle row depends on the decisions or is terminal."""
    N, L = prob.N, prob.layout
    sh = prob.shared_sym(w)
    omega, delta = L.sym(w, "omega"), L.sym(w, "delta")
    gs, lams, gz = [], [], np.zeros((prob.nx, N))
    planned = [o for o in prob.obstacles if o.planned]  # the order of obstacle_terms
    for ob, (fs, sl) in zip(planned, prob.obstacle_terms(), strict=True):
        g = np.asarray(mapped(fs["obst_g"], N)(Z[:N].T, sh, w[sl], T))
        gz += np.asarray(mapped(fs["obst_derivs"], N)(Z[:N].T, sh, w[sl], T)[1])
        duals = mapped(_dual_function(ob.saturate), g.size)(g.reshape(1, -1), omega, delta)
        gs.append(g)
        lams.append(np.asarray(duals).reshape(g.shape))
    return gs, lams, gz


def _reduced_gradient(A: np.ndarray, B: np.ndarray, gz: np.ndarray, gv: np.ndarray,
                      p: np.ndarray) -> np.ndarray:
    """dL/dv_k (N, nv) by the costate recursion from p = p_N; gz (nx, N), gv (nv, N) the
    stages' partial derivatives of the Lagrangian."""
    grad = np.empty((A.shape[0], B.shape[2]))
    for k in range(A.shape[0] - 1, -1, -1):
        grad[k] = gv[:, k] + B[k].T @ p
        p = gz[:, k] + A[k].T @ p
    return grad


def kkt_residual(prob: Problem, Z: np.ndarray, V: np.ndarray, w: np.ndarray) -> KKTResidual:
    """The KKT residual of the plan (planner states Z (N+1, nx), normalized decisions V
    (N, nv)) with the multipliers estimated from the barrier (and goal rows) of ``w``."""
    f = remembered("kkt", prob.base_key, lambda: _functions(prob))
    N = prob.N
    Z, V = np.asarray(Z, dtype=float), np.asarray(V, dtype=float)
    times = prob.stage_times()
    T = times[None, :N]
    w = np.asarray(w, dtype=float).ravel()
    wb = prob.base_part(w)
    gb, lamb = (np.asarray(a) for a in mapped(f["rows"], N)(Z[:N].T, V.T, wb, T))
    gz, gv = (np.asarray(a) for a in mapped(f["stage"], N)(Z[:N].T, V.T, wb, T, lamb))
    og, olam, ogz = _obstacle_terms(prob, Z, w, T)
    gz = gz + ogz
    g, lam = np.concatenate([gb, *og]), np.concatenate([lamb, *olam])
    gf, lamf = (np.asarray(a).ravel() for a in f["terminal_rows"](Z[N], wb, times[N]))
    goal = np.zeros(0)
    if "goal" in f:
        goal, nu = (np.asarray(a).ravel() for a in f["goal"](Z[N], wb))
        p = np.asarray(f["terminal"](Z[N], wb, times[N], lamf, nu)).ravel()
    else:
        p = np.asarray(f["terminal"](Z[N], wb, times[N], lamf)).ravel()
    nx = prob.nx
    Zn, A, B = mapped(prob.step_jac_function, N)(Z[:N].T, (V * prob.v_scale).T,
                                                 prob.model.p, prob.step_c)
    A = np.asarray(A).reshape(nx, N, nx).transpose(1, 0, 2)
    B = np.asarray(B).reshape(nx, N, -1).transpose(1, 0, 2) * prob.v_scale[None, None, :]
    grad = _reduced_gradient(A, B, gz, gv, p)
    # the objective's own reduced gradient (every multiplier zero): the scale of stationarity
    gz0, gv0 = (np.asarray(a) for a in mapped(f["stage"], N)(Z[:N].T, V.T, wb, T, 0 * lamb))
    p0 = np.asarray(f["terminal"](Z[N], wb, times[N], 0 * lamf,
                                  *([0 * nu] if "goal" in f else []))).ravel()
    scale = float(np.abs(_reduced_gradient(A, B, gz0, gv0, p0)).max()) if N else 0.0
    defect = float(np.abs(np.asarray(Zn).T - Z[1:]).max()) if N else 0.0
    g_all = np.concatenate([g.ravel(), gf])
    lam_all = np.concatenate([lam.ravel(), lamf])
    viol = float(max(0.0, -g_all.min())) if g_all.size else 0.0
    goal_err = float(np.abs(goal).max()) if goal.size else 0.0
    return KKTResidual(
        stationarity=float(np.abs(grad).max()),
        stationarity_rel=float(np.abs(grad).max()) / max(1.0, scale),
        complementarity=float(np.abs(lam_all * g_all).max()) if g_all.size else 0.0,
        primal=max(viol, goal_err, defect), dual=float(max(0.0, -lam_all.min()))
        if lam_all.size else 0.0, row_violation=viol, goal=goal_err, defect=defect, grad=grad)
