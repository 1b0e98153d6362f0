"""The stage and terminal functions of a problem as CasADi SX graphs (paper Sec. 3.2): the cost
(eq. 10), every planned constraint's rows, their relaxed barriers (eqs. 16-17) with the
Gauss-Newton Hessian, the goal rows, and what the generated code depends on (``code_key``).
``kbplan.ocp.problem.Problem.symbolic`` and ``base_symbolic`` call ``build_symbolic``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.model import dynamics
from kbplan.ocp.barrier_terms import barrier_duals, barrier_terms, gauss_newton_curvature
from kbplan.ocp.constraints import Constraint, Obstacle, SymContext
from kbplan.ocp.layout import GOAL_ROWS, CodeSource, Layout

#: where within a stage [t_k, t_k + dt] the rows of sub-sampled constraints (obstacles) are
#: also imposed, as fractions of dt: on q(tau) = q_k + tau dt q'_k, the very path of explicit
#: Euler between the nodes (the motion the verification resamples)
SUBSAMPLES = (0.0, 0.5)


def constraint_rows(prob: CodeSource, ctxs: list[SymContext], w: ca.SX, terminal: bool,
                    layout: Layout, obstacles: bool = True
                    ) -> tuple[list[ca.SX], list[bool]]:
    """The planned rows of every constraint (``obstacles`` False: but the obstacles) at one
    stage (or the terminal one), in order, and whether the barrier saturates each; ``ctxs``
    the stage's node and its sub-samples, ``w`` of ``layout``."""
    rows: list[ca.SX] = []
    sat: list[bool] = []
    for i, c in enumerate(prob.constraints):
        if not c.planned or (terminal and not c.terminal):
            continue
        if not obstacles and isinstance(c, Obstacle):
            continue
        for ctx in (ctxs if c.subsampled and not terminal else ctxs[:1]):
            r = c.rows(ctx, layout.sym(w, f"c{i}"))
            rows += r
            sat += [c.saturate] * len(r)
    return rows, sat


def stage_contexts(x: ca.SX, v: ca.SX | None, u: ca.SX | None, t: ca.SX,
                   W: Callable[[str], ca.SX], rate: ca.SX | None = None) -> list[SymContext]:
    """The contexts of one stage's rows: the node, then each sub-sample (``SUBSAMPLES``) on
    q(tau) = q_k + tau dt q'_k; ``x`` the full state (its first 20 entries the crane's),
    ``W`` the named slots of w (``p``, ``dt`` and whatever the rows read)."""
    d = dynamics()
    kin_payload = ca.Function("pay", [d.q, d.p], [d.kin.payload, d.kin.tip])
    pay, tip = kin_payload(x[sym.Q_PART], W("p"))
    kin_points = ca.Function("points", [d.q, d.p], list(d.kin.points.values()))

    def points_at(q: ca.SX, known: dict[str, ca.SX]) -> Callable[[str], ca.SX]:
        cache: dict[str, ca.SX] = {}

        def point(name: str) -> ca.SX:
            if name in known:
                return known[name]
            if not cache:
                cache.update(zip(d.kin.points, kin_points(q, W("p")), strict=True))
            return cache[name]
        return point

    ctxs = [SymContext(x, v, u, t, W, points_at(x[sym.Q_PART], {"payload": pay, "tip": tip}),
                       rate)]
    for tau in SUBSAMPLES[1:]:
        q_tau = x[sym.Q_PART] + tau * W("dt") * x[sym.QD_PART]
        ctxs.append(SymContext(x, v, u, t + tau * W("dt"), W, points_at(q_tau, {}), rate))
    return ctxs


@dataclass
class _Symbols:
    """The inputs of the stage functions and what the terms read of them."""

    zp: ca.SX  # the planner's state, with foh also the normalized controls
    v: ca.SX  # normalized controls (foh: rates): every backend's decision
    w: ca.SX
    t: ca.SX  # the stage time k dt, s
    W: Callable[[str], ca.SX]  # the named slots of w
    x: ca.SX  # the full state (zp unless in reduced coordinates: then x = E(x_r))
    vu: ca.SX  # the normalized controls (foh: at the node)
    u: ca.SX  # the physical controls
    rate: ca.SX | None  # foh: the physical rates


def _symbols(prob: CodeSource, L: Layout) -> _Symbols:
    zp = ca.SX.sym("x", prob.nx)
    v = ca.SX.sym("v", sym.NU)
    w = ca.SX.sym("w", L.n)
    t = ca.SX.sym("t")
    W = lambda n: L.sym(w, n)  # noqa: E731
    # every term on the full state, differentiated with respect to the planner's state zp
    x = prob.full_state_sx(zp, W("p"))
    rate = None
    if prob.foh:
        vu = x[sym.NX:]  # the normalized controls at the node
        u = vu * W("u_scale")
        rate = v * ca.DM(prob.v_scale)
    else:
        vu = v
        u = v * W("u_scale")
    return _Symbols(zp, v, w, t, W, x, vu, u, rate)


def _costs(prob: CodeSource, L: Layout, s: _Symbols) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(stage cost of the state, of the controls, terminal cost) of objective (10), or of the
    smooth preset and the rates."""
    W, x, v = s.W, s.x, s.v
    ex = x[:sym.NX] - W("xd")
    cost_x = ca.dot(W("Q") * ex, ex)
    cost_f = ca.dot(W("Qf") * ex, ex)
    if "cost_dt" in L.slots:  # the smooth preset and the rates: a time integral (dt) or not (1)
        eu = s.vu - W("v_ref")
        cost_x = W("cost_dt") * (cost_x + ca.dot(W("R") * eu, eu) + ca.dot(W("R_rate") * v, v))
        cost_u = 0
        if prob.foh:  # the forces at the end hold the payload at the goal
            eg = x[sym.NX:] - W("u_goal")
            cost_f = cost_f + W("Qf_u") * ca.dot(eg, eg)
    else:
        cost_u = ca.dot(W("R") * v, v)
    return cost_x, cost_u, cost_f


def _goal_rows(s: _Symbols, payload: ca.SX) -> ca.SX:
    """The goal rows: payload at the goal, sway and independent rates zero (at rest)."""
    W, x = s.W, s.x
    xd = W("xd")
    dyn = dynamics()
    pay_d = ca.Function("pay", [dyn.q, dyn.p], [dyn.kin.payload])(xd[sym.Q_PART], W("p"))
    vel = [sym.NQ + i for i in sym.Q_INDEPENDENT]
    goal_c = ca.vertcat(payload - pay_d, x[sym.SWAY_ANGLES] - xd[sym.SWAY_ANGLES],
                        x[vel] - xd[vel])
    assert goal_c.shape[0] == GOAL_ROWS
    return goal_c


def _gn_derivs(base: ca.SX, bsum: ca.SX, gs: ca.SX, vars_: ca.SX, omega: ca.SX,
               delta: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Gradient and Gauss-Newton Hessian: exact for the quadratic part, b'' g_z g_z^T."""
    val = base + bsum
    grad = ca.gradient(val, vars_)
    H = ca.hessian(base, vars_)[0] + gauss_newton_curvature(gs, vars_, omega, delta)
    return val, grad, H


def build_symbolic(prob: CodeSource, layout: Layout | None = None,
                   obstacles: bool = True) -> dict[str, ca.Function]:
    """The stage and terminal functions of ``prob`` on w of ``layout`` (default the
    problem's); ``obstacles`` False: without the obstacles' rows (the base the obstacle
    terms of ``kbplan.ocp.obstacle_code`` are added to)."""
    L = prob.layout if layout is None else layout
    s = _symbols(prob, L)
    zp, v, w, t, W, x, u = s.zp, s.v, s.w, s.t, s.W, s.x, s.u
    cost_x, cost_u, cost_f = _costs(prob, L, s)

    ctxs = stage_contexts(x, v, u, t, W, s.rate)
    g_rows, g_sat = constraint_rows(prob, ctxs, w, False, L, obstacles)
    gf_rows, gf_sat = constraint_rows(prob, [SymContext(
        x, None, u if prob.foh else None, t, W, ctxs[0].point)], w, True, L, obstacles)
    g_all = ca.vertcat(*g_rows)
    g_state = ca.vertcat(*gf_rows)
    omega, delta = W("omega"), W("delta")

    b_stage, gsat = barrier_terms(g_rows, g_sat, omega, delta)
    b_term, gsat_f = barrier_terms(gf_rows, gf_sat, omega, delta)
    goal_c = _goal_rows(s, ctxs[0].point("payload"))

    z = ca.vertcat(zp, v)
    lval, lgrad, lH = _gn_derivs(cost_x + cost_u, b_stage, gsat, z, omega, delta)
    nx = prob.nx
    stage_derivs = ca.Function(
        "stage_derivs", [zp, v, w, t],
        [ca.densify(e) for e in (lval, lgrad[:nx], lgrad[nx:], lH[:nx, :nx], lH[nx:, nx:],
                                 lH[nx:, :nx])],
        ["x", "v", "w", "t"], ["l", "lx", "lu", "lxx", "luu", "lux"])
    fval, fgrad, fH = _gn_derivs(cost_f, b_term, gsat_f, zp, omega, delta)
    if "goal_lam" in L.slots:  # lam^T c + rho / 2 |c|^2, Gauss-Newton Hessian rho J^T J
        lam, rho = W("goal_lam"), W("goal_rho")
        al = ca.dot(lam, goal_c) + rho / 2 * ca.dot(goal_c, goal_c)
        Jc = ca.jacobian(goal_c, zp)
        fval, fgrad, fH = fval + al, fgrad + ca.gradient(al, zp), fH + rho * (Jc.T @ Jc)
    xvwt, xwt = ["x", "v", "w", "t"], ["x", "w", "t"]
    out = {
        "stage_derivs": stage_derivs,
        "terminal_derivs": ca.Function("terminal_derivs", [zp, w, t],
                                       [fval, fgrad, ca.densify(fH)], xwt,
                                       ["lf", "lfx", "lfxx"]),
        "stage": ca.Function("stage", [zp, v, w, t], [lval, cost_x + cost_u], xvwt,
                             ["l", "l_nobarrier"]),
        "terminal": ca.Function("terminal", [zp, w, t], [fval, cost_f], xwt,
                                ["lf", "lf_nobarrier"]),
        "g": ca.Function("g", [zp, v, w, t], [g_all], xvwt, ["g"]),
        "g_state": ca.Function("g_state", [zp, w, t], [g_state], xwt, ["g"]),
        # for the KKT residual (kbplan.ocp.kkt): every row with its dual estimate
        "g_lam": ca.Function("g_lam", [zp, v, w, t],
                             [g_all, barrier_duals(g_rows, g_sat, omega, delta)], xvwt,
                             ["g", "lam"]),
        "g_state_lam": ca.Function("g_state_lam", [zp, w, t],
                                   [g_state, barrier_duals(gf_rows, gf_sat, omega, delta)], xwt,
                                   ["g", "lam"]),
        "goal": ca.Function("goal", [zp, w], [goal_c], ["x", "w"], ["c"]),
    }
    for f in out.values():
        assert not f.has_free()
    return out


def constraint_key(c: Constraint) -> tuple:
    """What the generated code of one constraint's rows depends on."""
    k: tuple = (type(c).__name__, c.structure(), c.planned, c.terminal, c.subsampled,
                c.saturate, c.params().size)
    if isinstance(c, Obstacle):
        k += (type(c.shape).__name__, c.shape.structure(), tuple(c.kept),
              tuple((c.parts[n].a, c.parts[n].b, c.pieces[n]) for n in c.kept))
    return k


def code_key(prob: CodeSource, constraints: list[Constraint], layout: Layout) -> tuple:
    """What the generated code of ``constraints`` on w of ``layout`` depends on
    (``Problem.code_key``)."""
    cons = tuple(constraint_key(c) for c in constraints)
    slots = tuple((n, s.start, s.stop) for n, s in layout.slots.items())
    rate = tuple(np.asarray(prob.v_scale, dtype=float).tolist()) if prob.foh else None
    key = (prob.hold, prob.nx, slots, cons, SUBSAMPLES, rate)
    return key + (("reduced",) if prob.reduced else ())
