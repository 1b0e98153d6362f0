"""The replanning controller: DDP on one built problem (compiled once; a solver per horizon
length shares the compiled pieces), on the solver's public iteration API
(``DDPSolver.warm_start`` / ``iterate`` / ``follow``, ``kbplan.solvers.iterate.shift_plan``)
and the problem's setters of w (``kbplan.ocp.parameters``).

Every cycle it shifts its previous solution by the time elapsed (states, controls and
feedback gains; the tail repeats the last node), rolls the shifted controls out from the new
start with the shifted gains (the warm start) and improves it with DDP: one iteration
(``rti``) or iterations until the stage converges or the budget runs out (``converge``);
after the scene changes, a multi-start replanning (``replan``). The planner's barrier is the
last stage of the scenario's schedule (fixed).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.errors import KbplanError, UnreachableError
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem
from kbplan.ocp.scenario import pose_state
from kbplan.sim.mpc.settings import DETOUR_ITERATIONS, RECOVER_TOL, MPCSettings
from kbplan.solvers.barrier import final_stage
from kbplan.solvers.ddp import DDPSolver
from kbplan.solvers.iterate import Budget, Iterate, shift_plan

PARK = np.array([0.0, 0.0, -1.0e4])  # where a sphere the planner does not know yet sits in w


def final_barrier(problem: Problem) -> tuple[float, float]:
    """(omega, delta) of the last stage of the problem's barrier schedule."""
    return final_stage(problem.barrier_settings)


def controller_w(problem: Problem, settings: MPCSettings) -> np.ndarray:
    """The controller's w: the final barrier stage, the obstacles ``clearance_margin_m``
    farther, and the sway bounds ``sway_margin_deg`` inside the scenario's planning bound
    (the plant swings between the nodes, and a replan after a disturbance needs room)."""
    w = problem.with_barrier(*final_barrier(problem))
    problem.add_clearance_margin(w, settings.clearance_margin_m)
    for c in problem.sway_bounds():
        tight_deg = c.phi_max_deg - c.margin_deg - settings.sway_margin_deg
        if tight_deg <= 0:  # a bound of zero width (its rows divide by it) or inverted
            raise KbplanError(
                f"sway margin {settings.sway_margin_deg:g} deg: the controller's sway "
                f"bound bounds.phi_max_deg - margins.sway_deg - the margin = "
                f"{c.phi_max_deg:g} - {c.margin_deg:g} - {settings.sway_margin_deg:g} "
                f"= {tight_deg:g} deg must stay above 0")
        problem.set_sway_bound(w, c, math.radians(tight_deg))
    return w


def holds_plan_goal(problem: Problem, offline: Run, goal: str) -> bool:
    """Does the controller hold the goal with the offline plan's multipliers and penalty
    (``goal: plan``, a problem with goal rows, a plan that carries them)? Else the terminal
    cost alone."""
    return goal == "plan" and problem.has_slot("goal_lam") and offline.goal_lam is not None


class Controller:
    """The replanning controller on one built problem (compiled once; a solver per horizon
    length shares the compiled pieces): ``cycle(x_start, t_plan, w, deadline)``."""

    def __init__(self, problem: Problem, offline: Run, settings: MPCSettings,
                 fine: Problem | None = None) -> None:
        self.prob = problem
        self.s = settings
        sc = problem.scenario
        N = problem.N
        self.N = N
        self.ddp = problem.ddp_settings.model_copy(update={"threads": settings.threads})
        sizes = range(2, N + 1) if settings.horizon == "shrink" else (N,)
        # the finer model (``fine``, the same problem on more integrator steps) plans the
        # horizons of at most fine_nodes nodes: built and compiled here, once
        self.fine_nodes = settings.fine_nodes if fine is not None else 0
        self.solvers = {n: DDPSolver((problem if fine is None or n > self.fine_nodes
                                      else fine).with_horizon(n), self.ddp) for n in sizes}
        self.m = int(round(settings.period / problem.dt))  # nodes per period
        self.w = controller_w(problem, settings)
        # the goal rows' multipliers of the soft goal (the hold's), then the plan's
        self.soft_goal = (problem.goal_multipliers(self.w) if problem.has_slot("goal_lam")
                          else None)
        if holds_plan_goal(problem, offline, settings.goal):
            problem.set_goal_multipliers(self.w, offline.goal_lam, offline.goal_rho)
        self.xg = problem.xg.copy()  # the goal's rest state on the controller's crane
        self.obs_names = [o.name for o in problem.obstacles]
        self.slot_of: list[int] = []
        extra = len(sc.obstacles.spheres) - sum(
            sp.replaces is None for sp in settings.spheres)  # the scenario's own obstacles
        for sp in settings.spheres:
            if sp.replaces is not None:
                self.slot_of.append(self.obs_names.index(sp.replaces))
            else:
                self.slot_of.append(extra)
                extra += 1
        # the plan: node 0 at time t0; Z the planner's states (foh: with the forces), V the
        # normalized decisions (foh: the force rates); Kf flattened gains (n, 4 nz)
        Z, V = problem.decisions(np.asarray(offline.x)[:, :sym.NX], np.asarray(offline.u))
        self.nz = Z.shape[1]
        if offline.gains is not None:
            Kn = problem.normalized_gains(np.asarray(offline.gains, dtype=float))
            Kf = Kn.transpose(0, 2, 1).reshape(N, -1)
        else:
            Kf = np.zeros((N, sym.NU * self.nz))
        # the offline plan's first control takes effect when the first command arrives
        self.plan = (settings.delay_s, Z.copy(), V.copy(), Kf)
        self.mu = 0.0

    # -- obstacle data of this cycle ---------------------------------------------------
    def obstacle_w(self, t: float, t_plan: float | None = None) -> np.ndarray:
        """w with the obstacles as the planner knows them when it measures at time t, for a
        plan whose node 0 is at ``t_plan`` (default t): a sphere it has seen is planned along
        the velocity it observes at t (centre c(t) + v (t_plan - t) at node 0, moving with v
        for ``predict_s`` seconds, then held: the stage time is an input of the rows), grown by
        ``sphere_growth`` periods of its travel (a change of its motion before the next
        replan). Before it appears, a new sphere is parked far away and a replaced one stands
        where the scenario puts it."""
        t_plan = t if t_plan is None else t_plan
        w = self.w.copy()
        P, prob = self.s.period, self.prob
        # the scenario's own moving obstacles: their motion in the plan's time (node 0 at
        # t_plan; the stage times of a solve start at 0)
        for i, o in enumerate(prob.obstacles):
            m = o.shape.motion
            if i in self.slot_of or not m.moves:
                continue
            if m.velocity is not None:
                prob.set_obstacle(w, i, anchor=o.shape.anchor + m.velocity * t_plan)
            else:
                prob.set_obstacle(w, i, times=m.times - t_plan)
        for sp, i in zip(self.s.spheres, self.slot_of, strict=True):
            if t + 1e-12 < sp.appears_at:
                if sp.replaces is None:
                    prob.set_obstacle(w, i, PARK, [sp.radius], [0.0, 1.0], [PARK, PARK])
                continue  # a replaced obstacle stays where the scenario puts it
            v = np.asarray(sp.velocity, dtype=float) if sp.speed_at(t) > 0 else np.zeros(3)
            c = sp.center_at(t) + v * (t_plan - t)
            T = max(self.predict_s, 1e-3)
            prob.set_obstacle(w, i, c, [sp.radius + self.s.sphere_growth * sp.speed_at(t) * P],
                              [0.0, T], [c, c + v * T])
        return w

    @property
    def obs_slots(self) -> list[slice]:
        """The obstacles' slots of w, in obstacle order (``Problem.obstacle_slot``)."""
        return [self.prob.obstacle_slot(k) for k in range(len(self.prob.obstacles))]

    @property
    def predict_s(self) -> float:
        """How long a seen sphere is predicted along its velocity (s): the setting, or the
        longest horizon (the scenario's)."""
        return self.s.predict_s if self.s.predict_s is not None else self.N * self.prob.dt

    def nodes(self, t_plan: float) -> int:
        """The horizon length of a plan starting at ``t_plan``: to the scenario's end
        (shrink; at least 2 nodes, so the last cycle's plan ends one dt past it) or N
        (recede)."""
        if self.s.horizon == "recede":
            return self.N
        return max(2, self.N - int(round(t_plan / self.prob.dt)))

    def shifted(self, t_plan: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current plan moved to node time ``t_plan`` and cut to this cycle's horizon
        (past its end: the last node repeated)."""
        t0, X, V, Kf = self.plan
        Xs, Vs, Ks = shift_plan(X, V, Kf, int(round((t_plan - t0) / self.prob.dt)))
        n = self.nodes(t_plan)
        if n > len(Vs):  # (recede after a shrink cannot happen; kept general)
            Xs, Vs, Ks = (np.concatenate([a, np.repeat(a[-1:], n - len(Vs), 0)])
                          for a in (Xs, Vs, Ks))
        return Xs[:n + 1], Vs[:n], Ks[:n]

    def warm(self, x_start: np.ndarray, t_plan: float,
             w: np.ndarray) -> tuple[DDPSolver, Iterate, np.ndarray]:
        """The shift warm start from ``x_start``: (the solver of this horizon, the rollout of
        the shifted controls with the shifted gains, those gains)."""
        Xs, Vs, Ks = self.shifted(t_plan)
        solver = self.solvers[len(Vs)]
        return solver, solver.warm_start(x_start, Xs, Vs, Ks, w), Ks

    def cycle(self, x_start: np.ndarray, t_plan: float, w: np.ndarray,
              deadline: Callable[[], bool],
              mode: str | None = None) -> tuple[Iterate, np.ndarray, int, str]:
        """Warm start and DDP iteration(s) from ``x_start``: (plan, its gains Kf, iterations,
        status). ``deadline()`` True stops a cycle (rti: only its retries after a Q_uu that
        is not positive definite). ``mode``: rti or converge (default the settings'). rti
        with ``recover``: a plan that one iteration left outside the planned bounds (worst
        row above ``recover_tol``: a payload heavier than the margins allow for, a late gust)
        is iterated on as converge does, within the budget (status recover)."""
        mode = mode or self.s.mode
        solver, cur, Kf = self.warm(x_start, t_plan, w)
        plan, Kf, its, status = self.iterate(solver, cur, Kf, w, deadline, mode)
        if mode == "rti" and self.s.recover and plan.metrics[2] > RECOVER_TOL and \
                not deadline():
            plan, Kf, more, status = self.iterate(solver, plan, Kf, w, deadline, "converge")
            its += more
            status = "recover" if more else status
        return plan, Kf, its, status

    def iterate(self, solver: DDPSolver, cur: Iterate, Kf: np.ndarray, w: np.ndarray,
                deadline: Callable[[], bool], mode: str,
                limit: int | None = None) -> tuple[Iterate, np.ndarray, int, str]:
        """DDP iterations from ``cur`` (rti: one; converge: until the stage converges, the
        deadline or ``limit`` / max_iter iterations)."""
        if limit is None:
            limit = 1 if mode == "rti" else self.s.max_iter
        it = solver.iterate(cur, Kf, w, self.mu, Budget(limit, mode == "converge", deadline))
        self.mu = it.mu
        return it.cur, it.K, it.steps, it.status

    # -- replanning with more effort when the scene changes --------------------------------
    def detours(self, t: float, w: np.ndarray) -> list[np.ndarray]:
        """w with every seen disturbance sphere displaced by ``detour_m`` (above, below, out,
        in, and to either side of the crane's slew; the whole predicted path alike): the
        planner, pushed off by a sphere that is not where it is, finds a path on that side;
        each is then finished against the true w (multi-start)."""
        out = []
        seen = [i for sp, i in zip(self.s.spheres, self.slot_of, strict=True)
                if t + 1e-12 >= sp.appears_at]
        if not seen:
            return out
        up = np.array([0.0, 0.0, 1.0])
        moves = []  # per seen sphere: its obstacle index, its 6 directions
        for i in seen:
            c = self.prob.obstacle_anchor(w, i)
            radial = np.array([c[0], c[1], 0.0])
            radial = radial / max(1e-9, np.linalg.norm(radial))
            side = np.array([-radial[1], radial[0], 0.0])
            moves.append((i, [up, radial, side, -side, -radial, -up]))
        for k in range(6):
            wc = w.copy()
            for i, dirs in moves:  # the anchor and the path's waypoints
                self.prob.move_obstacle(wc, i, dirs[k] * self.s.detour_m)
            out.append(wc)
        return out

    def hold_w(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """w of the safety fallback: the goal is to come to rest where the crane is (``x``),
        on the holding forces there; the obstacles as in ``w``."""
        wh = w.copy()
        self.prob.set_rest_goal(wh, x)
        if self.soft_goal is not None:  # the plan's multipliers price another goal
            self.prob.set_goal_multipliers(wh, *self.soft_goal)
        return wh

    def replan(self, x_start: np.ndarray, t: float, t_plan: float, w: np.ndarray,
               remaining: Callable[[], float],
               hold: np.ndarray | None) -> tuple[Iterate, np.ndarray, int, str, bool]:
        """Multi-start replanning within the cycle's budget: the shift warm start, then each
        detour (``detours``: a few iterations against the displaced sphere, then against the
        true one), each improved by DDP; the feasible plan to the goal of least cost wins
        (status ``replan``). When none is feasible: the fallback plan to rest where the
        crane is (``hold_w``; status ``hold``), or, when that is not feasible either, the
        least violating of all (status ``unsafe``). Returns (plan, gains, iterations,
        status, holding)."""
        r0 = remaining()
        solver, warm, Ks = self.warm(x_start, t_plan, w)
        mu0 = self.mu
        cands: list[tuple[Iterate, np.ndarray]] = []
        few = max(1, DETOUR_ITERATIONS)
        cur, K, its, _ = self.iterate(solver, warm, Ks, w, lambda: False, "converge", limit=1)
        per_it = max(1e-6, r0 - remaining())  # what one iteration (with the warm start) takes

        def deadline() -> bool:  # stop when one more iteration would not fit the budget
            return remaining() < 1.5 * per_it

        cur, K, n, _ = self.iterate(solver, cur, K, w, deadline, "converge", limit=2 * few - 1)
        cands.append((cur, K))
        its += n
        for wc in self.detours(t, w):
            # a detour start would not fit, with room left for the fallback's iterations
            if remaining() < (2.5 * few + 3.0) * per_it:
                break
            self.mu = mu0
            cur, K, n, _ = self.iterate(solver, warm, Ks, wc, deadline, "converge", limit=few)
            its += n
            cur = solver.follow(cur.X, cur.V, K, w)
            if not np.isfinite(cur.cost):
                continue
            cur, K, n, _ = self.iterate(solver, cur, K, w, deadline, "converge", limit=few)
            its += n
            cands.append((cur, K))
        tol = self.s.feasible_tol
        ok = [c for c in cands if c[0].metrics[2] <= tol]
        if ok:
            best = min(ok, key=lambda c: c[0].cost)
            return best[0], best[1], its, "replan", False
        # no feasible plan to the goal: come to rest (from the hold's own last plan, or from
        # constant forces)
        wh = self.hold_w(x_start, w) if hold is None else hold
        self.mu = mu0
        start = solver.follow(warm.X, warm.V, Ks, wh)
        if not np.isfinite(start.cost):  # the gains do not hold it: constant forces
            V0 = np.zeros_like(warm.V) if self.prob.foh else np.tile(
                self.prob.model.holding_controls(x_start) / self.prob.u_scale,
                (len(warm.V), 1))
            start = solver.open_loop(x_start, V0, wh)
        cur, K, n, _ = self.iterate(solver, start, Ks, wh, deadline, "converge",
                                    limit=few * 2)
        its += n
        if cur.metrics[2] <= tol or not cands:
            return cur, K, its, "hold", True
        least = min([*cands, (cur, K)], key=lambda c: c[0].metrics[2])
        return least[0], least[1], its, "unsafe", least[0] is cur

    def set_mass(self, mass: float) -> None:
        """Plan with payload mass ``mass`` (kg): the model's parameter (the step Jacobians),
        w's copy of it (the rollouts) and the goal's holding forces the cost ends on."""
        self._set_param("payload.mass", mass)

    def _set_param(self, name: str, value: float) -> None:
        """The crane parameter ``name`` of the controller's model set to ``value``, in w's
        copy too, and the goal's holding forces with it."""
        self.prob.set_param(self.w, name, value)
        self.prob.set_goal(self.w, self.xg)

    def set_cable(self, length: float) -> bool:
        """Plan with cable length ``length`` (m): the model's parameter, w's copy, and the
        goal: the rest state that puts the payload at the scenario's goal position with this
        cable (inverse kinematics, ``pose_state``; the boom tip is the payload's position
        raised by the cable, so the model's own cable length is kept and the payload goal
        raised by the difference) and its holding forces. A goal given as joints stays. False
        (and nothing changed) when no rest state reaches the goal with this cable."""
        m = self.prob.model
        goal = self.prob.scenario.task.goal
        if goal.payload is not None:
            px, py, pz = goal.payload
            tip = goal.model_copy(update={
                "payload": [px, py, pz + length - m.crane.payload.cable_length]})
            try:
                xg = pose_state(m, tip)
            except UnreachableError:  # no rest state reaches the goal with it: not taken
                return False
            # the same turn of the column as the planned goal (task.slew)
            xg[0] += 2 * np.pi * round((self.xg[0] - xg[0]) / (2 * np.pi))
            self.xg = xg
        self._set_param("payload.cable_length", length)
        return True

    def accept(self, t_plan: float, plan: Iterate, Kf: np.ndarray) -> None:
        self.plan = (t_plan, plan.X, plan.V, Kf)
