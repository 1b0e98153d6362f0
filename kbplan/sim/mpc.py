"""Receding-horizon DDP in the loop: the continuous crane (``kbplan.sim.execute``'s plant)
controlled by replanning every period.

Every period P (a whole multiple of the plan's dt) the controller

1. measures the plant's state (plus seeded Gaussian noise, optional);
2. predicts it one control delay ahead with its own model (the nominal crane, the commands
   already sent, one RK4 step per held command) when there is a delay;
3. shifts its previous solution by the time elapsed (states, controls and feedback gains; the
   tail repeats the last node), rolls the shifted controls out from the new start with the
   shifted gains (v = v_bar + K (x - x_bar): the warm start) and
4. improves it with DDP on the receding horizon of the scenario's N nodes to the goal: one
   iteration (``rti``: a backward pass and a line search) or iterations until the stage
   converges or a time budget runs out (``converge``);
5. sends the plan's controls for the next period (held, zoh). A cycle whose measured time
   (measurement to command, by ``clock``) exceeds the period is an overrun: its plan is
   discarded and the plant runs on with the previous plan's next control, as a real controller
   would; the next cycle warm-starts from that previous plan.

The problem is built and compiled once; start state and obstacle data change per cycle as
data (x0 is X[0] of the rollout, obstacles are numbers in ``w``). The planner's barrier is the
last stage of the scenario's schedule (fixed). Disturbances the planner does not know: payload
mass and cable length scale, control delay (the planner knows its length), force gusts on the
payload, obstacles that move differently from what was planned or appear at a given time.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from kbplan.codegen import accumulated, mapped, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.params import PARAM_INDEX
from kbplan.errors import KbplanError, UnreachableError
from kbplan.ocp.constraints import Obstacle, SwayBound, rate_limits
from kbplan.ocp.evaluate import Run, hard_violations
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Scenario, pose_state
from kbplan.ocp.verify import verify
from kbplan.sim.execute import (
    Simulation,
    _judge,
    _points,
    plant_parameters,
    plant_step,
    plant_step_forced,
)
from kbplan.solvers.ddp import (
    DDPSolver,
    Iterate,
    NotPositiveDefinite,
    _Buffered,
    last_stage,
    reg_after_step,
    reg_increase,
    shrink_barrier,
    stage_converged,
    undamp,
)

MODES = ("rti", "converge")
HORIZONS = ("shrink", "recede")
PREDICT_STEP = 0.01  # s, the RK4 step of the delay prediction
CABLE_STEP = 0.02  # the cable estimate moves at most this fraction of the nominal per cycle
REPLAN_MARGIN = 0.15  # a multi-start cycle leaves this fraction of the period unused (an
# iteration's time varies with the machine's load: the period must not be overrun)
PARK = np.array([0.0, 0.0, -1.0e4])  # where a sphere the planner does not know yet sits in w


@dataclass
class Gust:
    """A force ``force`` (N, world x, y, z) on the payload from ``t`` for ``duration`` s."""

    t: float
    duration: float
    force: tuple[float, float, float]

    def at(self, t: float) -> np.ndarray:
        on = self.t <= t + 1e-12 and t < self.t + self.duration - 1e-12
        return np.asarray(self.force, dtype=float) if on else np.zeros(3)


@dataclass
class MovingSphere:
    """A sphere whose true centre moves with ``velocity`` (m/s) from ``moves_at`` to
    ``stops_at`` (s), starting at ``center``. The planner knows it only from ``appears_at``
    on (then it sees where it is and how fast it moves); before, a scenario obstacle it
    ``replaces`` (name) is planned where the scenario puts it, a new one not at all."""

    center: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moves_at: float = 0.0
    stops_at: float = math.inf
    appears_at: float = 0.0
    name: str = ""
    replaces: str | None = None

    def center_at(self, t: np.ndarray | float) -> np.ndarray:
        """The true centre at time(s) t, (3,) or (n, 3)."""
        tt = np.clip(np.asarray(t, dtype=float) - self.moves_at, 0.0,
                     self.stops_at - self.moves_at)
        return np.asarray(self.center) + tt[..., None] * np.asarray(self.velocity)

    def speed_at(self, t: float) -> float:
        return float(np.linalg.norm(self.velocity)) if self.moves_at <= t < self.stops_at \
            else 0.0


@dataclass
class MPCSettings:
    period: float = 0.1  # s, a whole multiple of the plan's dt
    mode: str = "rti"  # rti | converge
    horizon: str = "shrink"  # shrink: to the scenario's end time; recede: N nodes from now
    sway_margin_deg: float = 0.5  # the planner keeps the sway this much inside the
    # scenario's planning bound (phi_max_deg - margins.sway_deg)
    clearance_margin_m: float = 0.0  # and the obstacles this much farther than d_safe
    sphere_growth: float = 0.5  # a seen moving sphere grows by this many periods of travel
    predict_s: float | None = None  # a seen sphere is predicted along the velocity it is seen
    # moving with this long, then held (None: over the whole horizon, constant velocity)
    replan_cycles: int = 5  # cycles of multi-start replanning after the scene changes
    detour_m: float = 1.0  # how far the detour starts displace a sphere
    detour_iterations: int = 3  # DDP iterations per detour start and stage
    feasible_tol: float = 0.02  # a plan whose worst normalized row violation is at most this
    # (the relaxed barrier's slack) counts as feasible
    estimate_mass: bool = True  # estimate the payload mass from the measured motion
    recover: bool = True  # rti: a cycle whose plan leaves the planned bounds by more than
    # recover_tol (the worst normalized row violation) iterates on (as converge does) within
    # its budget
    recover_tol: float = 0.1
    estimate_gain: float = 0.5  # the estimate moves this fraction to each cycle's fit
    estimate_cable: bool = False  # estimate the cable length too (and plan to the goal's
    # rest state for it: the payload's goal is a position)
    substeps: int | None = None  # integrator steps per plan interval of the controller's
    # model (None: the scenario's task.substeps)
    fine_nodes: int = 10  # horizons of at most this many nodes are planned on a finer model
    # (the shrinking horizon's last cycles, where its cost is small; 0: never)
    fine_substeps: int | None = None  # its integrator steps per interval (None: twice the
    # controller's)
    budget_s: float | None = None  # converge: time budget per cycle (default: 0.8 x period)
    threads: int = 1  # threads for the stages' derivatives in a cycle (the same numbers on
    # any count): one, whatever the scenario's solver.ddp.threads. Between two cycles the
    # plant runs on one core and the other goes idle; waking it costs more than it saves:
    # on static_obstacles_executable, median cycle 4.2-4.4 ms with one thread, 4.6-5.5 ms
    # with two (docs/speed.md)
    max_iter: int = 50  # converge: at most this many iterations per cycle
    mass_scale: float = 1.0
    cable_scale: float = 1.0
    delay_s: float = 0.0  # control delay, a whole multiple of dt
    compensate_delay: bool = True  # plan from the state predicted one delay ahead
    gusts: list[Gust] = field(default_factory=list)
    spheres: list[MovingSphere] = field(default_factory=list)
    noise_q: float = 0.0  # std of the measurement noise on q (m or rad)
    noise_qd: float = 0.0  # std on q' (m/s or rad/s)
    seed: int = 0
    dt: float = 1e-3  # plant RK4 step, s
    saturate: bool = True
    name: str = ""

    def validate(self, dt_plan: float) -> None:
        if self.mode not in MODES:
            raise KbplanError(f"mode {self.mode!r}: allowed {', '.join(MODES)}")
        if self.horizon not in HORIZONS:
            raise KbplanError(f"horizon {self.horizon!r}: allowed {', '.join(HORIZONS)}")
        for key in ("sway_margin_deg", "clearance_margin_m"):
            v = getattr(self, key)
            if not (math.isfinite(v) and 0 <= v <= 5):
                raise KbplanError(f"{key} = {v!r}: allowed 0 .. 5")
        for key, lo, hi in (("period", 1e-3, 10.0), ("mass_scale", 0.1, 10.0),
                            ("cable_scale", 0.1, 10.0), ("delay_s", 0.0, 10.0),
                            ("noise_q", 0.0, 1.0), ("noise_qd", 0.0, 10.0), ("dt", 1e-5, 1.0)):
            v = getattr(self, key)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise KbplanError(f"{key} = {v!r}: allowed {lo:g} .. {hi:g}")
        m = self.period / dt_plan
        if abs(m - round(m)) > 1e-9 or round(m) < 1:
            raise KbplanError(f"period = {self.period:g} s: must be a whole multiple of the "
                              f"plan's dt = {dt_plan:g} s")
        for key in ("period", "delay_s"):
            v = getattr(self, key)
            if abs(v / self.dt - round(v / self.dt)) > 1e-9:
                raise KbplanError(f"{key} = {v:g} s: must be a whole multiple of the plant "
                                  f"step dt = {self.dt:g} s")
        if self.predict_s is not None and not (math.isfinite(self.predict_s)
                                               and self.predict_s >= 0):
            raise KbplanError(f"predict_s = {self.predict_s!r}: allowed >= 0 s (or none: the "
                              "whole horizon)")
        for key in ("replan_cycles", "detour_iterations"):
            if getattr(self, key) < 0:
                raise KbplanError(f"{key} = {getattr(self, key)}: allowed >= 0")
        if not (math.isfinite(self.detour_m) and self.detour_m >= 0):
            raise KbplanError(f"detour_m = {self.detour_m!r}: allowed >= 0 m")
        if not (math.isfinite(self.feasible_tol) and self.feasible_tol >= 0):
            raise KbplanError(f"feasible_tol = {self.feasible_tol!r}: allowed >= 0")
        for key in ("substeps", "fine_substeps"):
            v = getattr(self, key)
            if v is not None and not 1 <= v <= 10:
                raise KbplanError(f"{key} = {v}: allowed 1 .. 10")
        if self.fine_nodes < 0:
            raise KbplanError(f"fine_nodes = {self.fine_nodes}: allowed >= 0")
        if self.max_iter < 1:
            raise KbplanError(f"max_iter = {self.max_iter}: allowed >= 1")
        if isinstance(self.threads, bool) or not 1 <= self.threads <= 64:
            raise KbplanError(f"threads = {self.threads!r}: allowed 1 .. 64")
        if self.budget_s is not None and not self.budget_s > 0:
            raise KbplanError(f"budget = {self.budget_s!r} s: allowed > 0")
        for g in self.gusts:
            if not (g.duration > 0 and len(g.force) == 3):
                raise KbplanError(f"gust {g}: duration > 0 and a force (fx, fy, fz) needed")
        for s in self.spheres:
            if not s.radius > 0:
                raise KbplanError(f"sphere {s.name or s.center}: radius {s.radius} must be > 0")

    def default_name(self) -> str:
        parts = [self.mode, f"p{self.period:g}"]
        if self.horizon != "shrink":
            parts.append(self.horizon)
        if self.substeps is not None:
            parts.append(f"sub{self.substeps}")
        if self.fine_nodes != MPCSettings.fine_nodes or self.fine_substeps is not None:
            parts.append(f"fine{self.fine_nodes}" + (f"x{self.fine_substeps}"
                                                     if self.fine_substeps else ""))
        for key, label in (("mass_scale", "mass"), ("cable_scale", "cable")):
            if getattr(self, key) != 1.0:
                parts.append(f"{label}{getattr(self, key):g}")
        if self.delay_s:
            parts.append(f"delay{self.delay_s:g}")
        if self.gusts:
            parts.append(f"gust{len(self.gusts)}")
        if self.spheres:
            parts.append(f"sphere{len(self.spheres)}")
        if self.noise_q or self.noise_qd:
            parts.append(f"noise_s{self.seed}")
        return "_".join(parts)


@dataclass
class Cycle:
    """One replanning cycle."""

    t: float  # when the state was measured, s
    t_plan: float  # time of the plan's node 0 (t + delay), s
    solve_time_s: float  # measured: measurement to command
    iterations: int
    status: str  # step | no_step | indefinite | converged | budget | max_iter | recover | overrun
    overrun: bool
    cost: float  # the plan's cost with barrier terms
    x_measured: np.ndarray
    x_start: np.ndarray  # the state the plan starts from (predicted when delayed)
    plan_x: np.ndarray  # (N+1, 20) the plan of this cycle (NaN when overrun)
    plan_u: np.ndarray  # (N, 4) physical units
    mass_estimate: float = math.nan  # the payload mass the cycle planned with, kg


@dataclass
class MPCRun:
    """A closed-loop run: the executed motion (as a simulation) and every cycle."""

    name: str
    settings: MPCSettings
    sim: Simulation
    cycles: list[Cycle]
    offline: Run
    wall_time_s: float = 0.0

    obstacle_names: list[str] = field(default_factory=list)

    def attrs(self) -> dict[str, object]:
        """Every setting as a flat mapping (for the file)."""
        a: dict[str, object] = {}
        for k, v in asdict(self.settings).items():
            if k in ("gusts", "spheres"):
                a[k] = json.dumps(v)
            elif v is None:
                a[k] = "none"
            elif k != "name":
                a[k] = v
        a.update(run=self.offline.name, hold=self.sim.hold, feedback="mpc",
                 wall_time_s=self.wall_time_s)
        return a

    @property
    def solve_times(self) -> np.ndarray:
        return np.array([c.solve_time_s for c in self.cycles])

    @property
    def overruns(self) -> int:
        return sum(c.overrun for c in self.cycles)

    @property
    def feasible(self) -> bool:
        return self.sim.feasible

    def timing(self) -> dict[str, float]:
        st = self.solve_times
        return {"solve_time_median_s": float(np.median(st)),
                "solve_time_p99_s": float(np.percentile(st, 99)),
                "solve_time_max_s": float(st.max()), "overruns": float(self.overruns),
                "cycles": float(len(st)),
                "iterations_mean": float(np.mean([c.iterations for c in self.cycles]))}


# --- parsing of the command line's specs -------------------------------------------------

def _kv(spec: str, what: str) -> dict[str, str]:
    out = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        if "=" not in part:
            raise KbplanError(f"{what} {spec!r}: {part!r} is not key=value")
        k, v = part.split("=", 1)
        out[k.strip().lower()] = v.strip()
    return out


def _num(d: dict[str, str], key: str, what: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise KbplanError(f"{what}: {key}= missing")
        return default
    try:
        v = float(d.pop(key))
    except ValueError:
        raise KbplanError(f"{what}: {key} must be a number") from None
    if math.isnan(v):
        raise KbplanError(f"{what}: {key} must be a number")
    return v


def _vec(d: dict[str, str], key: str, what: str, default: tuple | None = None) -> tuple:
    if key not in d:
        if default is None:
            raise KbplanError(f"{what}: {key}=X/Y/Z missing")
        return default
    raw = d.pop(key)
    try:
        v = tuple(float(a) for a in raw.split("/"))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(a) for a in v):
        raise KbplanError(f"{what}: {key}={raw!r} must be three numbers X/Y/Z")
    return v


def parse_disturbance(spec: str) -> Gust | MovingSphere:
    """``gust:t=1.5,duration=0.5,force=2000/0/0`` or
    ``sphere:center=X/Y/Z,radius=R[,velocity=VX/VY/VZ][,moves_at=S][,stops_at=S]
    [,appears_at=S][,name=N][,replaces=NAME]``."""
    kind, _, rest = spec.partition(":")
    kind = kind.strip().lower()
    what = f"--disturbance {spec!r}"
    d = _kv(rest, "--disturbance")
    if kind == "gust":
        g = Gust(_num(d, "t", what), _num(d, "duration", what), _vec(d, "force", what))
    elif kind == "sphere":
        name, replaces = d.pop("name", ""), d.pop("replaces", None)
        g = MovingSphere(_vec(d, "center", what), _num(d, "radius", what),
                         _vec(d, "velocity", what, (0.0, 0.0, 0.0)),
                         _num(d, "moves_at", what, 0.0), _num(d, "stops_at", what, math.inf),
                         _num(d, "appears_at", what, 0.0), name, replaces)
    else:
        raise KbplanError(f"{what}: kind {kind!r}: allowed gust, sphere")
    if d:
        raise KbplanError(f"{what}: unknown key(s) {', '.join(sorted(d))}")
    return g


def parse_noise(spec: str) -> tuple[float, float]:
    """``q=STD,qd=STD`` -> (std on q, std on q')."""
    d = _kv(spec, "--noise")
    q, qd = _num(d, "q", f"--noise {spec!r}", 0.0), _num(d, "qd", f"--noise {spec!r}", 0.0)
    if d:
        raise KbplanError(f"--noise {spec!r}: unknown key(s) {', '.join(sorted(d))}; "
                          "allowed q, qd")
    return q, qd


# --- the controller ----------------------------------------------------------------------

def final_barrier(sc: Scenario) -> tuple[float, float]:
    """(omega, delta) of the last stage of the scenario's barrier schedule."""
    b = sc.barrier
    omega, delta = b.omega, b.delta
    while not last_stage(omega, b):
        omega, delta = shrink_barrier(omega, delta, b)
    return omega, delta


def _sphere(sc: Scenario, **fields: object):  # noqa: ANN202  (a scenario Sphere)
    from kbplan.ocp.scenario import Sphere

    return Sphere.model_validate(fields)


def _still(c: tuple[float, ...]) -> list[dict[str, object]]:
    """A two-waypoint path standing at c (the planner's slot for a seen sphere's prediction:
    the waypoints are numbers of w)."""
    return [{"t": 0.0, "at": list(map(float, c))}, {"t": 1.0, "at": list(map(float, c))}]


def mpc_scenario(sc: Scenario, spheres: list[MovingSphere]) -> Scenario:
    """The scenario the controller plans with: the spheres that are not in it appended (each
    one obstacle slot of w; parked far away while unknown), and every disturbance sphere (new
    or replaced) with a two-waypoint path, so the planner can predict it along the velocity
    it observes (the waypoints are numbers of w: the code is compiled once)."""
    names = [s.name for s in sc.obstacles.spheres]
    own = list(sc.obstacles.spheres)
    new = []
    for i, s in enumerate(spheres):
        if s.replaces is not None:
            if s.replaces not in names:
                raise KbplanError(f"sphere replaces={s.replaces!r}: no such obstacle; "
                                  f"obstacles: {', '.join(map(str, names)) or 'none'}")
            j = names.index(s.replaces)
            r = own[j].radius
            if abs(r - s.radius) > 1e-12:
                raise KbplanError(f"sphere replaces={s.replaces!r}: radius={s.radius:g} must "
                                  f"be the obstacle's own, {r:g} m (it moves, it keeps its size)")
            if own[j].path is not None:
                raise KbplanError(f"sphere replaces={s.replaces!r}: the obstacle has a path; "
                                  "only a standing or constant-velocity one can be replaced")
            if own[j].velocity is not None:
                raise KbplanError(f"sphere replaces={s.replaces!r}: the obstacle moves; only "
                                  "a standing one can be replaced")
            own[j] = _sphere(sc, **{**own[j].model_dump(exclude_none=True),
                                    "path": _still(own[j].center)})
            continue
        new.append(_sphere(sc, name=s.name or f"moving {i + 1}", center=list(s.center),
                           radius=s.radius, path=_still(s.center)))
    if not spheres:
        return sc
    obs = sc.obstacles.model_copy(update={"spheres": [*own, *new]})
    return sc.model_copy(update={"obstacles": obs})


def truth_scenario(sc: Scenario, spheres: list[MovingSphere], horizon: float) -> Scenario:
    """The scenario with the disturbance spheres where they truly are (a piecewise-linear path
    from ``moves_at`` to ``stops_at``): the executed motion is judged against it."""
    if not spheres:
        return sc
    names = [s.name for s in sc.obstacles.spheres]
    own = list(sc.obstacles.spheres)
    new = []
    for i, s in enumerate(spheres):
        t1 = s.stops_at if math.isfinite(s.stops_at) else max(horizon, s.moves_at) + 1.0
        t0 = s.moves_at if t1 > s.moves_at else t1 - 1.0
        path = [{"t": t0, "at": list(map(float, s.center_at(t0)))},
                {"t": t1, "at": list(map(float, s.center_at(t1)))}]
        if s.replaces is not None:
            j = names.index(s.replaces)
            own[j] = own[j].model_copy(update={"velocity": None, "path": None})
            own[j] = _sphere(sc, **{**own[j].model_dump(exclude_none=True), "path": path})
        else:
            new.append(_sphere(sc, name=s.name or f"moving {i + 1}", center=list(s.center),
                               radius=s.radius, path=path))
    obs = sc.obstacles.model_copy(update={"spheres": [*own, *new]})
    return sc.model_copy(update={"obstacles": obs})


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
        self.ddp = sc.solver.ddp.model_copy(update={"threads": settings.threads})
        sizes = range(2, N + 1) if settings.horizon == "shrink" else (N,)
        # the finer model (``fine``, the same problem on more integrator steps) plans the
        # horizons of at most fine_nodes nodes: built and compiled here, once
        self.fine_nodes = settings.fine_nodes if fine is not None else 0
        self.solvers = {n: DDPSolver((problem if fine is None or n > self.fine_nodes
                                      else fine).with_horizon(n), self.ddp) for n in sizes}
        self.m = int(round(settings.period / problem.dt))  # nodes per period
        omega, delta = final_barrier(sc)
        w = problem.with_barrier(omega, delta)
        L = problem.layout
        w[L.slots["d_safe"]] += settings.clearance_margin_m
        w[L.slots["d_plan"]] += settings.clearance_margin_m  # what the obstacle rows read
        for i, c in enumerate(problem.constraints):
            if isinstance(c, SwayBound):
                # the controller's margin inside the scenario's planning bound: the plant
                # swings between the nodes, and a replan after a disturbance needs room
                tight_deg = c.phi_max_deg - c.margin_deg - settings.sway_margin_deg
                if tight_deg <= 0:  # a bound of zero width (its rows divide by it) or inverted
                    raise KbplanError(
                        f"sway margin {settings.sway_margin_deg:g} deg: the controller's sway "
                        f"bound bounds.phi_max_deg - margins.sway_deg - the margin = "
                        f"{c.phi_max_deg:g} - {c.margin_deg:g} - {settings.sway_margin_deg:g} "
                        f"= {tight_deg:g} deg must stay above 0")
                tight = math.radians(tight_deg)
                w[L.slots[f"c{i}"]] = [v for _ in c.indices for v in (-tight, tight)]
        self.w = w
        self.xg = problem.xg.copy()  # the goal's rest state on the controller's crane
        # the obstacles' slots of w, in obstacle order: the shape's numbers (a sphere: centre,
        # radius and, when it may move, its velocity); the part radii follow
        self.obs_slots = [slice(L.slots[f"c{i}"].start,
                                L.slots[f"c{i}"].start + c.shape.params().size)
                          for i, c in enumerate(problem.constraints) if isinstance(c, Obstacle)]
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
        t0 = settings.delay_s if settings.compensate_delay else 0.0
        self.plan = (t0, Z.copy(), V.copy(), Kf)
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
        P = self.s.period
        # the scenario's own moving obstacles: their motion in the plan's time (node 0 at
        # t_plan; the stage times of a solve start at 0)
        for i, o in enumerate(self.prob.obstacles):
            m = o.shape.motion
            if i in self.slot_of or not m.moves:
                continue
            sl = self.obs_slots[i]
            if m.velocity is not None:
                w[sl.start:sl.start + 3] = o.shape.anchor + m.velocity * t_plan
            else:
                k = sl.start + 3 + o.shape.n_own
                w[k:k + len(m.path)] = m.times - t_plan
        for sp, i in zip(self.s.spheres, self.slot_of, strict=True):
            sl = self.obs_slots[i]
            if t + 1e-12 < sp.appears_at:
                if sp.replaces is None:
                    w[sl] = [*PARK, sp.radius, 0.0, 1.0, *PARK, *PARK]
                continue  # a replaced obstacle stays where the scenario puts it
            v = np.asarray(sp.velocity, dtype=float) if sp.speed_at(t) > 0 else np.zeros(3)
            c = sp.center_at(t) + v * (t_plan - t)
            T = max(self.predict_s, 1e-3)
            w[sl] = [*c, sp.radius + self.s.sphere_growth * sp.speed_at(t) * P, 0.0, T,
                     *c, *(c + v * T)]
        return w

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
        Xs[0] = x_start
        n = len(Vs)
        solver = self.solvers[n]
        cur = solver.rollout(Xs, Vs, Ks, np.zeros((n, sym.NU)), 0.0, w)
        if not np.isfinite(cur.cost):  # the gains do not hold the shifted plan: open loop
            cur = solver.open_loop(x_start, Vs, w)
        return solver, cur, Ks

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
        if mode == "rti" and self.s.recover and plan.metrics[2] > self.s.recover_tol and \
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
        its, status = 0, "no_step"
        if limit is None:
            limit = 1 if mode == "rti" else self.s.max_iter
        while its < limit:
            try:
                K, d, dv1, dv2 = solver.backward(cur.X, cur.V, w, self.mu)
            except NotPositiveDefinite:
                self.mu = reg_increase(self.mu, self.ddp)
                status = "indefinite"
                if self.mu > self.ddp.reg_max or deadline():
                    self.mu = min(self.mu, self.ddp.reg_max)
                    break
                continue
            alpha, trial, _ = solver.line_search(cur, K, d, dv1, dv2, w)
            mu_used = self.mu
            Kf = K
            if trial is None:
                self.mu = reg_increase(self.mu, self.ddp)
                status = "no_step"
                if self.mu > self.ddp.reg_max or mode == "rti" or deadline():
                    self.mu = min(self.mu, self.ddp.reg_max)
                    break
                continue
            rel = (cur.cost - trial.cost) / max(1e-12, abs(cur.cost))
            done = stage_converged(dv1, cur.cost, rel, self.ddp)
            cur, its = trial, its + 1
            self.mu = reg_after_step(self.mu, alpha, self.ddp)
            status = "step"
            if mode == "converge":
                if done:
                    lower = undamp(mu_used, self.ddp)
                    if lower is None:
                        status = "converged"
                        break
                    self.mu = lower
                if deadline():
                    status = "budget"
                    break
                if its >= limit:
                    status = "max_iter"
        return cur, Kf, its, status

    def point_offsets(self, i: int) -> list[int]:
        """Where obstacle ``i``'s points sit in its slot of w (``Shape.params``: the anchor
        (3), the shape's own numbers, then its motion's: a path's times, then its waypoints,
        3 each): the anchor's offset and each waypoint's."""
        shape = self.prob.obstacles[i].shape
        out = [0]
        path = shape.motion.path
        if path is not None:
            first = 3 + shape.n_own + len(path)
            out += [first + 3 * j for j in range(len(path))]
        return out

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
        moves = []  # per seen sphere: its slot's start, its points' offsets, its 6 directions
        for i in seen:
            sl = self.obs_slots[i]
            c = w[sl.start:sl.start + 3]
            radial = np.array([c[0], c[1], 0.0])
            radial = radial / max(1e-9, np.linalg.norm(radial))
            side = np.array([-radial[1], radial[0], 0.0])
            moves.append((sl.start, self.point_offsets(i),
                          [up, radial, side, -side, -radial, -up]))
        for k in range(6):
            wc = w.copy()
            for start, offsets, dirs in moves:
                d = dirs[k] * self.s.detour_m
                for j in offsets:  # the anchor and the path's waypoints
                    wc[start + j:start + j + 3] += d
            out.append(wc)
        return out

    def hold_w(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """w of the safety fallback: the goal is to come to rest where the crane is (``x``),
        on the holding forces there; the obstacles as in ``w``."""
        wh = w.copy()
        xd = np.concatenate([x[:sym.NX // 2], np.zeros(sym.NX // 2)])
        wh[self.prob.layout.slots["xd"]] = xd
        self._goal_forces(wh, xd)
        return wh

    def _goal_forces(self, w: np.ndarray, x_goal: np.ndarray) -> None:
        """Into ``w``: the holding forces at ``x_goal`` on the controller's crane, which the
        cost ends on (and, with the smooth preset, measures effort from)."""
        L, prob = self.prob.layout, self.prob
        if "u_goal" in L.slots:
            u = prob.model.holding_controls(x_goal) / prob.u_scale
            w[L.slots["u_goal"]] = u
            if prob.scenario.weights.preset == "smooth":
                w[L.slots["v_ref"]] = u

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
        few = max(1, self.s.detour_iterations)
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
            cur = solver.rollout(cur.X, cur.V, K, np.zeros((len(cur.V), sym.NU)), 0.0, w)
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
        start = solver.rollout(warm.X, warm.V, Ks, np.zeros((len(warm.V), sym.NU)), 0.0, wh)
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
        m = self.prob.model
        m.p[PARAM_INDEX[name]] = value
        self.w[self.prob.layout.slots["p"]] = m.p
        self._goal_forces(self.w, self.xg)

    def set_cable(self, length: float) -> bool:
        """Plan with cable length ``length`` (m): the model's parameter, w's copy, and the
        goal: the rest state that puts the payload at the scenario's goal position with this
        cable (inverse kinematics, ``pose_state``; the boom tip is the payload's position
        raised by the cable, so the model's own cable length is kept and the payload goal
        raised by the difference) and its holding forces. A goal given as joints stays. False
        (and nothing changed) when no rest state reaches the goal with this cable."""
        m, L = self.prob.model, self.prob.layout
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
            self.w[L.slots["xd"]] = xg
        self._set_param("payload.cable_length", length)
        return True

    def accept(self, t_plan: float, plan: Iterate, Kf: np.ndarray) -> None:
        self.plan = (t_plan, plan.X, plan.V, Kf)


def shift_plan(X: np.ndarray, V: np.ndarray, Kf: np.ndarray,
               k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plan moved ``k`` nodes ahead: node j of the result is node j + k of the plan; nodes
    past the end repeat the last state, control and gain."""
    N = len(V)
    k = max(0, k)
    ix = np.minimum(np.arange(N + 1) + k, N)
    iu = np.minimum(np.arange(N) + k, N - 1)
    return X[ix].copy(), V[iu].copy(), Kf[iu].copy()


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
    sc = problem.scenario
    msc = mpc_scenario(sc, s.spheres)
    if s.substeps is not None and s.substeps != sc.task.substeps:
        msc = msc.model_copy(update={"task": msc.task.model_copy(
            update={"substeps": s.substeps})})
    mprob = problem if msc is sc else build_problem(msc)
    # the controller's own copy of the crane (its payload mass is estimated online); the
    # compiled pieces are made before the copies, so the solvers of every horizon share them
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
    ctl = Controller(mprob, offline, s, fine)
    rng = np.random.default_rng(s.seed)
    foh = mprob.foh

    h = s.dt
    nP = int(round(s.period / h))  # plant steps per period
    nd = int(round(s.delay_s / h))
    n_node = int(round(problem.dt / h))
    C = int(round(sc.task.horizon / s.period))
    M = C * nP
    p_true = plant_parameters(mprob, s.mass_scale, s.cable_scale)
    p_nom = mprob.model.p  # the controller's model: nominal, then its mass estimate
    i_mass = PARAM_INDEX["payload.mass"]
    mass_nom = float(p_nom[i_mass])
    i_cable = PARAM_INDEX["payload.cable_length"]
    cable_nom = float(p_nom[i_cable])
    # what the controller estimates from the measured motion: (parameter, its nominal value,
    # fitted to the sway rates alone, the most it moves per cycle as a fraction of the
    # nominal, the controller's setter). The cable at most CABLE_STEP: a force on the payload
    # the model does not know (a gust) looks like a change of length for a while
    estimates = [e for on, e in (
        (s.estimate_mass, (i_mass, mass_nom, False, None, ctl.set_mass)),
        (s.estimate_cable, (i_cable, cable_nom, True, CABLE_STEP, ctl.set_cable))) if on]
    x_prev: np.ndarray | None = None
    c_fine = np.array([h, *mprob.model.xi])
    step_f = plant_step_forced()
    step_nom = plant_step()
    lo = np.asarray(sc.bounds.u_min, dtype=float)
    hi = np.asarray(sc.bounds.u_max, dtype=float)
    rl = rate_limits(sc)
    rstep = None if rl is None else np.asarray(rl, dtype=float) * h  # N per plant step
    u_hold = np.asarray(mprob.u_hold, dtype=float)
    scale = mprob.u_scale

    X = np.full((M + 1, sym.NX), np.nan)
    X[0] = mprob.x0
    Uapp = np.full((M + 1, sym.NU), np.nan)
    # issued[i + nd]: the command issued at fine index i (i < 0: the holding controls); zoh: held
    # over step i, foh: the force at the fine point i (linear over each step, continuous)
    issued = np.tile(u_hold, (M + nd + 2, 1))
    u_cmd = u_hold.copy()  # foh: the last force commanded (the force at the plan's node 0)
    cycles: list[Cycle] = []
    mass_est: list[float] = []
    N = mprob.N
    clipped = 0
    diverged = False
    seen_before: tuple = ()
    unsafe_plan = False
    replan_left = 0
    holding: np.ndarray | None = None  # w of the fallback's rest while the controller holds
    for c in range(C):
        tc = c * s.period
        i0 = c * nP
        t_plan = tc + (s.delay_s if s.compensate_delay else 0.0)
        t_start = clock()
        xm = X[i0].copy()
        if s.noise_q or s.noise_qd:
            xm[:10] += rng.normal(0.0, s.noise_q, 10) if s.noise_q else 0.0
            xm[10:] += rng.normal(0.0, s.noise_qd, 10) if s.noise_qd else 0.0
        if x_prev is not None and np.all(np.isfinite(xm)):
            for i, nom, sway_only, most, set_value in estimates:
                fit = _fit_param(x_prev, xm, issued[i0 - nP:i0 + 1], h, step_nom, p_nom,
                                 mprob.model.xi, foh, i, sway_only=sway_only)
                if fit is not None:  # the estimate moves estimate_gain of the way, at most
                    # ``most`` of the nominal per cycle (None: no limit), within 0.5 .. 2x it
                    step = s.estimate_gain * (fit - p_nom[i])
                    if most is not None:
                        step = float(np.clip(step, -most * nom, most * nom))
                    set_value(float(np.clip(p_nom[i] + step, 0.5 * nom, 2.0 * nom)))
        x_prev = xm
        xs = xm
        if nd and s.compensate_delay:
            xs = _predict(xm, issued[i0:i0 + nd + 1], h, step_nom, p_nom, mprob.model.xi, foh)
        zs = mprob.planner_states(xs[None, :])[0]  # xs, or its reduced coordinates
        zs = np.concatenate([zs, u_cmd / scale]) if foh else zs
        w = ctl.obstacle_w(tc, t_plan)
        mass_est.append(float(p_nom[i_mass]))
        budget = s.budget_s if s.budget_s is not None else 0.8 * s.period

        def remaining(t0: float = t_start, b: float = budget) -> float:
            return b - (clock() - t0)

        def deadline() -> bool:
            return remaining() < 0.0

        # the scene changed: a sphere came into view or moves differently from what it did
        seen = tuple((k, tuple(sp.velocity) if sp.speed_at(tc) > 0 else None)
                     for k, sp in enumerate(s.spheres) if tc + 1e-12 >= sp.appears_at)
        if seen != seen_before or unsafe_plan:
            replan_left = s.replan_cycles
        seen_before = seen
        if not np.all(np.isfinite(zs)):
            plan, Kf, its, status = None, None, 0, "failed"
        elif replan_left > 0 or holding is not None:
            plan, Kf, its, status, is_hold = ctl.replan(
                zs, tc, t_plan, w, lambda: remaining() - REPLAN_MARGIN * s.period, holding)
            # holding: the rest where the crane was when it began, with this cycle's obstacles
            rest = xs if holding is None else holding[ctl.prob.layout.slots["xd"]]
            holding = ctl.hold_w(rest, w) if is_hold else None
            replan_left -= 1
        else:
            plan, Kf, its, status = ctl.cycle(zs, t_plan, w, deadline)
        elapsed = clock() - t_start
        overrun = elapsed > s.period
        unsafe_plan = bool(seen) and plan is not None and plan.metrics[2] > s.feasible_tol
        px, pu = np.full((N + 1, sym.NX), np.nan), np.full((N, sym.NU), np.nan)
        if overrun or plan is None or not np.all(np.isfinite(plan.V)):
            # the plant runs on with the previous plan's next controls
            Zp, Vp, _ = ctl.shifted(t_plan)
            Z_send, V_send = Zp, Vp
            status = "overrun" if overrun else status
            cost = math.nan
        else:
            ctl.accept(t_plan, plan, Kf)
            Z_send, V_send = plan.X, plan.V
            px[:len(plan.X)] = mprob.full_states(plan.X)
            pu[:len(plan.V)] = plan.X[:len(plan.V), mprob.n_state:] * scale if foh \
                else plan.V * scale
            cost = plan.cost
        cycles.append(Cycle(tc, t_plan, elapsed, its, status, overrun, cost, xm, xs, px, pu))
        # the commands of this period, sent now, applied nd steps later
        if foh:  # the plan's forces, linear between its nodes, from the last force commanded
            F = Z_send[:, mprob.n_state:] * scale
            for j in range(1, nP + 1):
                k, r = divmod(j, n_node)
                k = min(k, len(F) - 1)
                target = F[k] if r == 0 or k + 1 >= len(F) else \
                    F[k] + r / n_node * (F[k + 1] - F[k])
                d = target - u_cmd
                if rstep is not None:  # the valve: at most u_rate_max
                    d = np.clip(d, -rstep, rstep)
                u_cmd = np.clip(u_cmd + d, lo, hi) if s.saturate else u_cmd + d
                issued[i0 + j + nd] = u_cmd
        else:
            for j in range(nP):
                issued[i0 + j + nd] = V_send[min(j // n_node, len(V_send) - 1)] * scale
        # the plant over this period
        for i in range(i0, i0 + nP):
            ua = issued[i]
            ub = issued[i + 1] if foh else ua
            if s.saturate:
                uc, ub = np.clip(ua, lo, hi), np.clip(ub, lo, hi)
                clipped += int(np.any(uc != ua))
                ua = uc
            Uapp[i] = ua
            f = sum((g.at(i * h) for g in s.gusts), np.zeros(3))
            X[i + 1] = np.asarray(step_f(X[i], ua, ub, p_true, c_fine, f)).ravel()
            if not np.all(np.isfinite(X[i + 1])):
                X[i + 1:] = np.nan
                diverged = True
                break
        if progress is not None:
            progress(c + 1, C)
        if diverged:
            break
    if not diverged:
        Uapp[M] = issued[M] if foh else Uapp[M - 1]

    t = np.arange(M + 1) * h
    # the payload's clearances here, every part's by coal at every 1 ms sample below (not
    # also _judge's verification on a 10 ms resampling: the 1 ms one covers it)
    finite = np.all(np.isfinite(X), axis=1)
    payload = _points("payload", np.where(finite[:, None], X[:, :10], 0.0), p_true)
    payload[~finite] = np.nan
    sim = _judge(truth, offline, X, Uapp, t, p_true, n_node,
                 clearance=truth.clearance(payload, t), task_end=True)
    _judge_whole_crane(truth, sim, t, X)
    sim.name = s.name or s.default_name()
    sim.run_name = offline.name
    sim.hold = "foh" if foh else "zoh"
    sim.gains_source = "mpc"
    sim.metrics["saturated_fraction"] = clipped / M
    run = MPCRun(sim.name, s, sim, cycles, offline, obstacle_names=[
        o.name for o in truth.obstacles])
    for k, v in run.timing().items():
        sim.metrics[k] = v
    sim.metrics["period_s"] = s.period
    for st in ("replan", "hold", "unsafe"):  # cycles of the multi-start replanning
        sim.metrics[f"{st}_cycles"] = float(sum(c.status == st for c in cycles))
    sim.metrics["mass_estimate_final_kg"] = mass_est[-1] if mass_est else mass_nom
    sim.metrics["mass_true_kg"] = mass_nom * s.mass_scale
    if s.estimate_cable:
        sim.metrics["cable_estimate_final_m"] = float(p_nom[i_cable])
        sim.metrics["cable_true_m"] = cable_nom * s.cable_scale
    for cy, m_e in zip(cycles, mass_est, strict=False):
        cy.mass_estimate = m_e
    run.wall_time_s = time.perf_counter() - t_wall
    sim.wall_time_s = run.wall_time_s
    return run


def _judge_whole_crane(truth: Problem, sim: Simulation, t: np.ndarray, X: np.ndarray) -> None:
    """Every part's clearance from every obstacle at its true position at every plant sample
    (coal, as a plan's verification but on the 1 ms grid): metrics
    ``min_clearance_<part>_m`` and the violations of the kept parts, every bound, the goal
    tolerance and the final sway (they replace the payload-only obstacle judgement of
    ``_judge``)."""
    obs = truth.obstacles
    finite = np.all(np.isfinite(X), axis=1)
    m = len(t) if finite.all() else int(np.argmin(finite))  # a diverged motion: its start
    if not obs or m < 2:
        return
    parts = verify(obs[0].parts, obs, truth.model, t[:m], X[:m, :10], dt=float(t[1] - t[0]))
    mins = parts.min_per_pair()
    for j, n in enumerate(parts.parts):
        sim.metrics[f"min_clearance_{n}_m"] = float(mins[j].min())
    # the goal tolerance and the final sway as for every executed motion (the plant's own
    # payload position: its cable may be scaled)
    if m == len(t):
        sim.violations[:] = hard_violations(truth, X, sim.u, sim.clearance, t, parts=parts,
                                            task_end=True, payload_end=sim.payload[-1])
        return
    # diverged: _judge's violations and those of the parts up to the divergence
    seen = {str(v) for v in sim.violations}
    sim.violations.extend(v for v in hard_violations(
        truth, X[:m], sim.u[:m], sim.clearance[:m], t[:m], parts=parts, task_end=False)
        if str(v) not in seen)


#: the sway rates in the state (phi1', phi2'): what the cable length shows in
SWAY_RATES = slice(18, 20)


def _fit_param(x0: np.ndarray, x1: np.ndarray, cmds: np.ndarray, h: float, step,
               p: np.ndarray, xi: np.ndarray, foh: bool, index: int,
               rel: float = 0.01, sway_only: bool = False) -> float | None:
    """The value of crane parameter ``index`` of ``p`` (the payload mass; with ``sway_only``
    fitted to the sway rates alone: the cable length) that best explains the measured
    velocities x1[10:] one period after x0 under the commands applied in between (one
    Gauss-Newton step from ``p``'s value on the controller's model, the derivative by a 1 %
    difference); None when the motion does not tell (the derivative zero, or with
    ``sway_only`` below 1e-4 per unit: no sway to measure it by)."""
    m = float(p[index])
    q = p.copy()
    q[index] = m * (1 + rel)
    both = _predict_many(x0, cmds, h, step, [p, q], xi, foh)  # one call for the two values
    rows = SWAY_RATES if sway_only else slice(10, 20)
    base = both[0][rows]
    J = (both[1][rows] - base) / (m * rel)
    jj = float(J @ J)
    if not (np.isfinite(jj) and jj > (1e-8 if sway_only else 1e-18)):
        return None
    return m + float(J @ (x1[rows] - base)) / jj


def _predict(x: np.ndarray, cmds: np.ndarray, h: float, step, p: np.ndarray,
             xi: np.ndarray, foh: bool = False) -> np.ndarray:
    """The state after the commands ``cmds`` (one per plant step h, and the force at the end
    for foh) by the controller's model: the nominal crane, RK4 steps of at most
    ``PREDICT_STEP``; zoh: over each run of equal commands; foh: the force linear over each
    step between the commands at its ends. The steps are chained in one call of the compiled
    step (``mapaccum``: the same arithmetic as step by step, without a Python call per step)."""
    return _predict_many(x, cmds, h, step, [p], xi, foh)[0]


def _predict_many(x: np.ndarray, cmds: np.ndarray, h: float, step, ps: list[np.ndarray],
                  xi: np.ndarray, foh: bool = False) -> list[np.ndarray]:
    """``_predict`` for each crane parameter vector of ``ps``, in one call (the chain mapped
    over them: each is the same arithmetic as its own call)."""
    ua, ub, hs = [], [], []
    if foh:
        n = len(cmds) - 1
        m = max(1, int(round(PREDICT_STEP / h)))
        j = 0
        while j < n:
            k = min(n, j + m)
            ua.append(cmds[j])
            ub.append(cmds[k])
            hs.append((k - j) * h)
            j = k
    else:
        cmds = cmds[:-1]
        # the runs of equal commands: where a command differs from the one before it
        starts = [*np.flatnonzero(np.any(cmds[1:] != cmds[:-1], axis=1)) + 1,
                  len(cmds)] if len(cmds) else []
        j = 0
        for k in starts:
            n = max(1, math.ceil((k - j) * h / PREDICT_STEP - 1e-9))
            ua += [cmds[j]] * n
            hs += [(k - j) * h / n] * n
            j = k
        ub = ua
    if not hs:
        return [x for _ in ps]
    n = len(hs)
    # zero-copy buffers take each matrix transposed (column-major): one row per step
    c = np.empty((n, 1 + len(xi)))
    c[:, 0] = hs
    c[:, 1:] = np.asarray(xi, dtype=float)[None, :]
    # the chain maps p over its n steps too: each vector repeated n times, then the next
    P = np.repeat(np.asarray(ps, dtype=float), n, axis=0)
    chain = _chain(step, n, len(ps))
    k = len(ps)  # every input for each vector (a generic call repeats them itself)
    chain(np.tile(np.asarray(x, dtype=float), (k, 1)), np.tile(np.asarray(ua, dtype=float),
          (k, 1)), np.tile(np.asarray(ub, dtype=float), (k, 1)), P, np.tile(c, (k, 1)))
    Xs = chain.out[0]  # (n k, nx): row j the state after step j (of its vector's chain)
    return [Xs[(i + 1) * n - 1].copy() for i in range(len(ps))]


def _chain(step, n: int, k: int) -> _Buffered:  # noqa: ANN001  (a CasADi Function)
    """``step`` chained n times and mapped over k parameter vectors, in zero-copy buffers
    (a generic CasADi call converts every argument: 0.35 of 0.68 ms for 2 x 10 RK4 steps),
    built once per step function, n and k in this process (the entry holds the step, so its
    id is not reused while it lives)."""
    return remembered("mpc_chain", (id(step), n, k),
                      lambda: (step, _Buffered(mapped(accumulated(step, n), k))))[1]
