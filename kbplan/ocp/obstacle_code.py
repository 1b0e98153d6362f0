"""Obstacles in compiled code: one library per kind of obstacle (shape, motion, kept parts),
its numbers an input, and the stage functions of a problem assembled from the compiled cost
and bounds and these obstacle terms (``kbplan.ocp.problem.Problem.compiled``)."""

from __future__ import annotations

import hashlib

import casadi as ca

from kbplan.codegen import compiled_once
from kbplan.crane import symbolic as sym
from kbplan.ocp.barrier_terms import barrier_terms, gauss_newton_curvature
from kbplan.ocp.build import SUBSAMPLES, constraint_key, stage_contexts
from kbplan.ocp.constraints import Obstacle
from kbplan.ocp.layout import CodeSource, Layout

#: the slots of w every obstacle's rows read, in the order of the obstacle functions' input
OBSTACLE_SHARED = (("p", sym.NP), ("dt", 1), ("d_plan", 1), ("clr_scale", 1), ("omega", 1),
                   ("delta", 1))


def obstacle_key(prob: CodeSource, ob: Obstacle) -> tuple:
    """What an obstacle's compiled functions depend on: its kind (shape, motion), kept parts
    and their sampling, the planner's state (size, coordinates), the sub-samples. Not its
    numbers (place, size, radii: inputs), nor its name or place in the list."""
    return (constraint_key(ob), prob.nx, prob.coordinates, SUBSAMPLES)


def obstacle_functions(prob: CodeSource, ob: Obstacle) -> list[ca.Function]:
    """The barrier terms of one obstacle at one stage, on (z, shared, prm, t): z the
    planner's state, ``shared`` the numbers of ``OBSTACLE_SHARED``, ``prm`` the obstacle's
    ``params()``, t the stage time:

    * ``obst_derivs`` -> (l, l_z, l_zz): the sum of the barriers of its saturated rows, its
      gradient and the Gauss-Newton Hessian of the barriers (the rows do not depend on the
      decisions);
    * ``obst_value`` -> (l, min of the rows) for the rollout's log;
    * ``obst_g`` -> the unsaturated rows (Ipopt's and the reports' g)."""
    z = ca.SX.sym("x", prob.nx)
    L = Layout()
    for name, size in OBSTACLE_SHARED:
        L.add(name, size)
    sh = ca.SX.sym("shared", L.n)
    prm = ca.SX.sym("prm", ob.params().size)
    t = ca.SX.sym("t")
    W = lambda n: L.sym(sh, n)  # noqa: E731
    x = prob.full_state_sx(z, W("p"))
    rows: list[ca.SX] = []
    for ctx in stage_contexts(x, None, None, t, W):
        rows += ob.rows(ctx, prm)
    b, gs = barrier_terms(rows, [ob.saturate] * len(rows), W("omega"), W("delta"))
    g = ca.vertcat(*rows)
    grad = ca.gradient(b, z)
    H = gauss_newton_curvature(gs, z, W("omega"), W("delta"))
    names = ["x", "shared", "prm", "t"]
    return [ca.Function("obst_derivs", [z, sh, prm, t], [b, grad, ca.densify(H)], names,
                        ["l", "lx", "lxx"]),
            ca.Function("obst_value", [z, sh, prm, t], [b, ca.mmin(g)], names,
                        ["l", "gmin"]),
            ca.Function("obst_g", [z, sh, prm, t], [g], names, ["g"])]


def obstacle_tag(prob: CodeSource, ob: Obstacle) -> str:
    """The readable name of an obstacle kind's library: shape and motion, hold, coordinates
    and a digest of ``obstacle_key`` (``kbplan.codegen.describe`` reads the first two)."""
    digest = hashlib.sha1(repr(obstacle_key(prob, ob)).encode()).hexdigest()[:8]
    return f"kbplan_obst_{ob.shape.structure()}_{prob.hold}_{prob.coordinates}_{digest}"


def compiled_obstacle(prob: CodeSource, ob: Obstacle) -> dict[str, ca.Function]:
    """:func:`obstacle_functions` of an obstacle's kind, compiled once (any obstacle of the
    same kind, anywhere, of any size, in any task, shares the library)."""
    return compiled_once(obstacle_tag(prob, ob), obstacle_key(prob, ob),
                         lambda: obstacle_functions(prob, ob))


def assemble(prob: CodeSource, base: dict[str, ca.Function],
              terms: list[tuple[dict[str, ca.Function], slice]]) -> dict[str, ca.Function]:
    """The stage and terminal functions of ``prob`` (signatures of ``build_symbolic``'s)
    from the compiled base (on the prefix of w of ``base_layout``) and obstacle terms."""
    if not terms and prob.base_layout.n == prob.layout.n:
        return {k: base[k] for k in ("stage_derivs", "terminal_derivs", "stage", "terminal",
                                     "g", "g_state")}
    nb = prob.base_layout.n
    z = ca.MX.sym("x", prob.nx)
    v = ca.MX.sym("v", sym.NU)
    w = ca.MX.sym("w", prob.layout.n)
    t = ca.MX.sym("t")
    wb = w[:nb]
    sh = prob.shared_sym(w)
    l, lx, lu, lxx, luu, lux = base["stage_derivs"](z, v, wb, t)
    lv, lnb = base["stage"](z, v, wb, t)
    g = [base["g"](z, v, wb, t)]
    for fs, sl in terms:
        prm = w[sl]
        ol, olx, olxx = fs["obst_derivs"](z, sh, prm, t)
        l, lx, lxx = l + ol, lx + olx, lxx + olxx
        lv = lv + fs["obst_value"](z, sh, prm, t)[0]
        g.append(fs["obst_g"](z, sh, prm, t))
    stage_derivs = ca.Function("stage_derivs", [z, v, w, t], [l, lx, lu, lxx, luu, lux],
                               ["x", "v", "w", "t"], ["l", "lx", "lu", "lxx", "luu", "lux"])
    stage = ca.Function("stage", [z, v, w, t], [lv, lnb], ["x", "v", "w", "t"],
                        ["l", "l_nobarrier"])
    gf = ca.Function("g", [z, v, w, t], [ca.vertcat(*g)], ["x", "v", "w", "t"], ["g"])
    out = {"stage_derivs": stage_derivs, "stage": stage, "g": gf}
    for name, ins, outs in (("terminal_derivs", ["x", "w", "t"], ["lf", "lfx", "lfxx"]),
                            ("terminal", ["x", "w", "t"], ["lf", "lf_nobarrier"]),
                            ("g_state", ["x", "w", "t"], ["g"])):
        res = base[name](z, wb, t)
        res = list(res) if isinstance(res, (list, tuple)) else [res]
        out[name] = ca.Function(name, [z, w, t], res, ins, outs)
    return out
