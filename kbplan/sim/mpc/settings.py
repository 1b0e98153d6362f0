"""The closed loop's settings and what it records: every cycle, and the run."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from kbplan.errors import KbplanError
from kbplan.ocp.evaluate import Run
from kbplan.sim.execute import Simulation
from kbplan.sim.mpc.disturbance import Gust, MovingSphere

MODES = ("rti", "converge")
#: how the controller holds the goal (task.goal_constraint): ``plan``, the goal rows with the
#: offline plan's multipliers and penalty (its goal as the plan holds it); ``soft``, the
#: terminal cost alone
GOALS = ("plan", "soft")
#: the command that runs the crane with the closed loop of each goal
MPC_COMMAND = {"plan": "kbplan mpc", "soft": "kbplan mpc --goal soft"}
HORIZONS = ("shrink", "recede")
#: rti with ``recover``: a plan whose worst normalized row violation is above this iterates on
RECOVER_TOL = 0.1
#: DDP iterations per detour start and stage of the multi-start replanning
DETOUR_ITERATIONS = 3
#: the estimates move this fraction of the way to each cycle's fit
ESTIMATE_GAIN = 0.5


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
    feasible_tol: float = 0.02  # a plan whose worst normalized row violation is at most this
    # (the relaxed barrier's slack) counts as feasible
    estimate_mass: bool = True  # estimate the payload mass from the measured motion
    recover: bool = True  # rti: a cycle whose plan leaves the planned bounds by more than
    # RECOVER_TOL (the worst normalized row violation) iterates on (as converge does) within
    # its budget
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
    # plant runs on one core and the other goes idle; waking it costs more than it saves
    # (measured: docs/speed.md)
    max_iter: int = 50  # converge: at most this many iterations per cycle
    mass_scale: float = 1.0
    cable_scale: float = 1.0
    delay_s: float = 0.0  # control delay, a whole multiple of dt
    gusts: list[Gust] = field(default_factory=list)
    spheres: list[MovingSphere] = field(default_factory=list)
    noise_q: float = 0.0  # std of the measurement noise on q (m or rad)
    noise_qd: float = 0.0  # std on q' (m/s or rad/s)
    seed: int = 0
    dt: float = 1e-3  # plant RK4 step, s
    saturate: bool = True
    stop: bool = True  # stop at the first stroke past its range (a cylinder's end stop)
    name: str = ""
    goal_tolerance: float | None = None  # m: the terminal error the run may end with
    # (None: task.goal_tolerance), as a verify case's
    goal: str = "plan"  # GOALS: with the goal as a constraint, plan to it as the offline plan
    # does (its multipliers and penalty) or by the terminal cost alone (a plan without them:
    # soft either way)

    def validate(self, dt_plan: float) -> None:
        if self.mode not in MODES:
            raise KbplanError(f"mode {self.mode!r}: allowed {', '.join(MODES)}")
        if self.horizon not in HORIZONS:
            raise KbplanError(f"horizon {self.horizon!r}: allowed {', '.join(HORIZONS)}")
        if self.goal not in GOALS:
            raise KbplanError(f"goal {self.goal!r}: allowed {', '.join(GOALS)}")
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
        if self.replan_cycles < 0:
            raise KbplanError(f"replan_cycles = {self.replan_cycles}: allowed >= 0")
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
        if self.goal != "plan":
            parts.append(f"goal_{self.goal}")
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
