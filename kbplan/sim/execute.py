"""The continuous crane as a plant: a plan executed with RK4 at a fine step.

The plant is the Baumgarte ODE (eq. 6) of the scenario's crane, with the crane parameters as
inputs of one compiled RK4 step, so payload mass and cable length scales are parameter changes.
Between the plan's samples the controls are held as the plan defines them (``Run.hold``:
``zoh`` piecewise constant, ``foh`` piecewise linear). A feedback law samples the plant at the
plan's nodes t_k and adds ``K_k (x(t_k) - x_k)`` to the feedforward for that interval; a
control delay shifts the whole command signal (before it arrives the crane is held with the
static holding controls, as it was before the start); saturation clips the applied controls to
the bounds. The fine steps between two decisions of the controller run in one call of the
compiled step accumulated over them (``plant_run``): the same step on the same numbers as one
call per step, without the per-call cost.

The executed motion is judged on the fine grid with the definitions of
:mod:`kbplan.ocp.evaluate`, the plan's: every part's clearance from every obstacle verified by
coal on the motion resampled every 10 ms (``verify_run``, with the plant's geometry: a scaled
cable is the longer capsule), every bound, the terminal payload error within
``task.goal_tolerance`` and the final sway within ``task.final_sway_deg``
(``hard_violations``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.errors import KbplanError
from kbplan.ocp.constraints import RateBound, Trajectory
from kbplan.ocp.evaluate import FEAS_TOL, Run, hard_violations, verify_run
from kbplan.ocp.problem import BOUNDED_STATES, Problem
from kbplan.ocp.scenario import plant_steps
from kbplan.ocp.verify import PartClearance
from kbplan.sim.lqr import ACTUATED, tracking_law, tvlqr_gains
from kbplan.sim.plant import (  # noqa: F401  (re-exported: the plant's former home)
    Plant,
    plant_intervals,
    plant_parameters,
    plant_run,
    plant_step,
    plant_step_forced,
    points,
)

FEEDBACK = ("none", "gains", "lqr", "track")
HOLDS = ("zoh", "foh")


@dataclass
class SimSettings:
    """How a plan is executed. ``feedback``: ``none`` (open loop), ``gains`` (the plan's own
    gains, DDP's; TV-LQR gains about the plan when it has none), ``lqr`` (always TV-LQR on the
    plan's cost) or ``track`` (TV-LQR with the tracking weights of ``kbplan.sim.lqr``)."""

    feedback: str = "gains"
    mass_scale: float = 1.0  # payload mass x this
    cable_scale: float = 1.0  # cable length x this
    delay_s: float = 0.0  # control delay, s (a whole multiple of dt)
    dt: float = 1e-3  # RK4 step of the plant, s (divides the plan's dt)
    saturate: bool = True  # clip the applied controls to the bounds (and foh rates)
    stop: bool = True  # stop at the first stroke past its range (a cylinder's end stop)
    predict: bool = False  # with a delay: feed back the state predicted one delay ahead
    goal_tolerance: float | None = None  # m; the terminal error allowed (default the task's)
    name: str = ""  # group name; default from the settings

    def validate(self) -> None:
        if self.feedback not in FEEDBACK:
            raise KbplanError(f"feedback {self.feedback!r}: allowed {', '.join(FEEDBACK)}")
        for key, lo, hi in (("mass_scale", 0.1, 10.0), ("cable_scale", 0.1, 10.0),
                            ("delay_s", 0.0, 10.0), ("dt", 1e-5, 1.0)):
            v = getattr(self, key)
            if not (math.isfinite(v) and lo <= v <= hi) or (key == "dt" and v <= 0):
                raise KbplanError(f"{key} = {v!r}: allowed {lo:g} .. {hi:g}")

    def default_name(self) -> str:
        parts = [self.feedback]
        if self.mass_scale != 1.0:
            parts.append(f"mass{self.mass_scale:g}")
        if self.cable_scale != 1.0:
            parts.append(f"cable{self.cable_scale:g}")
        if self.delay_s:
            parts.append(f"delay{self.delay_s:g}")
        if self.predict:
            parts.append("predict")
        if not self.saturate:
            parts.append("nosat")
        if self.dt != 1e-3:
            parts.append(f"dt{self.dt:g}")
        return "_".join(parts)


@dataclass
class Simulation:
    """One executed motion; arrays on the fine grid (M + 1 samples), physical units."""

    name: str
    run_name: str
    settings: SimSettings
    hold: str
    gains_source: str  # "none", "ddp" (the run's own) or "tvlqr"
    t: np.ndarray  # (M+1,)
    x: np.ndarray  # (M+1, 20)
    u: np.ndarray  # (M+1, 4) applied controls
    payload: np.ndarray  # (M+1, 3)
    clearance: np.ndarray  # (M+1, n_obs)
    metrics: dict[str, float] = field(default_factory=dict)
    violations: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    clearance_parts: PartClearance | None = None  # verified (coal, 10 ms) clearance of every part
    stopped: str = ""  # why and when the execution stopped before the end ("" ran to the end)

    @property
    def feasible(self) -> bool:
        return not self.violations

    def attrs(self) -> dict[str, object]:
        """Every setting as a flat mapping (for the file; an unset optional one left out)."""
        a: dict[str, object] = {k: v for k, v in asdict(self.settings).items()
                                if k != "name" and v is not None}
        a.update(run=self.run_name, hold=self.hold, gains_source=self.gains_source,
                 wall_time_s=self.wall_time_s)
        if self.stopped:
            a["stopped"] = self.stopped
        return a




def first_stroke_out(problem: Problem, X: np.ndarray) -> tuple[int, str] | None:
    """The first sample of X (m, 20) where a stroke (d4, d6, d8) leaves its range
    ``bounds`` (beyond ``FEAS_TOL``, as the judge counts it) and which one: (index, name), or
    None. The plant has no end stops: past its stroke a cylinder's motion is not the crane's."""
    b = problem.bounds
    first = None
    for name in ("d4", "d6", "d8"):
        lo, hi = getattr(b, name)
        z = X[:, BOUNDED_STATES[name]]
        out = np.flatnonzero((z < lo - FEAS_TOL) | (z > hi + FEAS_TOL))
        if len(out) and (first is None or out[0] < first[0]):
            first = (int(out[0]), name)
    return first


def end_stop(problem: Problem, Xs: np.ndarray, i: int, dt: float) -> tuple[int, str] | None:
    """The plant's first step past an end stop in ``Xs`` (the states after the steps from
    plant index ``i`` on, step ``dt``): (the steps that count, up to and including it; why
    the motion stopped, with the time and the part), or None when every stroke stays in its
    range (``first_stroke_out``)."""
    out = first_stroke_out(problem, Xs)
    if out is None:
        return None
    m, name = out[0] + 1, out[1]
    lo, hi = getattr(problem.bounds, name)
    value = float(Xs[out[0], BOUNDED_STATES[name]])
    return m, (f"stopped: stroke {name} left [{lo:g}, {hi:g}] m at t = {(i + m) * dt:.3f} s "
               f"({name} = {value:.5f} m; the plant has no end stops, the motion after it is "
               "not simulated)")


def _reference(run: Run, hold: str, N: int) -> np.ndarray:
    """Feedforward samples: (N, 4) for zoh, (N + 1, 4) for foh (the last held if missing)."""
    U = np.asarray(run.u, dtype=float)
    if hold == "foh" and len(U) == N:
        U = np.vstack([U, U[-1]])
    return U


def simulate(run: Run, problem: Problem, settings: SimSettings | None = None,
             laws: dict | None = None) -> Simulation:
    """Execute ``run`` (a plan of ``problem``) on the continuous crane; see the module doc.
    ``laws``: feedback laws already designed about this plan, by feedback and hold (a dict
    shared by the executions of one plan: a law depends on the plan alone, not on the
    case's mass, cable or delay, so it is designed once)."""
    s = settings or SimSettings()
    s.validate()
    t_start = time.perf_counter()
    N, dt_plan = problem.N, problem.dt
    n, nd = plant_steps(dt_plan, s.dt, s.delay_s)
    if n is None:
        raise KbplanError(f"dt = {s.dt:g} s must divide the plan's dt = {dt_plan:g} s")
    if nd is None:
        raise KbplanError(f"delay = {s.delay_s:g} s must be a whole multiple of dt = {s.dt:g} s")
    hold = getattr(run, "hold", "zoh") or "zoh"
    if hold not in HOLDS:
        raise KbplanError(f"run {run.name}: hold {hold!r}: allowed {', '.join(HOLDS)}")
    Xp = np.asarray(run.x, dtype=float)
    Uref = _reference(run, hold, N)
    if len(Xp) != N + 1 or len(Uref) < N:
        raise KbplanError(f"run {run.name}: {len(Xp)} states and {len(run.u)} controls do not "
                          f"match the scenario's N = {N}")
    key = (s.feedback, hold)
    if laws is not None and key in laws:
        K, KI, gains_source = laws[key]
    else:
        K, KI, gains_source = _feedback(run, problem, s, Xp, Uref, hold)
        if laws is not None:
            laws[key] = (K, KI, gains_source)
    plant = Plant(problem, s.dt, s.mass_scale, s.cable_scale, s.saturate)
    ex = _Execution(problem, s, plant, Xp, Uref, K, KI, hold, n, nd)
    ex.run()
    t = np.arange(ex.M + 1) * s.dt
    sim = judge(problem, run, ex.X, ex.U, t, plant.p, n, goal_tolerance=s.goal_tolerance,
                stopped=ex.stopped)
    sim.name = s.name or s.default_name()
    sim.run_name = run.name
    sim.settings = s
    sim.hold = hold
    sim.gains_source = gains_source
    sim.metrics["saturated_fraction"] = ex.clipped / ex.M
    sim.wall_time_s = time.perf_counter() - t_start
    return sim


def _feedback(run: Run, problem: Problem, s: SimSettings, Xp: np.ndarray, Uref: np.ndarray,
              hold: str) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The feedback law of the settings: (gains K, integral gains KI, their source)."""
    if s.feedback == "gains" and run.gains is not None:
        return np.asarray(run.gains, dtype=float), None, "ddp"
    if s.feedback == "track":
        K, KI = tracking_law(problem, Xp, Uref)
        return K, KI, "track"
    if s.feedback in ("gains", "lqr"):
        return tvlqr_gains(problem, Xp, Uref if hold == "foh" else Uref[:problem.N]), None, \
            "tvlqr"
    return None, None, "none"


class _Execution:
    """The command signal and the plant's motion of one execution on the plant's grid: the
    controller decides interval k's command at plant index ``decide[k]`` (k n, or nd earlier
    with ``predict``) from the plant's state there (or, predicting, the nominal model run on
    to k n under the committed commands); the plant runs the steps up to the next decision
    in one call."""

    def __init__(self, problem: Problem, s: SimSettings, plant: Plant, Xp: np.ndarray,
                 Uref: np.ndarray, K: np.ndarray | None, KI: np.ndarray | None, hold: str,
                 n: int, nd: int) -> None:
        self.problem, self.s, self.plant = problem, s, plant
        self.Xp, self.Uref, self.K, self.KI, self.hold, self.n = Xp, Uref, K, KI, hold, n
        N = self.N = problem.N
        self.M = M = N * n
        self.X = np.empty((M + 1, sym.NX))
        self.X[0] = problem.x0
        self.U = np.empty((M + 1, sym.NU))
        u_before = np.asarray(problem.u_hold, dtype=float)
        # the command signal in plant time: control at the start and end of each fine step
        self.cmd_a = np.tile(u_before, (M, 1))
        self.cmd_b = self.cmd_a.copy()
        self.shift = 0 if s.predict else nd  # plant index where interval k's command starts
        self.decide = [max(k * n - nd, 0) if s.predict else k * n for k in range(N)]
        self.u_cmd = Uref[0].copy()  # rate mode: the controller's force command, continuous
        self.xi = np.zeros(len(ACTUATED))  # the integral of the actuated coordinates' error
        self.rate_mode = K is not None and K.shape[2] > sym.NX  # foh gains act on the rates
        self.rmax = problem.rate_limits if self.rate_mode and s.saturate else None
        self.u_last = u_before
        self.clipped = 0
        self.stopped = ""

    def measured(self, k: int, i: int) -> np.ndarray:
        """The controller's state estimate for node k, from the plant state at index i: the
        measurement, or (predict) the nominal model run on to k n under the committed
        commands."""
        n = self.n
        if i >= k * n:
            return self.X[i]
        return plant_run(self.X[i], self.cmd_a[i:k * n], self.cmd_b[i:k * n],
                         self.problem.model.p, self.plant.c)[-1]

    def commit(self, k: int, xk: np.ndarray) -> None:
        """Interval k's command signal from the state estimate ``xk``."""
        n, Uref = self.n, self.Uref
        frac = np.arange(n + 1)[:, None] / n
        if self.rate_mode:
            seg = self._rate_segment(k, xk, frac)
        else:
            corr = self.K[k] @ (xk - self.Xp[k]) if self.K is not None else 0.0
            seg = Uref[k][None] + corr
            if self.hold == "foh":
                seg = seg + frac * (Uref[k + 1] - Uref[k])[None]
            else:
                seg = np.repeat(seg, n + 1, axis=0)
        i0 = k * n + self.shift
        a0, a1 = max(i0, 0), min(i0 + n, self.M)
        if a1 > a0:
            self.cmd_a[a0:a1] = seg[a0 - i0:a1 - i0]
            self.cmd_b[a0:a1] = seg[a0 - i0 + 1:a1 - i0 + 1]

    def _rate_segment(self, k: int, xk: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Rate feedback (foh gains): the force command over interval k, its rate the
        plan's plus K_k z_k (and KI_k xi, without windup: held while a rate is clipped)."""
        s, K, KI, Uref, dt_plan = self.s, self.K, self.KI, self.Uref, self.problem.dt
        zk = np.concatenate([xk, self.u_cmd]) - np.concatenate([self.Xp[k], Uref[k]])
        rate = (Uref[k + 1] - Uref[k]) / dt_plan + K[k] @ zk
        if KI is not None:
            rate = rate + KI[k] @ self.xi
        free = np.ones(sym.NU, dtype=bool)
        if self.rmax is not None:
            clip = np.clip(rate, -np.asarray(self.rmax), np.asarray(self.rmax))
            free, rate = clip == rate, clip
        if KI is not None and free.all():  # no windup: held while a rate is clipped
            self.xi = self.xi + dt_plan * zk[list(ACTUATED)]
        seg = self.u_cmd[None] + frac * dt_plan * rate[None]
        self.u_cmd = seg[-1].copy()
        if s.saturate:
            self.u_cmd = np.clip(self.u_cmd, self.plant.lo, self.plant.hi)
        return seg

    def run(self) -> None:
        """The whole motion: decisions and plant steps, until the end, an end stop or a
        divergence (nothing after it is a state: NaN)."""
        s, N, M, decide = self.s, self.N, self.M, self.decide
        k_next, i = 0, 0
        while i < M:
            while k_next < N and decide[k_next] == i:
                self.commit(k_next, self.measured(k_next, i) if s.predict else self.X[i])
                k_next += 1
            # the steps up to the next decision in one call: their commands are all committed
            j = decide[k_next] if k_next < N else M
            if not self._steps(i, j):
                break
            i = j
        self.U[M] = self.u_last if np.all(np.isfinite(self.U[M - 1])) else np.nan

    def _steps(self, i: int, j: int) -> bool:
        """The plant from index i to j; False when it stopped at an end stop or diverged."""
        s, X, U, problem = self.s, self.X, self.U, self.problem
        ua, ub_ = self.cmd_a[i:j], self.cmd_b[i:j]
        lo, hi = self.plant.lo, self.plant.hi
        if s.saturate:
            ca_, cb_ = np.clip(ua, lo, hi), np.clip(ub_, lo, hi)
            hit = np.any(ca_ != ua, axis=1)
            ua, ub_ = ca_, cb_
        Xs = self.plant.run(X[i], ua, ub_)
        bad = ~np.all(np.isfinite(Xs), axis=1)
        m = int(np.argmax(bad)) + 1 if bad.any() else j - i  # the steps that count
        stop = end_stop(problem, Xs[:m], i, s.dt) if s.stop else None
        if stop is not None:  # the first step past an end stop: the last one simulated
            m, self.stopped = stop
        if s.saturate:
            self.clipped += int(hit[:m].sum())
        U[i:i + m] = ua[:m]
        X[i + 1:i + m + 1] = Xs[:m]
        self.u_last = ub_[m - 1]
        if self.stopped:  # X[i + m] is the state past the end stop; nothing after it
            X[i + m + 1:] = np.nan
            U[i + m:] = np.nan
            return False
        if bad.any():  # diverged at step i + m - 1: nothing after it is a state
            X[i + m:] = np.nan
            U[i + m:] = np.nan
            return False
        return True


def judge(problem: Problem, run: Run, X: np.ndarray, U: np.ndarray, t: np.ndarray,
           p: np.ndarray, n: int, clearance: np.ndarray | None = None,
           task_end: bool | None = None, goal_tolerance: float | None = None,
           stopped: str = "") -> Simulation:
    """Metrics and violated hard constraints of an executed motion, as ``make_run`` defines
    them (``hard_violations``: the same rules as the plan's, the goal tolerance and the final
    sway included), on the fine grid; every part's clearance verified by coal on the motion
    resampled every 10 ms with the plant's parameters ``p`` (``verify_run``, the plan's
    function; a diverging motion is verified up to its last finite sample). ``clearance``
    (M+1, n_obs): the payload's clearances when the obstacles are not where ``problem`` has
    them (the MPC's moving spheres): then the obstacles are judged on it alone, not verified,
    and (``task_end`` None) neither the goal tolerance nor the final sway, as that caller
    judged before; ``task_end`` None otherwise means True. A motion that stopped or diverged
    (``stopped``: why; or not finite from some sample on) is judged on the samples before it,
    with ``stopped`` (or that it diverged, and when) as its first violation, and the task's end
    not judged: it never got there."""
    finite = np.all(np.isfinite(X), axis=1)
    Q = np.where(finite[:, None], X[:, sym.Q_PART], 0.0)
    payload = points("payload", Q, p)
    payload[~finite] = np.nan
    phi = np.linalg.norm(points("phi", Q, p), axis=1)
    phi[~finite] = np.nan
    parts = None
    if task_end is None:
        task_end = clearance is None
    if clearance is None:
        clearance = problem.clearance(payload, t)
        m = len(t) if finite.all() else int(np.argmin(finite))
        parts = verify_run(problem, t[:m], X[:m], p) if m else None
    viol = _violations(problem, X, U, clearance, t, parts, payload, task_end, goal_tolerance,
                       stopped)
    sway_idx = [BOUNDED_STATES["phi1"], BOUNDED_STATES["phi2"]]
    goal = np.asarray(problem.model.payload_position(problem.xg[sym.Q_PART]))
    dev = np.linalg.norm(payload[::n] - run.payload, axis=1)
    sway = np.abs(X[:, sway_idx])
    metrics = {  # over the finite part of a diverging motion
        "terminal_error_m": float(np.linalg.norm(payload[-1] - goal)),
        "max_sway_deg": float(np.degrees(np.nanmax(sway))),
        "final_sway_deg": float(np.degrees(sway[-1].max())),
        "max_phi_m": float(np.nanmax(phi)),
        "deviation_max_m": float(np.nanmax(dev)),
        "deviation_final_m": float(dev[-1]),
    }
    if stopped:
        metrics["stopped_at_s"] = float(t[np.argmin(finite) - 1])
    elif not finite.all():
        metrics["diverged_at_s"] = float(t[np.argmin(finite)])
    for i in range(clearance.shape[1]):
        metrics[f"min_clearance_{i + 1}_m"] = float(np.nanmin(clearance[:, i]))
    if parts is not None:  # as make_run: each part's least verified clearance
        metrics.update({f"min_clearance_{n}_m": v for n, v in parts.least_per_part().items()})
    for con in problem.constraints:
        if isinstance(con, RateBound):  # on the fine grid: the applied forces' slopes
            metrics[f"max_rate_{con.index}"] = con.max_rate(Trajectory(t, X, U, payload))
    sim = Simulation("", "", SimSettings(), "zoh", "none", t, X, U, payload, clearance,
                     metrics, viol)
    sim.clearance_parts = parts
    sim.stopped = stopped
    return sim


def _violations(problem: Problem, X: np.ndarray, U: np.ndarray, clearance: np.ndarray,
                t: np.ndarray, parts: PartClearance | None, payload: np.ndarray,
                task_end: bool, goal_tolerance: float | None, stopped: str) -> list[str]:
    """``judge``'s violated hard constraints: of the whole motion, or of its finite part
    (the controls up to the last finite state) after why it ended."""
    finite = np.all(np.isfinite(X), axis=1)
    if finite.all():
        return hard_violations(problem, X, U, clearance, t, parts, task_end=task_end,
                               payload_end=payload[-1], goal_tolerance=goal_tolerance)
    m = int(np.argmin(finite))
    viol = [stopped or f"the motion diverged (not finite) at t = {t[m]:.3f} s"]
    if m:
        Uf = U[:m].copy()
        for r in range(1, m):  # the last sample's controls: held (none applied after it)
            if not np.all(np.isfinite(Uf[r])):
                Uf[r] = Uf[r - 1]
        viol += hard_violations(problem, X[:m], Uf, clearance[:m], t[:m], parts,
                                task_end=False)
    return viol
