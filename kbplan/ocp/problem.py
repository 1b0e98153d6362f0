"""The optimal control problem of paper Sec. 3.2, built once and handed to every backend.

Cost (eq. 10), with controls normalized by their bounds (u_n = u / u_scale, u_scale the larger
magnitude of the two bounds of each control)::

    J = (x_N - x_d)^T Qf (x_N - x_d) + sum_k (x_k - x_d)^T Q (x_k - x_d) + u_n,k^T R u_n,k

Inequalities g_j(x, u) >= 0, each normalized to order one:

* state bounds (11) on d4, d6, d8 and the sway angles: (x - lo) / (hi - lo), (hi - x) / (hi - lo);
* control bounds (12): the same on u;
* obstacles (13), generalized: each kept crane part's signed distance from each obstacle minus
  d_safe and the planning margins (``kbplan.ocp.constraints.obstacles``), at the node and at
  mid-step (``SUBSAMPLES``), in units of ``clearance_scale``. For the barrier it is saturated,
  s(y) = y / sqrt(1 + y^2): the barrier then repels near the sphere but does not reward distance
  far from it. For Ipopt the unsaturated y >= 0 is the hard constraint.

The relaxed log barrier (eqs. 16-17) of every g_j is added to the stage cost for DDP.
Runtime numbers (targets, weights, bounds, obstacles, omega, delta) are function inputs ``w``, so
a barrier schedule or another scenario needs no recompile: the cost and bounds are compiled per
problem structure without obstacles, and each kind of obstacle once, its functions called with
each obstacle's numbers (``Problem.compiled``, ``obstacle_functions``), so any number and mix of
obstacles of known kinds compiles nothing.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once, mapped, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.model import (
    CraneModel,
    compiled_steps,
    dynamics,
    dynamics_tag,
    foh_step_functions,
    reduced_full_state,
    reduced_state,
    state_size,
)
from kbplan.ocp.constraints import (
    BOUNDED_STATES,
    Constraint,
    Obstacle,
    SymContext,
    build_constraints,
    rate_limits,
)
from kbplan.ocp.parameters import ParameterEdits
from kbplan.ocp.scenario import Scenario, crane_model, task_states

__all__ = ["BOUNDED_STATES", "Problem", "build_problem"]

def relaxed_log_barrier(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """Relaxed log barrier (16)-(17): -omega ln g for g >= delta, a C1 quadratic below."""
    quad = omega / 2 * (((g - 2 * delta) / delta) ** 2 - 1) - omega * ca.log(delta)
    return ca.if_else(g >= delta, -omega * ca.log(ca.fmax(g, delta)), quad)


def barrier_slope(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """b'(g): -omega / g above delta, omega (g - 2 delta) / delta^2 below (always negative
    below 2 delta): minus the dual estimate of the row."""
    return ca.if_else(g >= delta, -omega / ca.fmax(g, delta), omega * (g - 2 * delta) / delta**2)


#: the goal rows of ``task.goal_constraint``: the payload's position error (3), the sway
#: angles (2) and the rates of the independent coordinates (6), m, rad, rad/s and m/s
GOAL_ROWS = 3 + 2 + len(sym.Q_INDEPENDENT)


def barrier_curvature(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """b''(g): omega / g^2 above delta, omega / delta^2 below (always positive)."""
    return ca.if_else(g >= delta, omega / ca.fmax(g, delta) ** 2, omega / delta**2)


def barrier_terms(rows: list[ca.SX], sat: list[bool], omega: ca.SX, delta: ca.SX
                  ) -> tuple[ca.SX, ca.SX]:
    """The sum of the barriers of the rows, and the rows with the saturated ones saturated
    (those are what the Gauss-Newton Hessian differentiates)."""
    total = 0
    gs = []
    for gj, s in zip(rows, sat, strict=True):
        if s:
            gj = gj / ca.sqrt(1 + gj**2)
        total += relaxed_log_barrier(gj, omega, delta)
        gs.append(gj)
    return total, ca.vertcat(*gs)


def gauss_newton_curvature(gs: ca.SX, vars_: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """The barriers' Gauss-Newton Hessian sum_j b''(g_j) grad g_j grad g_j^T."""
    Jg = ca.jacobian(gs, vars_)
    curv = ca.vertcat(*[barrier_curvature(gs[j], omega, delta) for j in range(gs.shape[0])])
    return Jg.T @ (curv * Jg)


class _Params:
    """Named slots of the runtime parameter vector w."""

    def __init__(self) -> None:
        self.slots: dict[str, slice] = {}
        self.n = 0

    def add(self, name: str, size: int) -> None:
        self.slots[name] = slice(self.n, self.n + size)
        self.n += size

    def sym(self, w: ca.SX, name: str) -> ca.SX:
        return w[self.slots[name]]


@dataclass
class Problem(ParameterEdits):
    """Everything a backend needs: model, start, goal, horizon, cost, constraints; the
    setters of its parameter vector w are ``ParameterEdits``'s (kbplan.ocp.parameters)."""

    scenario: Scenario
    model: CraneModel
    x0: np.ndarray
    xg: np.ndarray
    u_hold: np.ndarray
    u_scale: np.ndarray
    N: int
    dt: float
    w: np.ndarray
    layout: _Params
    constraints: list[Constraint]
    setup_time_s: float = 0.0
    hold: str = "zoh"  # "foh": the state is z = (x, u / u_scale), the decisions the rates
    rate_scale: np.ndarray | None = None  # foh: rates are normalized by this, N/s (N m/s)
    # "reduced": the planner's crane state is x_r = (q_r, q_r') (12), the independent
    # coordinates (kbplan.crane.symbolic.Q_INDEPENDENT); cost and constraints stay defined on
    # the full state x = E(x_r) (the closed-form loop closures), results carry the full x
    coordinates: str = "full"

    # --- the decision variables: controls (zoh) or control rates (foh) -------------------
    @property
    def foh(self) -> bool:
        return self.hold == "foh"

    @property
    def reduced(self) -> bool:
        return self.coordinates == "reduced"

    @property
    def n_state(self) -> int:
        """Size of the crane's part of the planner's state: 20, or 12 in reduced coordinates."""
        return state_size(self.coordinates)

    @property
    def nx(self) -> int:
        """Size of the planner's state: the crane's (20, reduced 12), with first-order hold
        also the normalized controls (+4)."""
        return self.n_state + (sym.NU if self.foh else 0)

    def full_states(self, Z: np.ndarray) -> np.ndarray:
        """The full crane states (n, 20) of planner states Z (n, nx) (reduced coordinates: by
        the closed-form loop closures)."""
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        if not self.reduced:
            return Z[:, :sym.NX].copy()
        f = mapped(reduced_full_state(), len(Z))
        return np.asarray(f(Z[:, :self.n_state].T, self.model.p)).T

    def full_state_sx(self, z: ca.SX, p: ca.SX) -> ca.SX:
        """The planner state z with its crane part as the full state (20): z itself, or in
        reduced coordinates E(x_r) (with foh the normalized controls after it)."""
        if not self.reduced:
            return z
        return ca.vertcat(reduced_full_state()(z[:self.n_state], p), z[self.n_state:])

    def planner_states(self, X: np.ndarray) -> np.ndarray:
        """The crane part of planner states of full states X (n, 20): X, or its selection."""
        X = np.asarray(X, dtype=float)[:, :sym.NX]
        return reduced_state(X) if self.reduced else X

    @property
    def nv(self) -> int:
        return sym.NU

    @property
    def v_scale(self) -> np.ndarray:
        """Physical units of one normalized decision: u_scale (zoh) or rate_scale (foh)."""
        return self.rate_scale if self.foh else self.u_scale  # type: ignore[return-value]

    @property
    def z0(self) -> np.ndarray:
        """The planner's start state: x0, with foh also the holding controls (normalized)."""
        x0 = self.planner_states(self.x0[None, :])[0]
        if self.foh:
            return np.concatenate([x0, self.u_hold / self.u_scale])
        return x0

    @property
    def step_c(self) -> np.ndarray:
        """The constant input c of the planner's step function."""
        c = self.model.c
        return np.concatenate([c, self.u_scale]) if self.foh else c

    @property
    def step_functions_sx(self) -> tuple[ca.Function, ca.Function]:
        """The planner's step (z, v_phys, p, c) -> z+ and its Jacobians, SX."""
        from kbplan.crane.model import step_functions

        m = self.model
        if self.foh:
            return foh_step_functions(m.integrator, m.substeps, self.coordinates)
        return step_functions(m.integrator, m.substeps, self.coordinates)

    @property
    def step_jac_function(self) -> ca.Function:
        """The planner's compiled step_jac(z, v_phys, p, c) -> (z+, A, B)."""
        m = self.model
        return compiled_steps(m.integrator, m.substeps, self.hold, self.coordinates)[1]

    @property
    def step_function(self) -> ca.Function:
        m = self.model
        return compiled_steps(m.integrator, m.substeps, self.hold, self.coordinates)[0]

    @property
    def dynamics_tag(self) -> str:
        m = self.model
        return dynamics_tag(m.integrator, m.substeps, self.hold, self.coordinates)

    def rollout(self, V: np.ndarray) -> np.ndarray:
        """Planner states (N+1, nx) from z0 under normalized decisions V (N, 4), open loop."""
        Z = np.empty((len(V) + 1, self.nx))
        Z[0] = self.z0
        f, p, c = self.step_function, self.model.p, self.step_c
        for k, v in enumerate(V):
            Z[k + 1] = np.asarray(f(Z[k], v * self.v_scale, p, c)).ravel()
        return Z

    def controls(self, Z: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X (N+1, 20), U physical: (N, 4) zoh, (N+1, 4) foh, the controls at the nodes)
        from the planner's states and normalized decisions."""
        if self.foh:
            return self.full_states(Z), Z[:, self.n_state:] * self.u_scale
        return self.full_states(Z), V * self.u_scale

    def decisions(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of ``controls``: (Z, V normalized)."""
        Xp = self.planner_states(X)
        if self.foh:
            Z = np.hstack([Xp, U / self.u_scale])
            return Z, np.diff(U, axis=0) / self.dt / self.v_scale
        return Xp, U / self.u_scale

    def physical_gains(self, K: np.ndarray) -> np.ndarray:
        """Gains on normalized decisions per planner state (N, 4, nx) in physical units:
        zoh u = u_k + K (x - x_k) (N, N m per unit of x); foh r = r_k + K ((x, u) - (x_k,
        u_k)), r the rates (N/s per unit of x and per N of u). x is always the full state
        (20 columns): in reduced coordinates q_r is a selection of q, so the gains of the
        dependent coordinates are zero."""
        Kp = K * self.v_scale[None, :, None]
        if self.foh:
            Kp[:, :, self.n_state:] /= self.u_scale[None, None, :]
        if not self.reduced:
            return Kp
        full = np.zeros((Kp.shape[0], Kp.shape[1], sym.NX + Kp.shape[2] - self.n_state))
        full[:, :, self._planner_columns(full.shape[2])] = Kp
        return full

    def normalized_gains(self, Kp: np.ndarray) -> np.ndarray:
        """The inverse of ``physical_gains``: gains on the full state in physical units
        (N, 4, 20 or 24) as gains on normalized decisions per planner state (N, 4, nx) (in
        reduced coordinates those of the independent coordinates)."""
        Kn = np.asarray(Kp, dtype=float) / self.v_scale[None, :, None]
        if self.foh:
            Kn[:, :, sym.NX:] *= self.u_scale[None, None, :]
        if not self.reduced:
            return Kn
        return Kn[:, :, self._planner_columns(Kn.shape[2])].copy()

    @staticmethod
    def _planner_columns(n_full: int) -> list[int]:
        """Where the reduced planner state's entries sit in a full one of ``n_full`` entries
        (20, or 24 with the controls): q_r, q_r', then the controls."""
        return list(sym.X_INDEPENDENT) + list(range(sym.NX, n_full))

    @property
    def obstacles(self) -> list[Obstacle]:
        """Every obstacle (planned or only reported), in order."""
        return [c for c in self.constraints if isinstance(c, Obstacle)]

    @property
    def whole_crane(self) -> bool:
        """An obstacle other than the ground is kept from a part other than the payload."""
        return any(o.planned and not o.is_ground and set(o.kept) - {"payload"}
                   for o in self.obstacles)

    @property
    def structure(self) -> str:
        """What the generated cost and constraint code depends on (compile-cache tag)."""
        planned = [c.structure() for c in self.constraints if c.planned]
        return "_".join(planned)

    def stage_times(self) -> np.ndarray:
        """t_k = k dt, k = 0..N, s: the time input of the stage functions."""
        return np.arange(self.N + 1) * self.dt

    def start_controls(self) -> np.ndarray:
        """The holding controls of the start, normalized, at every stage (N, 4): where every
        backend starts (foh: rates zero, the forces stay at the holding forces)."""
        if self.foh:
            return np.zeros((self.N, sym.NU))
        return np.tile(self.u_hold / self.u_scale, (self.N, 1))

    def with_barrier(self, omega: float, delta: float) -> np.ndarray:
        w = self.w.copy()
        self.set_barrier(w, omega, delta)
        return w

    def with_horizon(self, N: int) -> Problem:
        """The same problem over N nodes (same w, x0, dt), sharing every built and compiled
        piece that does not depend on N (a receding controller's shrinking horizon)."""
        self.step_cache  # noqa: B018  (created here, so the copies share it)
        return self._sharing(replace(self, N=int(N)), ("symbolic", "compiled", "step_cache"))

    def with_substeps(self, substeps: int) -> Problem:
        """The same problem on ``substeps`` integrator steps per interval: its own model copy
        (sharing the parameter vector, so a mass estimate reaches both) and step code, the
        cost and constraint code shared (it does not depend on the integration)."""
        model = copy.copy(self.model)
        model.substeps = int(substeps)
        return self._sharing(replace(self, model=model), ("symbolic", "compiled"))

    def _sharing(self, p: Problem, keys: tuple[str, ...]) -> Problem:
        """``p`` with this problem's built pieces ``keys`` (those already built)."""
        for k in keys:
            if k in self.__dict__:
                p.__dict__[k] = self.__dict__[k]
        return p

    # --- symbolic pieces, shared by the backends ------------------------------------------
    @cached_property
    def step_cache(self) -> dict[str, object]:
        """Compiled per-stage pieces of the backends (independent of N), by name."""
        return {}

    @cached_property
    def code_key(self) -> tuple:
        """Everything the generated cost and constraint code depends on: the hold (the
        state's size), the layout of w, each constraint's kind, structure, flags and the size
        of its numbers (an obstacle's kept parts, their points and pieces, its shape), the
        sub-samples, and the one scenario number baked into the graphs, the rate scale of
        first-order hold. Two problems with equal keys share their built functions
        (``symbolic``); every other number is an input (w)."""
        return _code_key(self, self.constraints, self.layout)

    @cached_property
    def symbolic(self) -> dict[str, ca.Function]:
        """The stage and terminal functions with every constraint's rows in one SX graph
        each (Ipopt's transcription; DDP evaluates the same terms as ``compiled``)."""
        # built once per problem structure in this process
        return remembered("symbolic", self.code_key, lambda: _build_symbolic(self))

    @cached_property
    def base_layout(self) -> _Params:
        """The layout of w without the obstacles' slots: a prefix of ``layout`` (the
        obstacles are the last constraints)."""
        base = _Params()
        for name, s in self.layout.slots.items():
            if name not in self._obstacle_slots:
                assert s.start == base.n, "the obstacles' slots must end w"
                base.add(name, s.stop - s.start)
        return base

    @property
    def _obstacle_slots(self) -> set[str]:
        return {f"c{i}" for i, c in enumerate(self.constraints) if isinstance(c, Obstacle)}

    @cached_property
    def base_key(self) -> tuple:
        """``code_key`` of the problem without its obstacles: what the compiled cost and
        bound code (``base_symbolic``) depends on. Equal for any mix of obstacles."""
        return _code_key(self, [c for c in self.constraints if not isinstance(c, Obstacle)],
                         self.base_layout)

    @cached_property
    def base_symbolic(self) -> dict[str, ca.Function]:
        """``symbolic`` without the obstacles' rows, on w of ``base_layout``."""
        return remembered("symbolic_base", self.base_key,
                          lambda: _build_symbolic(self, self.base_layout, obstacles=False))

    @cached_property
    def library_key(self) -> tuple:
        """Every compiled library the planner of this problem needs, by its key: the
        dynamics, the cost and bounds, one per kind of planned obstacle (a new mix of known
        kinds needs nothing new). The one structure key of solve, MPC and sweep."""
        kinds = sorted({obstacle_key(self, o) for o in self.obstacles if o.planned}, key=repr)
        return (self.dynamics_tag, len(self.step_c), self.base_key, tuple(kinds))

    @cached_property
    def compiled(self) -> dict[str, ca.Function]:
        """The stage and terminal functions (same names and signatures as ``symbolic``'s
        stage_derivs, terminal_derivs, stage, terminal, g) assembled from compiled pieces:
        the cost and bounds, plus one compiled function per planned obstacle's kind called
        with its numbers from w. No obstacle is baked into code."""
        def build() -> list[ca.Function]:
            s = self.base_symbolic
            return [s["stage_derivs"], s["terminal_derivs"], s["stage"], s["terminal"],
                    s["g"], s["g_state"]]

        base = compiled_once(self.cache_tag("kbplan_cost", base=True), self.base_key, build)
        terms = self.obstacle_terms()
        # the pieces are remembered objects: their ids name them while the memo holds them
        key = (self.code_key, id(base), tuple(id(fs) for fs, _ in terms))
        return remembered("assembled", key, lambda: _assemble(self, base, terms))

    def obstacle_terms(self) -> list[tuple[dict[str, ca.Function], slice]]:
        """(compiled obstacle functions, the obstacle's slice of w) of every planned
        obstacle, in row order (see :func:`obstacle_functions`)."""
        out = []
        for i, c in enumerate(self.constraints):
            if isinstance(c, Obstacle) and c.planned:
                out.append((compiled_obstacle(self, c), self.layout.slots[f"c{i}"]))
        return out

    def shared_sym(self, w: ca.MX) -> ca.MX:
        """The numbers every obstacle function reads (``OBSTACLE_SHARED``) from w."""
        return ca.vertcat(*[self.layout.sym(w, n) for n, _ in OBSTACLE_SHARED])

    def cache_tag(self, prefix: str, base: bool = False) -> str:
        """A readable file name for compiled code of this problem's structure (``base``:
        without its obstacles) (the cache is keyed by the code itself; this only names it)."""
        import hashlib

        if base:
            planned = [c.structure() for c in self.constraints
                       if c.planned and not isinstance(c, Obstacle)]
            digest = hashlib.sha1("_".join(planned).encode()).hexdigest()[:8]
            return f"{prefix}_{self.hold}_{self.coordinates}_{digest}"
        digest = hashlib.sha1(self.structure.encode()).hexdigest()[:8]
        return f"{prefix}_{len(self.obstacles)}obs_{digest}"

    # --- numpy conveniences ---------------------------------------------------------------
    def cost_without_barrier(self, X: np.ndarray, U: np.ndarray) -> float:
        """Objective (10) without barrier terms: one definition for every backend."""
        f = self.base_symbolic  # l_nobarrier holds no obstacle
        X, Vn = self.decisions(X, U)
        t = self.stage_times()
        # every stage in one call of the mapped function, summed in stage order as before
        w = self.w[:self.base_layout.n]
        stage = np.asarray(mapped(f["stage"], self.N)(X[:self.N].T, Vn[:self.N].T, w,
                                                       t[None, :self.N])[1]).ravel()
        s = sum(float(v) for v in stage)
        return s + float(f["terminal"](X[self.N], w, t[self.N])[1])

    def clearance(self, P: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """Clearance of the payload ball at positions P (n, 3) and times t (n,; default the
        node times k dt) from each obstacle, m, (n, n_obs): the obstacles' own clearance
        function."""
        t = self.stage_times()[:len(P)] if t is None else np.asarray(t, dtype=float)
        cols = [o.payload_clearance(P, t) for o in self.obstacles]
        return np.column_stack(cols) if cols else np.zeros((len(P), 0))


def build_problem(scenario: Scenario, payload_only: bool = False) -> Problem:
    """Build the problem of a validated scenario (model, start and goal states, cost, w).
    ``payload_only``: every obstacle but the ground kept from the payload alone (the paper's
    problem; a warm start for the whole crane)."""
    t0 = time.perf_counter()
    b = scenario.bounds
    model = crane_model(scenario)
    x0, xg = task_states(model, scenario)
    u_hold = model.holding_controls(x0)
    u_scale = np.maximum(np.abs(b.u_min), np.abs(b.u_max))
    constraints = build_constraints(scenario)
    if payload_only:
        for c in constraints:
            if isinstance(c, Obstacle) and not c.is_ground:
                c.kept = [n for n in c.kept if n == "payload"]
                c.planned = c.avoided and bool(c.kept)
    hold = scenario.task.hold
    rates = rate_limits(scenario)
    rate_scale = None
    if hold == "foh":  # rates normalized by their bound, or by the force range per second
        rate_scale = np.asarray(rates, dtype=float) if rates is not None else u_scale.copy()

    L = _Params()
    for name, size in (("p", sym.NP), ("xd", sym.NX), ("Q", sym.NX), ("Qf", sym.NX),
                       ("R", sym.NU), ("u_scale", sym.NU), ("omega", 1), ("delta", 1),
                       ("d_safe", 1), ("clr_scale", 1), ("dt", 1), ("d_plan", 1)):
        L.add(name, size)
    extended = hold == "foh" or scenario.weights.preset != "paper"
    if extended:  # the slots of the smooth preset and of the rates (absent: the paper's code)
        for name, size in (("R_rate", sym.NU), ("v_ref", sym.NU), ("cost_dt", 1),
                           ("Qf_u", 1), ("u_goal", sym.NU)):
            L.add(name, size)
    if scenario.task.goal_constraint:  # the augmented Lagrangian of the goal rows
        L.add("goal_lam", GOAL_ROWS)
        L.add("goal_rho", 1)
    for i, c in enumerate(constraints):
        L.add(f"c{i}", c.params().size)
    w = np.zeros(L.n)

    def put(name: str, val: object) -> None:
        w[L.slots[name]] = np.broadcast_to(np.asarray(val, dtype=float), (L.slots[name].stop
                                                                          - L.slots[name].start,))

    put("p", model.p)
    put("xd", xg)
    put("Q", scenario.weights.Q)
    put("Qf", scenario.weights.Qf)
    put("R", scenario.weights.R)
    put("u_scale", u_scale)
    put("omega", scenario.barrier.omega)
    put("delta", scenario.barrier.delta)
    put("d_safe", scenario.obstacles.d_safe + scenario.margins.clearance_m)  # planned rows
    put("clr_scale", scenario.barrier.clearance_scale)
    put("dt", scenario.task.dt)
    put("d_plan", scenario.obstacles.d_safe + scenario.obstacles.plan_margin
        + scenario.margins.clearance_m)
    if extended:
        smooth = scenario.weights.preset == "smooth"
        put("R_rate", scenario.weights.R_rate)
        # smooth: effort is the force above what holds the payload at the goal
        put("v_ref", model.holding_controls(xg) / u_scale if smooth else 0.0)
        put("cost_dt", scenario.task.dt if smooth else 1.0)
        put("Qf_u", scenario.weights.Qf_u if hold == "foh" else 0.0)
        put("u_goal", model.holding_controls(xg) / u_scale)
    for i, c in enumerate(constraints):
        put(f"c{i}", c.params())
    prob = Problem(scenario, model, x0, xg, u_hold, u_scale, scenario.task.N, scenario.task.dt,
                   w, L, constraints, hold=hold, rate_scale=rate_scale,
                   coordinates=scenario.task.coordinates)
    prob.setup_time_s = time.perf_counter() - t0
    return prob


#: where within a stage [t_k, t_k + dt] the rows of sub-sampled constraints (obstacles) are
#: also imposed, as fractions of dt: on q(tau) = q_k + tau dt q'_k, the very path of explicit
#: Euler between the nodes (the motion the verification resamples)
SUBSAMPLES = (0.0, 0.5)


def _constraint_rows(prob: Problem, ctxs: list[SymContext], w: ca.SX, terminal: bool,
                     layout: _Params, obstacles: bool = True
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
    pay, tip = kin_payload(x[:10], W("p"))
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

    ctxs = [SymContext(x, v, u, t, W, points_at(x[:10], {"payload": pay, "tip": tip}), rate)]
    for tau in SUBSAMPLES[1:]:
        q_tau = x[:10] + tau * W("dt") * x[10:20]
        ctxs.append(SymContext(x, v, u, t + tau * W("dt"), W, points_at(q_tau, {}), rate))
    return ctxs


def _build_symbolic(prob: Problem, layout: _Params | None = None,
                    obstacles: bool = True) -> dict[str, ca.Function]:
    """The stage and terminal functions of ``prob`` on w of ``layout`` (default the
    problem's); ``obstacles`` False: without the obstacles' rows (the base the obstacle
    terms of ``kbplan.ocp.obstacle_terms`` are added to)."""
    L = prob.layout if layout is None else layout
    zp = ca.SX.sym("x", prob.nx)  # the planner's state, with foh also the normalized controls
    v = ca.SX.sym("v", sym.NU)  # normalized controls (foh: rates): every backend's decision
    w = ca.SX.sym("w", L.n)
    t = ca.SX.sym("t")  # the stage time k dt, s
    W = lambda n: L.sym(w, n)  # noqa: E731
    # every term on the full state (x = zp unless in reduced coordinates: then x = E(x_r)),
    # differentiated with respect to the planner's state zp
    x = prob.full_state_sx(zp, W("p"))
    rate = None
    if prob.foh:
        vu = x[sym.NX:]  # the normalized controls at the node
        u = vu * W("u_scale")
        rate = v * ca.DM(prob.v_scale)
    else:
        vu = v
        u = v * W("u_scale")

    ex = x[:sym.NX] - W("xd")
    cost_x = ca.dot(W("Q") * ex, ex)
    cost_f = ca.dot(W("Qf") * ex, ex)
    if "cost_dt" in L.slots:  # the smooth preset and the rates: a time integral (dt) or not (1)
        eu = vu - W("v_ref")
        cost_x = W("cost_dt") * (cost_x + ca.dot(W("R") * eu, eu) + ca.dot(W("R_rate") * v, v))
        cost_u = 0
        if prob.foh:  # the forces at the end hold the payload at the goal
            eg = x[sym.NX:] - W("u_goal")
            cost_f = cost_f + W("Qf_u") * ca.dot(eg, eg)
    else:
        cost_u = ca.dot(W("R") * v, v)

    ctxs = stage_contexts(x, v, u, t, W, rate)
    g_rows, g_sat = _constraint_rows(prob, ctxs, w, False, L, obstacles)
    gf_rows, gf_sat = _constraint_rows(prob, [SymContext(
        x, None, u if prob.foh else None, t, W, ctxs[0].point)], w, True, L, obstacles)
    g_all = ca.vertcat(*g_rows)
    g_state = ca.vertcat(*gf_rows)
    omega, delta = W("omega"), W("delta")

    b_stage, gsat = barrier_terms(g_rows, g_sat, omega, delta)
    b_term, gsat_f = barrier_terms(gf_rows, gf_sat, omega, delta)

    def duals(rows: list[ca.SX], sat: list[bool]) -> ca.SX:
        """The barrier's dual estimate of each (unsaturated) row: -b'(s(g)) s'(g)."""
        lam = []
        for gj, s in zip(rows, sat, strict=True):
            gs_j = gj / ca.sqrt(1 + gj**2) if s else gj
            ds = (1 + gj**2) ** -1.5 if s else 1
            lam.append(-barrier_slope(gs_j, omega, delta) * ds)
        return ca.vertcat(*lam)

    # the goal rows: payload at the goal, sway and independent rates zero (the crane at rest)
    xd = W("xd")
    dyn = dynamics()
    pay_d = ca.Function("pay", [dyn.q, dyn.p], [dyn.kin.payload])(xd[:10], W("p"))
    pay = ctxs[0].point("payload")
    vel = [sym.NQ + i for i in sym.Q_INDEPENDENT]
    goal_c = ca.vertcat(pay - pay_d, x[8:10] - xd[8:10], x[vel] - xd[vel])
    assert goal_c.shape[0] == GOAL_ROWS

    def gn_derivs(base: ca.SX, bsum: ca.SX, gs: ca.SX, vars_: ca.SX):
        """Gradient and Gauss-Newton Hessian: exact for the quadratic part, b'' g_z g_z^T."""
        val = base + bsum
        grad = ca.gradient(val, vars_)
        H = ca.hessian(base, vars_)[0] + gauss_newton_curvature(gs, vars_, omega, delta)
        return val, grad, H

    z = ca.vertcat(zp, v)
    lval, lgrad, lH = gn_derivs(cost_x + cost_u, b_stage, gsat, z)
    nx = prob.nx
    stage_derivs = ca.Function(
        "stage_derivs", [zp, v, w, t],
        [ca.densify(e) for e in (lval, lgrad[:nx], lgrad[nx:], lH[:nx, :nx], lH[nx:, nx:],
                                 lH[nx:, :nx])],
        ["x", "v", "w", "t"], ["l", "lx", "lu", "lxx", "luu", "lux"])
    fval, fgrad, fH = gn_derivs(cost_f, b_term, gsat_f, zp)
    if "goal_lam" in L.slots:  # lam^T c + rho / 2 |c|^2, Gauss-Newton Hessian rho J^T J
        lam, rho = W("goal_lam"), W("goal_rho")
        al = ca.dot(lam, goal_c) + rho / 2 * ca.dot(goal_c, goal_c)
        Jc = ca.jacobian(goal_c, zp)
        fval, fgrad, fH = fval + al, fgrad + ca.gradient(al, zp), fH + rho * (Jc.T @ Jc)
    terminal_derivs = ca.Function("terminal_derivs", [zp, w, t], [fval, fgrad, ca.densify(fH)],
                                  ["x", "w", "t"], ["lf", "lfx", "lfxx"])
    stage = ca.Function("stage", [zp, v, w, t], [lval, cost_x + cost_u], ["x", "v", "w", "t"],
                        ["l", "l_nobarrier"])
    terminal = ca.Function("terminal", [zp, w, t], [fval, cost_f], ["x", "w", "t"],
                           ["lf", "lf_nobarrier"])
    g = ca.Function("g", [zp, v, w, t], [g_all], ["x", "v", "w", "t"], ["g"])
    g_x = ca.Function("g_state", [zp, w, t], [g_state], ["x", "w", "t"], ["g"])
    # for the KKT residual (kbplan.ocp.kkt): every row with its dual estimate
    g_lam = ca.Function("g_lam", [zp, v, w, t], [g_all, duals(g_rows, g_sat)],
                        ["x", "v", "w", "t"], ["g", "lam"])
    g_state_lam = ca.Function("g_state_lam", [zp, w, t], [g_state, duals(gf_rows, gf_sat)],
                              ["x", "w", "t"], ["g", "lam"])
    goal = ca.Function("goal", [zp, w], [goal_c], ["x", "w"], ["c"])
    for f in (stage_derivs, terminal_derivs, stage, terminal, g, g_x, g_lam, g_state_lam, goal):
        assert not f.has_free()
    return {"stage_derivs": stage_derivs, "terminal_derivs": terminal_derivs, "stage": stage,
            "terminal": terminal, "g": g, "g_state": g_x, "g_lam": g_lam,
            "g_state_lam": g_state_lam, "goal": goal}


def _constraint_key(c: Constraint) -> tuple:
    """What the generated code of one constraint's rows depends on."""
    k: tuple = (type(c).__name__, c.structure(), c.planned, c.terminal, c.subsampled,
                c.saturate, c.params().size)
    if isinstance(c, Obstacle):
        k += (type(c.shape).__name__, c.shape.structure(), tuple(c.kept),
              tuple((c.parts[n].a, c.parts[n].b, c.pieces[n]) for n in c.kept))
    return k


def _code_key(prob: Problem, constraints: list[Constraint], layout: _Params) -> tuple:
    cons = tuple(_constraint_key(c) for c in constraints)
    slots = tuple((n, s.start, s.stop) for n, s in layout.slots.items())
    rate = tuple(np.asarray(prob.v_scale, dtype=float).tolist()) if prob.foh else None
    key = (prob.hold, prob.nx, slots, cons, SUBSAMPLES, rate)
    return key + (("reduced",) if prob.reduced else ())


# --- obstacles: one compiled function per kind, the obstacle's numbers an input ------------
#: the slots of w every obstacle's rows read, in the order of the obstacle functions' input
OBSTACLE_SHARED = (("p", sym.NP), ("dt", 1), ("d_plan", 1), ("clr_scale", 1), ("omega", 1),
                   ("delta", 1))


def obstacle_key(prob: Problem, ob: Obstacle) -> tuple:
    """What an obstacle's compiled functions depend on: its kind (shape, motion), kept parts
    and their sampling, the planner's state (size, coordinates), the sub-samples. Not its
    numbers (place, size, radii: inputs), nor its name or place in the list."""
    return (_constraint_key(ob), prob.nx, prob.coordinates, SUBSAMPLES)


def obstacle_functions(prob: Problem, ob: Obstacle) -> list[ca.Function]:
    """The barrier terms of one obstacle at one stage, on (z, shared, prm, t): z the
    planner's state, ``shared`` the numbers of ``OBSTACLE_SHARED``, ``prm`` the obstacle's
    ``params()``, t the stage time:

    * ``obst_derivs`` -> (l, l_z, l_zz): the sum of the barriers of its saturated rows, its
      gradient and the Gauss-Newton Hessian of the barriers (the rows do not depend on the
      decisions);
    * ``obst_value`` -> (l, min of the rows) for the rollout's log;
    * ``obst_g`` -> the unsaturated rows (Ipopt's and the reports' g)."""
    z = ca.SX.sym("x", prob.nx)
    L = _Params()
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


def obstacle_tag(prob: Problem, ob: Obstacle) -> str:
    """The readable name of an obstacle kind's library: shape and motion, hold, coordinates
    and a digest of ``obstacle_key`` (``kbplan.codegen.describe`` reads the first two)."""
    import hashlib

    digest = hashlib.sha1(repr(obstacle_key(prob, ob)).encode()).hexdigest()[:8]
    return f"kbplan_obst_{ob.shape.structure()}_{prob.hold}_{prob.coordinates}_{digest}"


def compiled_obstacle(prob: Problem, ob: Obstacle) -> dict[str, ca.Function]:
    """:func:`obstacle_functions` of an obstacle's kind, compiled once (any obstacle of the
    same kind, anywhere, of any size, in any task, shares the library)."""
    return compiled_once(obstacle_tag(prob, ob), obstacle_key(prob, ob),
                         lambda: obstacle_functions(prob, ob))


def _assemble(prob: Problem, base: dict[str, ca.Function],
              terms: list[tuple[dict[str, ca.Function], slice]]) -> dict[str, ca.Function]:
    """The stage and terminal functions of ``prob`` (signatures of ``_build_symbolic``'s)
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
