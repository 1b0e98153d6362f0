"""A planner's trajectory judged against its problem: the ``Run``.

``make_run`` turns a trajectory of any backend into a Run with every derived quantity (payload
path, ||Phi||, clearances, cost without barrier, metrics, violated hard constraints) computed
the same way, so backends compare on one definition.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.model import POINT_NAMES
from kbplan.ocp.constraints import BOUNDED_STATES, Obstacle, RateBound, Trajectory
from kbplan.ocp.problem import Problem
from kbplan.ocp.verify import PartClearance, verify

STATUSES = ("converged", "max_iter", "failed", "interrupted")
FEAS_TOL = 1e-6  # absolute slack on hard constraints (m, rad, N) when judging feasibility


@dataclass
class Run:
    """One planner run on one problem; arrays in physical units."""

    backend: str  # "ddp" or "ipopt"
    formulation: str  # "baumgarte-euler", "dae", ...
    status: str
    message: str
    iterations: int
    solve_time_s: float
    setup_time_s: float
    cost: float  # objective (10) without barrier terms
    t: np.ndarray  # (N+1,)
    x: np.ndarray  # (N+1, 20)
    u: np.ndarray  # (N, 4)
    payload: np.ndarray  # (N+1, 3)
    constraint_violation: np.ndarray  # (N+1,) ||Phi(q_k)||
    clearance: np.ndarray  # (N+1, n_obs)
    crane_points: np.ndarray  # (N+1, 10, 3)
    history: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    violations: list[str] = field(default_factory=list)  # hard constraints not met, in words
    gains: np.ndarray | None = None  # DDP feedback gains (N, 4, 20), physical units
    name: str = ""  # group name in the file
    spec: str = ""  # the backend as asked for, e.g. "ipopt:dae_index1"
    hold: str = "zoh"  # how controls are held between samples: "zoh" or "foh"
    clearance_parts: PartClearance | None = None  # verified (coal) clearance of every part
    # task.goal_constraint (DDP): the goal rows' multipliers at the plan (the augmented
    # Lagrangian's lam + rho c, GOAL_ROWS) and its last penalty rho; None: not known
    goal_lam: np.ndarray | None = None
    goal_rho: float = 0.0

    @property
    def feasible(self) -> bool:
        return not self.violations

    @property
    def ok(self) -> bool:
        """Solved: converged and every hard constraint met (exit code 0)."""
        return self.status == "converged" and self.feasible


def make_run(problem: Problem, backend: str, formulation: str, X: np.ndarray, U: np.ndarray, *,
             status: str, message: str, iterations: int, solve_time_s: float,
             setup_time_s: float, history: dict, gains: np.ndarray | None = None) -> Run:
    """A Run with every derived quantity computed from (X, U) by one definition."""
    if status not in STATUSES:
        raise ValueError(f"status {status!r}")
    m = problem.model
    N = problem.N
    t = np.arange(N + 1) * problem.dt
    # every node at once (the same functions, mapped), each norm one row at a time as before
    points = m.crane_points_many(X[:, sym.Q_PART])
    payload = points[:, POINT_NAMES.index("payload")]
    phi = np.array([np.linalg.norm(r) for r in m.constraints_many(X[:, sym.Q_PART])])
    clearance = problem.clearance(payload, t)
    cost = problem.cost_without_barrier(X, U)
    goal = np.asarray(m.payload_position(problem.xg[sym.Q_PART]))
    sway_idx = [BOUNDED_STATES["phi1"], BOUNDED_STATES["phi2"]]
    sway = np.abs(X[:, sway_idx]).max()
    parts = verify_run(problem, t, X)
    viol = hard_violations(problem, X, U, clearance, t, parts)
    metrics = {
        "cost": cost,
        "terminal_error_m": float(np.linalg.norm(payload[-1] - goal)),
        "max_sway_deg": float(np.degrees(sway)),
        "final_sway_deg": float(np.degrees(np.abs(X[-1, sway_idx]).max())),
        "max_phi_m": float(phi.max()),
        "iterations": float(iterations),
    }
    for i in range(clearance.shape[1]):
        metrics[f"min_clearance_{i + 1}_m"] = float(clearance[:, i].min())
    if parts is not None:
        metrics.update({f"min_clearance_{n}_m": v for n, v in parts.least_per_part().items()})
    hist = {k: np.asarray(v, dtype=float) for k, v in history.items()}
    for c in problem.constraints:
        if isinstance(c, RateBound):
            metrics[f"max_rate_{c.index}"] = c.max_rate(Trajectory(t, X, U, points))
    run = Run(backend, formulation, status, message, iterations, solve_time_s, setup_time_s,
              cost, t, X, U, payload, phi, clearance, points, hist, metrics, viol, gains)
    run.hold = problem.hold
    run.clearance_parts = parts
    return run


def verify_run(problem: Problem, t: np.ndarray, X: np.ndarray,
               p: np.ndarray | None = None) -> PartClearance | None:
    """coal's clearance of every part from every obstacle on the 10 ms resampling of the motion
    (None without obstacles, or for a motion that is not finite). One function for plans and
    executed motions: ``p`` the crane parameters the motion was made with (default the
    problem's crane; a simulation passes its plant's, whose cable may be scaled)."""
    obs = problem.obstacles
    if not obs or not np.all(np.isfinite(X)):
        return None
    return verify(obs[0].parts, obs, problem.model, t, X[:, sym.Q_PART], p=p)


def hard_violations(problem: Problem, X: np.ndarray, U: np.ndarray,
                    clearance: np.ndarray, t: np.ndarray | None = None,
                    parts: PartClearance | None = None, task_end: bool = True,
                    payload_end: np.ndarray | None = None,
                    goal_tolerance: float | None = None) -> list[str]:
    """The hard constraints that states X (n, 20) and controls U (m, 4) violate, in words: the
    strokes, the sway and the control bounds (each constraint object's own check), every kept
    part's clearance from every avoided obstacle and the ground (from the verified ``parts``;
    without them the payload's ``clearance`` (n, n_obs)), the terminal payload error within
    ``task.goal_tolerance``, the final sway within ``task.final_sway_deg`` (``task_end``),
    finiteness. One definition for plans and executed motions (``payload_end``: the motion's
    own last payload position, for a plant whose cable is scaled; default from X[-1] on the
    problem's crane; ``goal_tolerance``: a verify case's own, default the task's)."""
    t = np.arange(len(X)) * problem.dt if t is None else t
    traj = Trajectory(t, X, U, np.zeros((len(X), 0, 3)), ())
    viol: list[str] = []
    i_obs = 0
    pairs = None if parts is None else (parts.parts, parts.min_per_pair())
    for c in problem.constraints:
        if isinstance(c, Obstacle):
            if pairs is not None:
                for j, n in enumerate(pairs[0]):
                    viol += c.judge(n, float(pairs[1][j, i_obs]), FEAS_TOL)
            elif clearance.shape[0]:
                viol += c.judge("payload", float(np.nanmin(clearance[:, i_obs])), FEAS_TOL)
            i_obs += 1
        else:
            viol += c.violations(traj, FEAS_TOL)
    task = problem.scenario.task
    m = problem.model
    if task_end and np.all(np.isfinite(X[-1])):
        goal = np.asarray(m.payload_position(problem.xg[sym.Q_PART]))
        end = m.payload_position(X[-1, sym.Q_PART]) if payload_end is None else payload_end
        err = float(np.linalg.norm(end - goal))
        tol, key = ((task.goal_tolerance, "task.goal_tolerance") if goal_tolerance is None
                    else (goal_tolerance, "the case's goal_tolerance"))
        if err > tol:
            viol.append(f"goal missed: terminal payload error {err:.4f} m > {key} {tol} m")
        sway_idx = [BOUNDED_STATES["phi1"], BOUNDED_STATES["phi2"]]
        fs = float(np.degrees(np.abs(X[-1, sway_idx]).max()))
        if fs > task.final_sway_deg:
            viol.append(f"final sway {fs:.4f} deg > task.final_sway_deg "
                        f"{task.final_sway_deg} deg")
    if not np.all(np.isfinite(X)) or not np.all(np.isfinite(U)):
        viol.append("the trajectory is not finite")
    return viol
