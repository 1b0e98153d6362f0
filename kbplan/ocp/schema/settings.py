"""The scenario's bounds, weights, margins, barrier, solver settings, verify cases, robust loop."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from kbplan.crane.params import Count, JointLimits, NonNeg, Number, Pos, Real
from kbplan.ocp.schema.base import Range, Strict

_STROKES = JointLimits()


class Bounds(Strict):
    d4: Range = _STROKES.d4
    d6: Range = _STROKES.d6
    d8: Range = _STROKES.d8
    phi_max_deg: Number(gt=0, le=60) = 10.0
    u_min: tuple[Real, Real, Real, Real] = (-1e6, -1e6, -1e6, -1e6)
    u_max: tuple[Real, Real, Real, Real] = (1e6, 1e6, 1e6, 1e6)
    u_rate_max: tuple[Pos, Pos, Pos, Pos] | Literal["valve"] | None = Field(
        None, description="bound on |du/dt| per control, N m/s and N/s (needs task.hold: "
        "foh); 'valve': the default from hydraulic valve dynamics (docs/execution.md); none: "
        "no bound")
    keep_branch: bool = Field(
        False, description="keep each cylinder on the side of its dead point the crane "
        "starts on: rows on theta2 and theta3 within which d6 and d8 stay in their bounds "
        "(between two nodes a knuckle can otherwise fold through the outer cylinder's dead "
        "point, which its stroke does not allow)")


Weight = Pos | list[NonNeg]


class Weights(Strict):
    preset: Literal["paper", "smooth"] = Field(
        "paper", description="paper: eq. (10), a sum over the nodes; smooth: the stage terms "
        "as a time integral (times dt), effort measured from the goal's holding forces")
    Q: Weight = Field(1.0, description="stage state weight: a scalar times I, or 20 diagonal")
    Qf: Weight = 1000.0
    R: Weight = Field(1e-5, description="on controls normalized by their bounds (u / u_max)")
    R_rate: NonNeg | list[NonNeg] = Field(
        0.0, description="on control rates normalized by u_rate_max (task.hold: foh only)")
    Qf_u: NonNeg = Field(0.0, description="task.hold: foh: terminal weight on the controls "
                         "from the goal's holding forces (normalized), so the crane ends at rest")


class Margins(Strict):
    """Planning-only tightening of the hard constraints, so the executed motion keeps them;
    every report judges against the untightened bounds."""

    clearance_m: NonNeg = Field(0.0, description="added to d_safe for planning, m")
    stroke_m: Number(ge=0, le=0.5) = Field(
        0.0, description="kept inside both ends of d4, d6 and d8 for planning, m")
    sway_deg: Number(ge=0, lt=60) = Field(
        0.0, description="subtracted from phi_max_deg for planning")
    force_fraction: Number(ge=0, lt=1) = Field(
        0.0, description="control bounds shrunk by this fraction for planning")
    rate_fraction: Number(ge=0, lt=1) = Field(
        0.0, description="u_rate_max shrunk by this fraction for planning")


class Baumgarte(Strict):
    xi1: NonNeg = 10.0
    xi2: NonNeg = 20.0


class Barrier(Strict):
    omega: Pos = 0.1
    delta: Number(gt=0, lt=1) = 0.01
    schedule: Literal["fixed", "paper", "shrink", "interior"] = Field(
        "fixed", description="fixed (also named paper): the paper's omega and delta throughout; "
        "shrink: both x shrink_factor per stage down to omega_min; interior: an interior-point "
        "schedule whose plan meets the KKT conditions of the hard-constrained problem: "
        "omega <- max(omega_final, shrink_factor omega) per stage (the monotone rule), delta "
        "in proportion, so the relaxed barrier tends to the exact one; stages end near the "
        "central path (center_tol)")
    shrink_factor: Number(gt=0, lt=1) = 0.2
    omega_min: Pos = Field(1e-3, description="the shrink schedule stops above this omega")
    omega_final: Pos = Field(
        1e-7, description="interior: the barrier parameter of the last stage (the "
        "complementarity the plan ends with)")
    center_tol: Pos = Field(
        10.0, description="interior: a stage before the last ends when the expected decrease "
        "is below center_tol x omega (the plan near the central path)")
    center_tol_final: Pos = Field(
        0.01, description="interior: the last stage (omega_final) ends when the expected "
        "decrease is below center_tol_final x omega_final")
    clearance_scale: Pos = Field(
        1.0, description="m; clearance is saturated as s(y) = y/sqrt(1+y^2)")
    hold: bool = Field(
        False, description="after the last stage, shrink delta alone (omega kept) by "
        "hold_factor per stage while a row is below delta: a plan whose every row is at "
        "least delta lies in the log region, where the relaxed barrier is the exact one, so "
        "it keeps every planning bound (bounds less margins) strictly, not by the few mm the "
        "relaxed barrier lets a plan ride past them")
    hold_factor: Number(gt=0, lt=1) = Field(0.1, description="hold: delta's factor per stage")
    hold_stages: int = Field(4, ge=0, le=20, description="hold: at most this many stages")
    hold_max_iter: int = Field(
        300, ge=1, description="hold: the hold stages together take at most this many "
        "iterations; past it the plan the hold began at is kept (and said so)")


Fraction = Number(gt=0, le=1)


class DDPSettings(Strict):
    """Every option of the DDP backend (kbplan.solvers.ddp reads them from here, nowhere else).

    The barrier schedule (``schedule``, ``shrink_factor``, ``omega_min``) lives in ``Barrier``.
    """

    max_iter: Count(ge=1, le=100000) = Field(
        2000, description="iterations (accepted steps), 1 .. 100000; the paper's limit")
    tol: Pos = Field(
        1e-6, description="stop when the relative cost change or expected decrease is below")
    line_search: Literal["backtracking", "paper"] = Field(
        "backtracking", description="backtracking: alpha = 1, 1/2, .. 2^-9 with the Armijo "
        "test; paper: the first of 1, 0.05, 0.0025 that lowers the cost")
    reg_init: NonNeg = Field(1e-5, description="the paper's eps: the first regularization of "
                             "Q_uu; a stage converges only on a step taken with mu <= reg_init")
    reg_min: Pos = Field(1e-9, description="a regularization below this is set to 0")
    reg_max: Pos = Field(1e9, description="give up when the regularization must exceed this")
    short_step: Fraction = Field(
        0.5, description="an accepted step alpha below this raises the regularization ...")
    reg_step: Pos = Field(1e-2, description="... to at least this (Levenberg-Marquardt)")
    armijo: Number(ge=0, lt=1) = Field(
        1e-4, description="backtracking accepts a decrease of at least armijo times the "
        "expected one, 0 <= armijo < 1")
    threads: Count(ge=1, le=64) = Field(
        1, description="threads evaluating the stages' derivatives, 1 .. 64 (the same "
        "numbers on any count; more than the free cores only costs; MPC cycles and sweep "
        "workers use one, docs/speed.md)")
    warm_start: bool = Field(
        True, description="with clearance kept for parts beside the payload: solve with the "
        "payload's clearance alone first and start from that solution")
    retry_warm: bool = Field(
        True, description="with warm_start false: when the plan violates a hard constraint, "
        "solve again from the payload-only warm start and keep that plan if it keeps every "
        "hard constraint (or violates fewer)")
    tol_stage: Pos | None = Field(
        None, description="tol of the barrier stages before the last (shrink schedule); "
        "the last stage converges to tol. Unset: tol")
    max_alpha: Number(ge=1, le=64) = Field(
        1.0, description="longest step, 1 .. 64: an accepted full step whose decrease beat "
        "the model's by extrapolate times is doubled while the cost falls, up to max_alpha "
        "(1: never)")
    extrapolate: Number(gt=1) = Field(
        1.3, description="> 1: how much a step's decrease must beat the expected one before "
        "a longer step is tried (with max_alpha > 1)")
    goal_rho: Pos = Field(
        100.0, description="task.goal_constraint: the augmented Lagrangian's first penalty "
        "on the goal rows (m, rad, rad/s, m/s)")
    goal_rho_factor: Number(gt=1) = Field(
        10.0, description="... times this after a stage that cut the rows' largest magnitude "
        "by less than goal_decrease")
    goal_decrease: Fraction = Field(0.25, description="see goal_rho_factor")
    goal_rho_max: Pos = Field(1e8, description="the largest penalty")
    goal_tol: Pos = Field(
        1e-4, description="task.goal_constraint: the solve ends when every goal row is below "
        "this in magnitude (m, rad, rad/s, m/s)")


class IpoptSettings(Strict):
    formulation: Literal["dae", "dae_index1", "baumgarte"] = "dae"
    tol: Pos = 1e-6
    max_iter: Count(ge=1, le=100000) = 3000
    print_level: Count(ge=0, le=12) = 0
    linear_solver: Literal["mumps"] = "mumps"


class Solver(Strict):
    ddp: DDPSettings = Field(default_factory=DDPSettings)
    ipopt: IpoptSettings = Field(default_factory=IpoptSettings)


class VerifyCase(Strict):
    """One execution of the plan on the continuous crane, run after ``kbplan solve``."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,79}$")] | None = None
    feedback: Literal["none", "gains", "lqr", "track"] = "gains"
    mass_scale: Number(ge=0.1, le=10) = 1.0
    cable_scale: Number(ge=0.1, le=10) = 1.0
    delay_s: Number(ge=0, le=10) = 0.0
    dt: Number(gt=0, le=1) = 1e-3
    saturate: bool = True
    predict: bool = Field(False, description="with a delay: the feedback predicts the state "
                          "one delay ahead with the nominal model")
    goal_tolerance: Pos | None = Field(
        None, description="m: the terminal payload error this case may end with (default "
        "task.goal_tolerance), e.g. for a stability case under a delay")


class Robust(Strict):
    """How the plan is made to keep its verify cases (kbplan.sim.robust, docs/robust.md)."""

    method: Literal["fixed", "tighten", "headroom"] = Field(
        "fixed", description="fixed: the margins as given; tighten: replan with the margins "
        "of what failed widened, up to `rounds` times; headroom: replan once with the force "
        "and rate margins the feedback used in the verify cases")
    rounds: Count(ge=0, le=10) = Field(3, description="tighten: at most this many replans")
    start: Literal["given", "spare"] = Field(
        "given", description="tighten: the first plan's margins. given: the scenario's; "
        "spare: a task with time to spare (task.horizon at least 1.3 x the sway-limited move "
        "time) is first planned with its force, rate, sway and stroke margins one step wider "
        "(the replans' most common outcome); the loop starts again from the scenario's if "
        "that plan breaks its own constraints or fails every case")
    fallback: Literal["none", "mpc"] = Field(
        "none", description="mpc: when the kept plan keeps its own constraints but its "
        "tracking law fails a verify case, execute every case again with the closed loop of "
        "`kbplan mpc` (replanning every 0.1 s from the measured state); when that keeps "
        "every case, those are the plan's verify cases and the verdict says the crane must "
        "run it so. none: the tracking law's cases are the verdict")
