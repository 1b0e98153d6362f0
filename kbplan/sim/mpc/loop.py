"""The closed loop: every period the Estimator measures the Plant (and predicts its state one
control delay ahead), the Controller replans from there, and the plan's controls for the
next period are sent to the Plant (held, zoh; or the forces linear between the nodes through
the valve's rate bound, foh), applied one delay later. A cycle whose measured time
(measurement to command, by ``clock``) exceeds the period is an overrun: its plan is
discarded and the plant runs on with the previous plan's next control, as a real controller
would. The executed motion is judged as every executed motion (``kbplan.sim.execute.judge``),
against where the obstacles truly were, every part's clearance on the plant's 1 ms grid.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.ocp.evaluate import Run, hard_violations
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.verify import verify
from kbplan.sim.execute import Simulation, end_stop, judge
from kbplan.sim.mpc.controller import Controller
from kbplan.sim.mpc.disturbance import mpc_scenario, truth_scenario
from kbplan.sim.mpc.estimator import Estimator
from kbplan.sim.mpc.settings import Cycle, MPCRun, MPCSettings
from kbplan.sim.plant import Plant, points
from kbplan.solvers.iterate import Iterate

REPLAN_MARGIN = 0.15  # a multi-start cycle leaves this fraction of the period unused (an
# iteration's time varies with the machine's load: the period must not be overrun)


def run_mpc(problem: Problem, offline: Run, settings: MPCSettings | None = None,
            clock: Callable[[], float] = time.perf_counter,
            progress: Callable[[int, int], None] | None = None) -> MPCRun:
    """Run the closed loop on the continuous crane for the scenario's horizon; see the module
    doc. ``problem``: the offline plan's problem; ``offline``: its plan (the first warm start
    and the reference the executed motion is compared with). ``clock``: the clock that times
    each cycle (injectable for tests)."""
    s = settings or MPCSettings()
    s.validate(problem.dt)
    t_wall = time.perf_counter()
    mprob, truth, fine = controller_problems(problem, s)
    ctl = Controller(mprob, offline, s, fine)
    est = Estimator(mprob, s, s.dt, ctl.set_mass, ctl.set_cable)
    plant = Plant(mprob, s.dt, s.mass_scale, s.cable_scale, s.saturate)
    loop = ClosedLoop(problem, ctl, est, plant, clock)
    for c in range(loop.C):
        ok = loop.cycle(c)
        if progress is not None:
            progress(c + 1, loop.C)
        if not ok:
            break
    run = loop.result(truth, offline)
    run.wall_time_s = time.perf_counter() - t_wall
    run.sim.wall_time_s = run.wall_time_s
    return run


def controller_problems(problem: Problem,
                        s: MPCSettings) -> tuple[Problem, Problem, Problem | None]:
    """(the controller's problem, the problem the executed motion is judged on, the finer
    model of the short horizons or None). The controller's problem plans the disturbance
    spheres too (``mpc_scenario``) on its own copy of the crane (its payload mass is
    estimated online); the compiled pieces are made before the copies, so the solvers of
    every horizon share them. The judge's has the spheres where they truly are."""
    sc = problem.scenario
    msc = mpc_scenario(sc, s.spheres)
    if s.substeps is not None and s.substeps != sc.task.substeps:
        msc = msc.model_copy(update={"task": msc.task.model_copy(
            update={"substeps": s.substeps})})
    mprob = problem if msc is sc else build_problem(msc)
    mprob.compiled  # noqa: B018
    mprob = mprob.with_horizon(mprob.N)
    mprob.model = copy.copy(mprob.model)
    mprob.model.p = mprob.model.p.copy()
    truth = problem if not s.spheres else build_problem(
        truth_scenario(sc, s.spheres, sc.task.horizon))
    fine = None
    sub = mprob.model.substeps
    fsub = s.fine_substeps if s.fine_substeps is not None else 2 * sub
    if s.fine_nodes >= 2 and fsub != sub:
        fine = mprob.with_substeps(fsub)
    return mprob, truth, fine


class ClosedLoop:
    """The signals of one closed-loop run on the plant's grid (step h = settings.dt): the
    plant's states X, the applied controls, the commands issued (``issued[i + nd]``: the
    command issued at plant index i, i < 0 the holding controls; zoh held over step i, foh
    the force at point i, linear over each step), and the cycles."""

    def __init__(self, problem: Problem, ctl: Controller, est: Estimator, plant: Plant,
                 clock: Callable[[], float]) -> None:
        s = self.s = ctl.s
        self.ctl, self.est, self.plant, self.clock = ctl, est, plant, clock
        self.problem = problem  # its bounds: where a stroke meets its end stop
        self.prob = mprob = ctl.prob
        self.foh = mprob.foh
        h = self.h = s.dt
        self.nP = int(round(s.period / h))  # plant steps per period
        self.nd = int(round(s.delay_s / h))
        self.n_node = int(round(problem.dt / h))
        self.C = int(round(problem.scenario.task.horizon / s.period))
        self.M = self.C * self.nP
        rl = problem.rate_limits
        self.rstep = None if rl is None else np.asarray(rl, dtype=float) * h  # N per step
        u_hold = np.asarray(mprob.u_hold, dtype=float)
        self.X = np.full((self.M + 1, sym.NX), np.nan)
        self.X[0] = mprob.x0
        self.U = np.full((self.M + 1, sym.NU), np.nan)
        self.issued = np.tile(u_hold, (self.M + self.nd + 2, 1))
        self.u_cmd = u_hold.copy()  # foh: the last force commanded (the plan's node 0's)
        self.cycles: list[Cycle] = []
        self.mass_est: list[float] = []
        self.clipped = 0
        self.diverged = False
        self.stopped = ""  # why and when the plant stopped at an end stop ("" it did not)
        self.seen_before: tuple = ()
        self.unsafe_plan = False
        self.replan_left = 0
        self.holding: np.ndarray | None = None  # w of the fallback's rest while holding

    def cycle(self, c: int) -> bool:
        """Cycle c: measure, replan, send, and the plant over the period. False when the
        plant's motion diverged."""
        s, est = self.s, self.est
        tc, i0 = c * s.period, c * self.nP
        t_plan = tc + s.delay_s
        t_start = self.clock()
        xm = est.measure(self.X[i0])
        est.update(xm, self.issued[i0 - self.nP:i0 + 1])
        xs = est.ahead(xm, self.issued[i0:i0 + self.nd + 1]) if self.nd else xm
        self.mass_est.append(est.mass)
        plan, Kf, its, status, seen = self._decide(tc, t_plan, xs, t_start)
        elapsed = self.clock() - t_start
        overrun = elapsed > s.period
        self.unsafe_plan = bool(seen) and plan is not None and plan.metrics[2] > s.feasible_tol
        Z, V, status, cost, px, pu = self._outcome(t_plan, plan, Kf, status, overrun)
        self.cycles.append(Cycle(tc, t_plan, elapsed, its, status, overrun, cost, xm, xs, px,
                                 pu))
        self._issue(i0, Z, V)
        return self._advance(i0)

    def _decide(self, tc: float, t_plan: float, xs: np.ndarray, t_start: float
                ) -> tuple[Iterate | None, np.ndarray | None, int, str, tuple]:
        """The controller's plan from the (predicted) state ``xs``: (plan, gains, iterations,
        status, the disturbance spheres seen)."""
        s, ctl, mprob = self.s, self.ctl, self.prob
        zs = mprob.planner_states(xs[None, :])[0]  # xs, or its reduced coordinates
        zs = np.concatenate([zs, self.u_cmd / mprob.u_scale]) if self.foh else zs
        w = ctl.obstacle_w(tc, t_plan)
        budget = s.budget_s if s.budget_s is not None else 0.8 * s.period

        def remaining(t0: float = t_start, b: float = budget) -> float:
            return b - (self.clock() - t0)

        def deadline() -> bool:
            return remaining() < 0.0

        # the scene changed: a sphere came into view or moves differently from what it did
        seen = tuple((k, tuple(sp.velocity) if sp.speed_at(tc) > 0 else None)
                     for k, sp in enumerate(s.spheres) if tc + 1e-12 >= sp.appears_at)
        if seen != self.seen_before or self.unsafe_plan:
            self.replan_left = s.replan_cycles
        self.seen_before = seen
        if not np.all(np.isfinite(zs)):
            return None, None, 0, "failed", seen
        if self.replan_left > 0 or self.holding is not None:
            plan, Kf, its, status, is_hold = ctl.replan(
                zs, tc, t_plan, w, lambda: remaining() - REPLAN_MARGIN * s.period, self.holding)
            # holding: the rest where the crane was when it began, with this cycle's obstacles
            rest = xs if self.holding is None else mprob.goal(self.holding)
            self.holding = ctl.hold_w(rest, w) if is_hold else None
            self.replan_left -= 1
            return plan, Kf, its, status, seen
        return (*ctl.cycle(zs, t_plan, w, deadline), seen)

    def _outcome(self, t_plan: float, plan: Iterate | None, Kf: np.ndarray | None,
                 status: str, overrun: bool) -> tuple:
        """What is sent (the plan's states and decisions, or on an overrun or a failed plan
        the previous plan's next ones), the status, the cost and the plan in physical units
        (NaN when not taken)."""
        mprob, scale = self.prob, self.prob.u_scale
        N = mprob.N
        px, pu = np.full((N + 1, sym.NX), np.nan), np.full((N, sym.NU), np.nan)
        if overrun or plan is None or not np.all(np.isfinite(plan.V)):
            Z, V, _ = self.ctl.shifted(t_plan)  # the plant runs on with the previous plan
            return Z, V, "overrun" if overrun else status, math.nan, px, pu
        self.ctl.accept(t_plan, plan, Kf)
        px[:len(plan.X)] = mprob.full_states(plan.X)
        pu[:len(plan.V)] = plan.X[:len(plan.V), mprob.n_state:] * scale if self.foh \
            else plan.V * scale
        return plan.X, plan.V, status, plan.cost, px, pu

    def _issue(self, i0: int, Z: np.ndarray, V: np.ndarray) -> None:
        """The commands of this period, sent now, applied nd steps later: foh the plan's
        forces, linear between its nodes, from the last force commanded, through the valve
        (at most u_rate_max); zoh its controls, held."""
        nP, nd, n_node, scale = self.nP, self.nd, self.n_node, self.prob.u_scale
        if not self.foh:
            for j in range(nP):
                self.issued[i0 + j + nd] = V[min(j // n_node, len(V) - 1)] * scale
            return
        F = Z[:, self.prob.n_state:] * scale
        for j in range(1, nP + 1):
            k, r = divmod(j, n_node)
            k = min(k, len(F) - 1)
            target = F[k] if r == 0 or k + 1 >= len(F) else \
                F[k] + r / n_node * (F[k + 1] - F[k])
            d = target - self.u_cmd
            if self.rstep is not None:
                d = np.clip(d, -self.rstep, self.rstep)
            self.u_cmd = self.plant.clip(self.u_cmd + d)
            self.issued[i0 + j + nd] = self.u_cmd

    def _advance(self, i0: int) -> bool:
        """The plant over this period (the gusts on its payload); False when it diverged.
        The period's controls are all issued before it runs, so without gusts its steps are
        one call of the chained plant (``Plant.run``, bit for bit the steps one by one)."""
        plant, X, i1 = self.plant, self.X, i0 + self.nP
        ua = self.issued[i0:i1]
        ub = self.issued[i0 + 1:i1 + 1] if self.foh else ua
        hit = np.zeros(self.nP, dtype=bool)
        if plant.saturate:
            uc, ub = plant.clip(ua), plant.clip(ub)
            hit = np.any(uc != ua, axis=1)
            ua = uc
        if not self.s.gusts:
            X[i0 + 1:i1 + 1] = plant.run(X[i0], ua, ub)
        else:  # the gusts' force changes every step
            for j, i in enumerate(range(i0, i1)):
                f = sum((g.at(i * self.h) for g in self.s.gusts), np.zeros(3))
                X[i + 1] = plant.step(X[i], ua[j], ub[j], f)
                if not np.all(np.isfinite(X[i + 1])):
                    break
        bad = ~np.all(np.isfinite(X[i0 + 1:i1 + 1]), axis=1)
        m = int(np.argmax(bad)) + 1 if bad.any() else self.nP  # the steps applied
        # the plant has no end stops: the motion stops at the first stroke past its range,
        # as an executed plan's does (X[i0 + m] is the state past it; nothing after it)
        stop = end_stop(self.problem, X[i0 + 1:i0 + 1 + m], i0, self.h) if self.s.stop \
            else None
        if stop is not None:
            m, self.stopped = stop
            X[i0 + m + 1:] = np.nan
        self.clipped += int(hit[:m].sum())
        self.U[i0:i0 + m] = ua[:m]
        if self.stopped:
            return False
        if bad.any():  # nothing after the step that diverged is a state
            X[i0 + m:] = np.nan
            self.diverged = True
            return False
        return True

    def result(self, truth: Problem, offline: Run) -> MPCRun:
        """The run: the executed motion judged on ``truth`` (the payload's clearances on the
        plant's grid here, every part's by coal at every sample in ``judge_whole_crane``),
        every cycle and the closed loop's metrics."""
        s, X, M, est = self.s, self.X, self.M, self.est
        if not self.diverged and not self.stopped:
            self.U[M] = self.issued[M] if self.foh else self.U[M - 1]
        t = np.arange(M + 1) * self.h
        finite = np.all(np.isfinite(X), axis=1)
        payload = points("payload", np.where(finite[:, None], X[:, sym.Q_PART], 0.0),
                         self.plant.p)
        payload[~finite] = np.nan
        sim = judge(truth, offline, X, self.U, t, self.plant.p, self.n_node,
                    clearance=truth.clearance(payload, t), task_end=True,
                    goal_tolerance=s.goal_tolerance, stopped=self.stopped)
        judge_whole_crane(truth, sim, t, X)
        sim.name = s.name or s.default_name()
        sim.run_name = offline.name
        sim.hold = "foh" if self.foh else "zoh"
        sim.gains_source = "mpc"
        sim.metrics["saturated_fraction"] = self.clipped / M
        run = MPCRun(sim.name, s, sim, self.cycles, offline,
                     obstacle_names=[o.name for o in truth.obstacles])
        for k, v in run.timing().items():
            sim.metrics[k] = v
        sim.metrics["period_s"] = s.period
        for st in ("replan", "hold", "unsafe"):  # cycles of the multi-start replanning
            sim.metrics[f"{st}_cycles"] = float(sum(c.status == st for c in self.cycles))
        sim.metrics["mass_estimate_final_kg"] = self.mass_est[-1] if self.mass_est \
            else est.mass_nom
        sim.metrics["mass_true_kg"] = est.mass_nom * s.mass_scale
        if s.estimate_cable:
            sim.metrics["cable_estimate_final_m"] = est.cable
            sim.metrics["cable_true_m"] = est.cable_nom * s.cable_scale
        for cy, m_e in zip(self.cycles, self.mass_est, strict=False):
            cy.mass_estimate = m_e
        return run


def judge_whole_crane(truth: Problem, sim: Simulation, t: np.ndarray, X: np.ndarray) -> None:
    """Every part's clearance from every obstacle at its true position at every plant sample
    (coal, as a plan's verification but on the 1 ms grid): metrics
    ``min_clearance_<part>_m`` and the violations of the kept parts, every bound, the goal
    tolerance and the final sway (they replace the payload-only obstacle judgement of
    ``judge``)."""
    obs = truth.obstacles
    finite = np.all(np.isfinite(X), axis=1)
    m = len(t) if finite.all() else int(np.argmin(finite))  # a diverged motion: its start
    if not obs or m < 2:
        return
    parts = verify(obs[0].parts, obs, truth.model, t[:m], X[:m, sym.Q_PART], dt=float(t[1] - t[0]))
    mins = parts.min_per_pair()
    for j, n in enumerate(parts.parts):
        sim.metrics[f"min_clearance_{n}_m"] = float(mins[j].min())
    # the goal tolerance and the final sway as for every executed motion (the plant's own
    # payload position: its cable may be scaled)
    if m == len(t):
        sim.violations[:] = hard_violations(truth, X, sim.u, sim.clearance, t, parts=parts,
                                            task_end=True, payload_end=sim.payload[-1])
        return
    # diverged: judge's violations and those of the parts up to the divergence
    seen = {str(v) for v in sim.violations}
    sim.violations.extend(v for v in hard_violations(
        truth, X[:m], sim.u[:m], sim.clearance[:m], t[:m], parts=parts, task_end=False)
        if str(v) not in seen)
