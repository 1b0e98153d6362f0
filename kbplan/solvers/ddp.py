"""Gauss-Newton DDP (iLQR) with a relaxed log barrier (paper Sec. 3.3): the solver and the
``ddp`` backend.

Problem: minimize  sum_{k<N} l(x_k, v_k) + l_f(x_N)  subject to  x_{k+1} = f(x_k, v_k),
with v the controls normalized by their bounds and l, l_f holding the barrier terms.

The pieces are modules of their own: the backward pass (``kbplan.solvers.backward``), the
compiled horizon functions (``kbplan.solvers.compiled``), the rules of the iteration (the
regularization and convergence in ``kbplan.solvers.rules``, the line search in
``kbplan.solvers.line_search``, the barrier schedule in ``kbplan.solvers.barrier``) and the
receding-horizon iteration of a replanning caller (``kbplan.solvers.iterate``). Every option
comes from the scenario schema (``DDPSettings``, ``Barrier``).

Arrays: X (N+1, 20), V (N, 4), A (N, 20, 20), B (N, 20, 4), K (N, 4, 20), d (N, 4).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Barrier, DDPSettings
from kbplan.solvers.backward import (  # noqa: F401  (re-exported: the solver's public names)
    Derivatives,
    backward_pass,
    backward_step,
    stack_blocks,
)
from kbplan.solvers.barrier import (  # noqa: F401
    centered,
    goal_update,
    last_stage,
    shrink_barrier,
)
from kbplan.solvers.buffered import Buffered
from kbplan.solvers.compiled import iteration_function, rollout_function
from kbplan.solvers.ddp_run import (  # noqa: F401  (re-exported: the backend's pieces)
    DDPResult,
    chained,
    goal_multipliers,
    goal_residual,
    run_of,
    warm_barrier,
)
from kbplan.solvers.iterate import (  # noqa: F401
    Budget,
    Iterate,
    Iteration,
    NotPositiveDefinite,
    Step,
    receding,
)
from kbplan.solvers.line_search import (  # noqa: F401
    BACKTRACK_ALPHAS,
    Trial,
    extrapolate,
    lengthen,
    search,
    step_accepted,
)
from kbplan.solvers.rules import (  # noqa: F401
    reg_after_step,
    reg_increase,
    stage_converged,
    undamp,
)

#: the former name of ``Buffered`` (kbplan.bench uses it)
_Buffered = Buffered

#: backward passes a solve may make, per iteration of ``max_iter`` (and 100 more): a pass
#: that takes no step (a regularization change, a goal update, a hold stage) counts no
#: iteration, so without this bound a loop of such passes would never end
PASSES_PER_ITERATION = 5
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
    before_hold: tuple | None = None  # (iterate, w, iteration) of the plan the hold began at
    undamped_from: float | None = None  # the regularization of a converged-looking step
    # while it is judged again at a lower one (``undamp``)
    damped_stands: bool = False  # the lower one found no step: that step's verdict stands


class DDPSolver:
    """DDP on one Problem. Holds compiled, horizon-mapped functions; no per-solve state.

    ``settings`` and ``barrier`` are the scenario's schema objects (default: the problem's,
    ``ddp_settings`` and ``barrier_settings``). Each iteration makes one call for all
    derivatives and the backward pass and one call per line-search trial, so no per-step
    Python work remains.
    """

    def __init__(self, prob: Problem, settings: DDPSettings | None = None,
                 barrier: Barrier | None = None) -> None:
        self.prob = prob
        self.settings = settings if settings is not None else prob.ddp_settings
        self.barrier = barrier if barrier is not None else prob.barrier_settings
        self.N = prob.N
        self._scale = prob.v_scale
        self.threads = self.settings.threads
        self._backward = iteration_function(prob, self.threads)
        self._roll = rollout_function(prob)

    # ----------------------------------------------------------------------------------------
    def derivatives(self, X: np.ndarray, V: np.ndarray, w: np.ndarray) -> Derivatives:
        """All derivatives along a trajectory as numpy arrays (for tests and inspection)."""
        N, c = self.N, self.prob.compiled
        p = self.prob.crane_params(w)  # the crane's parameters from w, as the solver's
        _, A, B = self.prob.step_jac_function.map(N)(X[:-1].T, (V * self._scale).T, p,
                                                     self.prob.step_c)
        nx = self.prob.nx
        times = self.prob.stage_times()
        out = c["stage_derivs"].map(N)(X[:-1].T, V.T, w, times[None, :-1])
        _, lfx, lfxx = c["terminal_derivs"](X[-1], w, times[-1])
        return Derivatives(stack_blocks(A, nx, N), stack_blocks(B, nx, N),
                           np.asarray(out[1].full()).T, np.asarray(out[2].full()).T,
                           stack_blocks(out[3], nx, N), stack_blocks(out[4], sym.NU, N),
                           stack_blocks(out[5], sym.NU, N), np.asarray(lfx.full()).ravel(),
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
        return self.prob.barrier(w)[0]

    def _delta(self, w: np.ndarray) -> float:
        return self.prob.barrier(w)[1]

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
            prob.set_goal_multipliers(w, rho=s.goal_rho)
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
        passes, most = 0, PASSES_PER_ITERATION * s.max_iter + 100
        try:
            while st.it < s.max_iter:
                if passes >= most:
                    message = (f"stopped after {passes} backward passes with {st.it} "
                               f"iterations (at most {PASSES_PER_ITERATION} per iteration "
                               f"of max_iter = {s.max_iter}, and 100)")
                    break
                passes += 1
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
        if st.before_hold is not None and st.it - st.before_hold[2] >= self.barrier.hold_max_iter:
            st.cur, st.w = st.before_hold[0], st.before_hold[1]  # the plan the hold began at
            return "converged", ("converged: cost change and expected decrease below tol; "
                                 f"barrier.hold gave up after {self.barrier.hold_max_iter} "
                                 "iterations (a row stays below delta: the plan may ride a "
                                 "planning bound by the relaxed barrier's amount)")
        one = self.step(st.cur, st.w, st.mu)
        if one.K is None and self._back_to_damped(st):
            return None
        if one.K is None:
            st.mu = reg_increase(st.mu, s)
            if st.mu > s.reg_max:
                return "failed", "Q_uu stays indefinite up to reg_max"
            return None
        cost = st.cur.cost
        alpha, trial, st.trials, dv1 = one.alpha, one.trial, one.trials, one.dv1
        mu_used = st.mu
        rel = None
        if trial is not None:
            rel = (cost - trial.cost) / max(1e-12, abs(cost))
            st.cur, st.it = trial, st.it + 1
            st.mu = reg_after_step(st.mu, alpha, s)
            st.undamped_from, st.damped_stands = None, False
            log(alpha)
        last = last_stage(self._omega(st.w), self.barrier)
        done = stage_converged(dv1, cost, rel, s, last)
        if self.barrier.schedule == "interior":
            done = centered(dv1, self._omega(st.w), self.barrier, last)
        if done:
            lower = None if st.damped_stands else undamp(mu_used, s)
            if lower is not None:
                if st.undamped_from is None:
                    st.undamped_from = mu_used
                st.mu = lower
                return None
            st.undamped_from, st.damped_stands = None, False
        elif trial is None and self._back_to_damped(st):
            return None
        elif trial is None:
            st.mu = reg_increase(st.mu, s)
            if st.mu > s.reg_max:
                return "failed", "no descent step found up to reg_max"
            return None
        if not done:
            return None
        return self._end_stage(st, last)

    def _end_stage(self, st: _State, last: bool) -> tuple[str, str] | None:
        """A barrier stage converged: the goal's multipliers, a hold stage, the solve's end
        (status, message), or the next stage (None)."""
        s = self.settings
        st.stages += 1
        goal_met = self._goal_step(st)
        if last and goal_met and self._hold(st):
            return None
        if last and goal_met:
            msg = "converged: cost change and expected decrease below tol"
            if st.holds and st.cur.gmin >= self._delta(st.w):
                msg += (f", every row above delta = {self._delta(st.w):.3g} after {st.holds} "
                        "hold stage(s)")
            elif st.holds:
                msg += (f"; after {st.holds} hold stage(s) a row is still below delta = "
                        f"{self._delta(st.w):.3g}")
            if self.goal_rows:
                msg += f", goal rows below solver.ddp.goal_tol = {s.goal_tol:g}"
            return "converged", msg
        if not last:
            omega, delta = shrink_barrier(self._omega(st.w), self._delta(st.w), self.barrier)
            st.w = st.w.copy()
            self.prob.set_barrier(st.w, omega, delta)
        st.cur = self.open_loop(self.prob.z0, st.cur.V, st.w)
        return None

    @staticmethod
    def _back_to_damped(st: _State) -> bool:
        """After ``undamp``: when the lower regularization finds no step (Q_uu indefinite,
        or no descent) where a damped step looked converged, go back to that step's
        regularization and let its verdict stand (True); raising mu again would only repeat
        that step and undamp it again, round and round without an iteration, for good.
        False when nothing was undamped."""
        if st.undamped_from is None:
            return False
        st.mu, st.undamped_from, st.damped_stands = st.undamped_from, None, True
        return True

    def _hold(self, st: _State) -> bool:
        """``barrier.hold``: while a row of the converged plan is below delta (the relaxed
        region, where a plan may ride past a planning bound), shrink delta alone and go on
        from the same controls; False when every row is at least delta (the plan is then a
        point of the exact log barrier and keeps every planning bound) or no stage is left."""
        b = self.barrier
        omega, delta = self.prob.barrier(st.w)
        if not b.hold or st.holds >= b.hold_stages or st.cur.gmin >= delta:
            return False
        if st.before_hold is None:
            st.before_hold = (st.cur, st.w, st.it)
        st.w = st.w.copy()
        self.prob.set_barrier(st.w, omega, delta * b.hold_factor)
        st.holds += 1
        st.cur = self.open_loop(self.prob.z0, st.cur.V, st.w)
        return True

    @property
    def goal_rows(self) -> bool:
        """Does the problem carry the goal as constraint rows (``task.goal_constraint``)?"""
        return self.prob.has_slot("goal_lam")

    def goal_residual(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The goal rows c(x_N) of a trajectory (empty without ``task.goal_constraint``)."""
        if not self.goal_rows:
            return np.zeros(0)
        return goal_residual(self.prob, X, w)

    def _goal_step(self, st: _State) -> bool:
        """At a stage's end: True when the goal rows are met (or absent); else the augmented
        Lagrangian's multiplier (and penalty) update of ``goal_update`` in ``st.w``."""
        if not self.goal_rows:
            return True
        s = self.settings
        c = self.goal_residual(st.cur.X, st.w)
        size = float(np.max(np.abs(c)))
        if size <= s.goal_tol:
            return True
        lam, rho = goal_update(*self.prob.goal_multipliers(st.w), c, st.goal_prev, s)
        st.goal_prev = size
        st.w = st.w.copy()
        self.prob.set_goal_multipliers(st.w, lam, rho)
        return False

    def line_search(self, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float, dv2: float,
                    w: np.ndarray) -> tuple[float, Iterate | None, int]:
        """``kbplan.solvers.line_search.search`` on this solver's rollouts under ``w``."""
        return search(self._trial(w), cur, K, d, dv1, dv2, self.settings)

    def lengthen(self, cur: Iterate, K: np.ndarray, d: np.ndarray, dv1: float, dv2: float,
                 w: np.ndarray, alpha: float, trial: Iterate) -> tuple[float, Iterate, int]:
        """``kbplan.solvers.line_search.lengthen`` on this solver's rollouts under ``w``."""
        return lengthen(self._trial(w), cur, K, d, dv1, dv2, self.settings, alpha, trial)

    def _trial(self, w: np.ndarray) -> Trial:
        return lambda cur, K, d, a: self.rollout(cur.X, cur.V, K, d, a, w)

    # -- the public iteration API (a caller that replans: kbplan.sim.mpc) ------------------
    def step(self, cur: Iterate, w: np.ndarray, mu: float, extend: bool = True) -> Step:
        """One backward pass at regularization ``mu`` and the line search from ``cur`` under
        ``w`` (with ``extend`` and ``max_alpha`` > 1 an accepted step is lengthened)."""
        try:
            K, d, dv1, dv2 = self.backward(cur.X, cur.V, w, mu)
        except NotPositiveDefinite:
            return Step(None)
        alpha, trial, trials = self.line_search(cur, K, d, dv1, dv2, w)
        if extend and trial is not None and self.settings.max_alpha > 1:
            alpha, trial, more = self.lengthen(cur, K, d, dv1, dv2, w, alpha, trial)
            trials += more
        return Step(K, d, dv1, dv2, alpha, trial, trials)

    def iterate(self, cur: Iterate, K: np.ndarray, w: np.ndarray, mu: float,
                budget: Budget) -> Iteration:
        """DDP iterations from ``cur`` (gains ``K``) under the fixed ``w`` within ``budget``
        (``kbplan.solvers.iterate.receding``; the line search's step as it is, not
        lengthened): the receding-horizon iteration of a controller that replans."""
        return receding(lambda c, m: self.step(c, w, m, extend=False), cur, K, mu,
                        self.settings, budget)

    def follow(self, X: np.ndarray, V: np.ndarray, K: np.ndarray, w: np.ndarray) -> Iterate:
        """The plan (X, V) rolled out from X[0] with its feedback gains ``K`` (no step)."""
        return self.rollout(X, V, K, np.zeros((len(V), sym.NU)), 0.0, w)

    def warm_start(self, x0: np.ndarray, X: np.ndarray, V: np.ndarray, K: np.ndarray,
                   w: np.ndarray) -> Iterate:
        """The warm start of a (shifted) plan from the new start ``x0``: its controls rolled
        out with its gains (v = v_bar + K (x - x_bar)), or open loop when the gains do not
        hold it (the rollout not finite)."""
        X = X.copy()
        X[0] = x0
        cur = self.follow(X, V, K, w)
        if not np.isfinite(cur.cost):
            cur = self.open_loop(x0, V, w)
        return cur


def solve(problem: Problem, variant: str | None = None,
          progress: Callable[[dict], None] | None = None) -> Run:
    """The DDP backend: ``variant`` is the barrier schedule (``fixed`` = ``paper`` | ``shrink``
    | ``interior``; default the scenario's). With clearance kept for parts beside the
    payload, a payload-only solve warm-starts the full one (unless ``solver.ddp.warm_start``
    is false; then, with ``retry_warm``, only when the direct solve's plan violates a hard
    constraint: the retry's plan is kept when it keeps every hard constraint or violates
    fewer, and the reported iterations and solve time are those of both solves)."""
    sc = problem.scenario
    barrier = problem.barrier_settings
    if variant is not None:
        barrier = barrier.model_copy(update={"schedule": variant})
    t0 = time.perf_counter()
    solver = DDPSolver(problem, problem.ddp_settings, barrier)
    warm = None
    if problem.whole_crane and problem.ddp_settings.warm_start:
        # clearance of the cable and the booms is hard to reach from the holding controls:
        # plan with the payload's clearance alone first (the paper's problem), then the rest
        warm = DDPSolver(build_problem(sc, payload_only=True), problem.ddp_settings,
                         warm_barrier(barrier))
    setup = problem.setup_time_s + time.perf_counter() - t0
    res = solve_warm(solver, warm, progress)
    run = run_of(problem, res, setup, barrier)
    if warm is None and problem.whole_crane and problem.ddp_settings.retry_warm and \
            not run.feasible and res.status != "interrupted":
        # the direct solve can end in a plan that breaks a bound (a local minimum of the
        # relaxed barrier): the payload-only warm start finds another (executable scenario,
        # spheres moved by up to 0.3 m: 60 of 60 plans feasible against 44 of 60, docs/execution.md)
        t1 = time.perf_counter()
        warm = DDPSolver(build_problem(sc, payload_only=True), problem.ddp_settings,
                         warm_barrier(barrier))
        run.setup_time_s = setup = setup + time.perf_counter() - t1
        again = solve_warm(solver, warm, progress)
        its, took = again.iterations, again.solve_time_s
        if again.status != "interrupted":
            retry = run_of(problem, chained(res, again, (
                f"; retried from the payload-only warm start after {res.iterations} "
                f"iterations of a plan that violated: {run.violations[0]}")), setup, barrier)
            if retry.feasible or len(retry.violations) < len(run.violations):
                return retry
        outcome = "was interrupted" if again.status == "interrupted" else "did no better"
        run.solve_time_s += took
        run.message += (f"; a retry from the payload-only warm start ({its} iterations, "
                        f"{took:.3f} s) {outcome}")
    return run


def solve_warm(solver: DDPSolver, warm: DDPSolver | None,
               progress: Callable[[dict], None] | None) -> DDPResult:
    """``solver.solve``, started from the solution of ``warm`` (one history, summed counts)."""
    if warm is None:
        return solver.solve(progress=progress)
    first = warm.solve(progress=progress)
    if first.status == "interrupted":
        return first
    return chained(first, solver.solve(V0=first.V, progress=progress),
                   f" (warm start: {first.iterations} iterations with the payload alone)")
