"""The optimal control problem of paper Sec. 3.2, built once and handed to every backend.

Cost (eq. 10), with controls normalized by their bounds (u_n = u / u_scale, u_scale the larger
magnitude of the two bounds of each control)::

    J = (x_N - x_d)^T Qf (x_N - x_d) + sum_k (x_k - x_d)^T Q (x_k - x_d) + u_n,k^T R u_n,k

Inequalities g_j(x, u) >= 0, each normalized to order one:

* state bounds (11) on d4, d6, d8 and the sway angles: (x - lo) / (hi - lo), (hi - x) / (hi - lo);
* control bounds (12): the same on u;
* obstacles (13), generalized: each kept crane part's signed distance from each obstacle minus
  d_safe and the planning margins (``kbplan.ocp.constraints.obstacles``), at the node and at
  mid-step (``kbplan.ocp.build.SUBSAMPLES``), in units of ``clearance_scale``. For the
  barrier it is saturated, s(y) = y / sqrt(1 + y^2): the barrier then repels near the sphere
  but does not reward distance far from it. For Ipopt the unsaturated y >= 0 is the hard
  constraint.

The relaxed log barrier (eqs. 16-17, ``kbplan.ocp.barrier_terms``) of every g_j is added to
the stage cost for DDP. Runtime numbers (targets, weights, bounds, obstacles, omega, delta) are
function inputs ``w`` (their slots: ``kbplan.ocp.layout``), so a barrier schedule or another
scenario needs no recompile: the cost and bounds are compiled per problem structure without
obstacles (``kbplan.ocp.build``), and each kind of obstacle once, its functions called with
each obstacle's numbers (``Problem.compiled``, ``kbplan.ocp.obstacle_code``), so any number
and mix of obstacles of known kinds compiles nothing.
"""

from __future__ import annotations

import copy
import hashlib
import time
from dataclasses import dataclass, replace
from functools import cached_property

import casadi as ca
import numpy as np

from kbplan.codegen import compiled_once, mapped, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.model import (
    CraneModel,
    compiled_steps,
    dynamics_tag,
    foh_step_functions,
    reduced_full_state,
    reduced_state,
    state_size,
)
from kbplan.ocp.build import build_symbolic, code_key
from kbplan.ocp.constraints import (
    BOUNDED_STATES,
    Constraint,
    Obstacle,
    build_constraints,
    rate_limits,
)
from kbplan.ocp.layout import Layout, fill_w, problem_layout
from kbplan.ocp.obstacle_code import (
    OBSTACLE_SHARED,
    assemble,
    compiled_obstacle,
    obstacle_key,
    obstacle_tag,  # noqa: F401  (imported from here by callers)
)
from kbplan.ocp.parameters import ParameterEdits
from kbplan.ocp.scenario import (
    Barrier,
    Bounds,
    DDPSettings,
    IpoptSettings,
    Scenario,
    crane_model,
    task_states,
)

__all__ = ["BOUNDED_STATES", "Problem", "build_problem"]


@dataclass
class Problem(ParameterEdits):
    """Everything a backend needs: model, start, goal, horizon, cost, constraints; the
    setters of its parameter vector w are ``ParameterEdits``'s (kbplan.ocp.parameters).
    The scenario is resolved once, by ``build_problem``: the bounds, the rate limits and the
    solvers' settings are fields of their own, which the solvers and the executions read
    instead of the scenario."""

    scenario: Scenario
    model: CraneModel
    x0: np.ndarray
    xg: np.ndarray
    u_hold: np.ndarray
    u_scale: np.ndarray
    N: int
    dt: float
    w: np.ndarray
    layout: Layout
    constraints: list[Constraint]
    # the scenario resolved once: what the solvers and the executions read of it
    bounds: Bounds  # the planning bounds (strokes, controls, sway), as validated
    rate_limits: tuple[float, ...] | None  # bounds.u_rate_max as numbers, N/s (N m/s)
    ddp_settings: DDPSettings  # solver.ddp
    barrier_settings: Barrier  # the barrier and its schedule
    ipopt_settings: IpoptSettings  # solver.ipopt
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
        return code_key(self, self.constraints, self.layout)

    @cached_property
    def symbolic(self) -> dict[str, ca.Function]:
        """The stage and terminal functions with every constraint's rows in one SX graph
        each (Ipopt's transcription; DDP evaluates the same terms as ``compiled``)."""
        # built once per problem structure in this process
        return remembered("symbolic", self.code_key, lambda: build_symbolic(self))

    @cached_property
    def base_layout(self) -> Layout:
        """The layout of w without the obstacles' slots: a prefix of ``layout`` (the
        obstacles are the last constraints)."""
        base = Layout()
        for name, s in self.layout.slots.items():
            if name not in self._obstacle_slots:
                assert s.start == base.n, "the obstacles' slots must end w"
                base.add(name, s.stop - s.start)
        return base

    def base_part(self, w: np.ndarray) -> np.ndarray:
        """The prefix of w that is w of ``base_layout`` (the obstacles' slots end w): what
        the functions without obstacle rows (``base_symbolic``) take."""
        return w[:self.base_layout.n]

    @property
    def _obstacle_slots(self) -> set[str]:
        return {f"c{i}" for i, c in enumerate(self.constraints) if isinstance(c, Obstacle)}

    @cached_property
    def base_key(self) -> tuple:
        """``code_key`` of the problem without its obstacles: what the compiled cost and
        bound code (``base_symbolic``) depends on. Equal for any mix of obstacles."""
        return code_key(self, [c for c in self.constraints if not isinstance(c, Obstacle)],
                         self.base_layout)

    @cached_property
    def base_symbolic(self) -> dict[str, ca.Function]:
        """``symbolic`` without the obstacles' rows, on w of ``base_layout``."""
        return remembered("symbolic_base", self.base_key,
                          lambda: build_symbolic(self, self.base_layout, obstacles=False))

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
        return remembered("assembled", key, lambda: assemble(self, base, terms))

    def obstacle_terms(self) -> list[tuple[dict[str, ca.Function], slice]]:
        """(compiled obstacle functions, the obstacle's slice of w) of every planned
        obstacle, in row order (``kbplan.ocp.obstacle_code.obstacle_functions``)."""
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
    constraints = build_constraints(scenario, model, x0)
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
    L = problem_layout(scenario, constraints)
    w = fill_w(L, scenario, model, xg, u_scale, constraints)
    prob = Problem(scenario, model, x0, xg, u_hold, u_scale, scenario.task.N, scenario.task.dt,
                   w, L, constraints, bounds=b, rate_limits=rates,
                   ddp_settings=scenario.solver.ddp, barrier_settings=scenario.barrier,
                   ipopt_settings=scenario.solver.ipopt,
                   hold=hold, rate_scale=rate_scale, coordinates=scenario.task.coordinates)
    prob.setup_time_s = time.perf_counter() - t0
    return prob
