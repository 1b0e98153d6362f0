"""The compiled, horizon-mapped functions of the DDP solver: one call for all derivatives
and the backward pass (``iteration_function``), one per line-search trial
(``rollout_function``). Forward pass: v_k = v_bar_k + K_k (x_k - x_bar_k) + alpha d_k, rolled
out in one compiled call per alpha."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.model import dynamics
from kbplan.ocp.problem import Problem
from kbplan.solvers.backward import backward_step
from kbplan.solvers.buffered import Buffered


def wrapper_key(prob: Problem, kind: str, threads: int = 1) -> tuple:
    """Everything a horizon wrapper depends on: the generated code's key, the integrator, the
    horizon and its dt, and the numbers it holds as constants (the step's constants, the
    decision scale). The crane's parameters are not among them: both wrappers take them from
    w."""
    f = lambda a: tuple(np.asarray(a, dtype=float).ravel().tolist())  # noqa: E731
    return (kind, prob.code_key, prob.dynamics_tag, prob.N, prob.dt, threads,
            f(prob.step_c), f(prob.v_scale))


def wrapped(prob: Problem, kind: str, threads: int,
             build: Callable[[], ca.Function]) -> Buffered:
    """A solver's own buffers around the process's wrapper for ``prob`` (an MX function around
    the compiled pieces, built once per :func:`wrapper_key`: building one, a mapaccum over N,
    costs more than a short solve)."""
    return Buffered(remembered("ddp_wrapper", wrapper_key(prob, kind, threads), build))


def iteration_function(prob: Problem, threads: int = 1) -> Buffered:
    """``iteration_casadi`` in its own buffers (the function built once per wrapper key)."""
    return wrapped(prob, "iteration", threads, lambda: iteration_casadi(prob, threads))


def iteration_casadi(prob: Problem, threads: int = 1) -> ca.Function:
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


def rollout_step_library(prob: Problem) -> dict[str, ca.Function]:
    """The compiled feedback step and terminal info of ``rollout_function`` (independent of
    N: built once per problem structure, ``code_key``, and shared by its horizon copies)."""
    return compiled_once(prob.cache_tag(f"kbplan_roll_{prob.dynamics_tag}", base=True),
                         (prob.base_key, prob.dynamics_tag, len(prob.step_c)),
                         lambda: rollout_step_functions(prob))


def rollout_step_functions(prob: Problem) -> list[ca.Function]:
    nx, nu = prob.nx, prob.nv
    dyn = dynamics()
    sg = prob.base_symbolic  # the obstacles' terms are added by rollout_casadi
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
    q = prob.full_state_sx(x, ps)[sym.Q_PART]  # x[Q_PART] unless in reduced coordinates
    info_k = ca.vertcat(lk, lnb, ca.mmin(sg["g"](x, vv, ws, ts)), phi_norm(q, ps))
    fb = ca.Function("ddp_feedback_step", [x, xb, vb, Kk, dk, alpha, ws, ts, cs],
                     [xn, vv, info_k])
    lf, lfnb = sg["terminal"](x, ws, ts)
    tinfo = ca.Function("ddp_terminal_info", [x, ws, ts], [
        ca.vertcat(lf, lfnb, ca.mmin(sg["g_state"](x, ws, ts)), phi_norm(q, ps))])
    return [fb, tinfo]


def rollout_function(prob: Problem) -> Buffered:
    """``rollout_casadi`` in its own buffers (the function built once per wrapper key)."""
    return wrapped(prob, "rollout", 1, lambda: rollout_casadi(prob))


def rollout_casadi(prob: Problem) -> ca.Function:
    """The feedback rollout with everything the iteration log needs: one compiled C function
    per step (dynamics inlined), mapped over the horizon, one call per trial:
    (x0, Xb, Vb, K, d, alpha, w, c) -> (X_1..N, V, per-step info, terminal info)."""
    N = prob.N
    nx, nu = prob.nx, prob.nv
    if "rollout" not in prob.step_cache:
        prob.step_cache["rollout"] = rollout_step_library(prob)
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
