"""The rules of the DDP iteration, each a pure function, tested on numbers worked out by hand;
and the Armijo acceptance binding inside the real line search."""

from __future__ import annotations

import re

import numpy as np
import pytest

from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import Barrier, DDPSettings, load_scenario
from kbplan.solvers import ddp
from kbplan.solvers.ddp import (
    BACKTRACK_ALPHAS,
    DDPSolver,
    extrapolate,
    last_stage,
    reg_after_step,
    reg_increase,
    shrink_barrier,
    stage_converged,
    step_accepted,
    undamp,
)

S = DDPSettings()  # reg_init 1e-5, reg_min 1e-9, reg_max 1e9, short_step 0.5, reg_step 1e-2


# --- regularization -------------------------------------------------------------------------
def test_reg_increase_starts_at_eps_then_grows_tenfold() -> None:
    assert reg_increase(0.0, S) == 1e-5
    assert reg_increase(1e-5, S) == pytest.approx(1e-4, rel=1e-15)
    assert reg_increase(3e-2, S) == pytest.approx(0.3, rel=1e-15)
    assert reg_increase(1e-7, S) == 1e-5  # below eps: back to eps


def test_reg_increase_never_stays_at_zero() -> None:
    """With reg_init = 0 a failure must still raise mu (to reg_min), or DDP would repeat the
    same failing backward pass forever."""
    s = DDPSettings(reg_init=0.0)
    assert reg_increase(0.0, s) == s.reg_min > 0


def test_reg_after_a_full_step_falls_tenfold_then_to_zero() -> None:
    assert reg_after_step(1e-3, 1.0, S) == pytest.approx(1e-4, rel=1e-15)
    assert reg_after_step(1e-8, 1.0, S) == pytest.approx(1e-9)  # 1e-9 is still >= reg_min
    assert reg_after_step(1e-8 * 0.99, 1.0, S) == 0.0  # this is below
    assert reg_after_step(1e-8 * 1.01, 1.0, S) == pytest.approx(1.01e-9, rel=1e-12)
    assert reg_after_step(0.0, 1.0, S) == 0.0
    assert reg_after_step(1e-3, S.short_step, S) == pytest.approx(1e-4)  # boundary: full


def test_reg_after_a_short_step_rises_to_reg_step_clamped_to_reg_max() -> None:
    assert reg_after_step(0.0, 0.25, S) == 1e-2
    assert reg_after_step(0.1, 0.25, S) == pytest.approx(1.0, rel=1e-15)
    assert reg_after_step(1e9, 0.25, S) == 1e9
    s = DDPSettings(short_step=0.2, reg_step=5.0)
    assert reg_after_step(0.0, 0.25, s) == 0.0  # 0.25 is not short here
    assert reg_after_step(0.0, 0.125, s) == 5.0


# --- stage convergence ----------------------------------------------------------------------
def test_stages_before_the_last_converge_to_tol_stage() -> None:
    s = DDPSettings(tol_stage=1e-2)
    # an expected decrease of 0.5 % of the cost ends an early stage, not the last one
    assert stage_converged(-0.005 * 50, 50.0, None, s, last=False)
    assert not stage_converged(-0.005 * 50, 50.0, None, s, last=True)
    assert not stage_converged(-0.011 * 50, 50.0, None, s, last=False)
    assert stage_converged(-1.0, 50.0, 0.009, s, last=False)  # the cost change too
    assert not stage_converged(-1.0, 50.0, 0.011, s, last=False)
    # unset: every stage to tol
    assert not stage_converged(-0.005 * 50, 50.0, None, S, last=False)
    assert stage_converged(-0.9e-6 * 50, 50.0, None, S, last=False)


def test_stage_converges_on_a_small_expected_decrease_relative_to_the_cost() -> None:
    assert stage_converged(-0.9e-6 * 50, 50.0, None, S)
    assert not stage_converged(-1.1e-6 * 50, 50.0, None, S)
    assert not stage_converged(-1.1e-6 * 50, -50.0, None, S)  # |cost|
    # a cost below 1 is measured against 1, not against itself
    assert stage_converged(-0.9e-6, 1e-3, None, S)
    assert not stage_converged(-1.1e-6, 1e-3, None, S)


def test_stage_converges_on_a_small_relative_cost_change() -> None:
    assert stage_converged(-1.0, 50.0, 0.9e-6, S)
    assert not stage_converged(-1.0, 50.0, 1.1e-6, S)
    assert not stage_converged(-1.0, 50.0, None, S)


def test_only_an_undamped_step_can_end_a_stage() -> None:
    assert undamp(1e-5, S) is None  # mu <= eps: the step counts
    assert undamp(0.0, S) is None
    assert undamp(1e-3, S) == pytest.approx(1e-4, rel=1e-15)


# --- line-search acceptance -----------------------------------------------------------------
def test_armijo_needs_a_fraction_of_the_expected_decrease() -> None:
    dv1, dv2 = -2.0, 0.5  # expected decrease at alpha: 2 alpha - 0.5 alpha^2
    exp1 = 1.5
    assert step_accepted(1e-4 * exp1, 1.0, dv1, dv2, "backtracking", 1e-4)
    assert not step_accepted(0.99e-4 * exp1, 1.0, dv1, dv2, "backtracking", 1e-4)
    exp_half = 2 * 0.5 - 0.5 * 0.25
    assert step_accepted(0.3 * exp_half, 0.5, dv1, dv2, "backtracking", 0.3)
    assert not step_accepted(0.29 * exp_half, 0.5, dv1, dv2, "backtracking", 0.3)
    assert not step_accepted(-1e-12, 1.0, dv1, dv2, "backtracking", 0.0)  # an increase
    assert step_accepted(0.0, 1.0, dv1, dv2, "backtracking", 0.0)


def test_paper_rule_takes_any_decrease() -> None:
    assert step_accepted(1e-12, 1.0, -2.0, 0.5, "paper", 0.9)
    assert not step_accepted(0.0, 1.0, -2.0, 0.5, "paper", 0.0)


# --- barrier schedule -----------------------------------------------------------------------
def test_fixed_schedule_has_one_stage() -> None:
    b = Barrier(schedule="fixed")
    assert last_stage(0.1, b) and last_stage(1e-9, b)


def test_shrink_schedule_stops_before_omega_min() -> None:
    b = Barrier(schedule="shrink", omega=0.1, delta=0.01, shrink_factor=0.2, omega_min=1e-3)
    om, de, stages = b.omega, b.delta, [b.omega]
    while not last_stage(om, b):
        om, de = shrink_barrier(om, de, b)
        stages.append(om)
    # 0.1, 0.02, 0.004; the next, 0.0008, is below omega_min
    assert stages == pytest.approx([0.1, 0.02, 0.004], rel=1e-12)
    assert de == pytest.approx(0.01 * 0.2**2, rel=1e-12)
    # reaching omega_min exactly still counts as a stage (rounding aside)
    assert not last_stage(5e-3, b)
    assert shrink_barrier(5e-3, 1e-6, b) == pytest.approx((1e-3, 1e-6))  # delta floor


# --- the Armijo test binding in the real line search ----------------------------------------
# --- extrapolation ----------------------------------------------------------------------------
def test_extrapolate_doubles_a_full_step_that_beat_the_model() -> None:
    s = DDPSettings(max_alpha=4.0, extrapolate=1.5)
    dv1, dv2 = -2.0, 0.5  # expected decrease at alpha: 2 alpha - alpha^2 / 2: 1.5 at 1, 2 at 2
    assert extrapolate(1.0, 1.5 * 1.5 * 1.01, dv1, dv2, s) == 2.0
    assert extrapolate(1.0, 1.5 * 1.5 * 0.99, dv1, dv2, s) is None  # not enough
    assert extrapolate(2.0, 1.5 * 2.0 * 1.01, dv1, dv2, s) == 4.0
    assert extrapolate(4.0, 1e3, dv1, dv2, s) is None  # max_alpha reached
    assert extrapolate(0.5, 1e3, dv1, dv2, s) is None  # only full steps are lengthened
    assert extrapolate(1.0, 1e3, dv1, dv2, DDPSettings()) is None  # max_alpha 1: never
    assert extrapolate(1.0, 1e3, 0.0, 0.0, s) is None  # the model expects nothing


@pytest.fixture(scope="module")
def solver() -> DDPSolver:
    # the light crane's Sec. 4.2 problem, one barrier stage (its code is shared with the
    # other tests of the light crane's obstacle scenario)
    return DDPSolver(build_problem(load_scenario("scenarios/paper_static_obstacles.yaml",
                                                 ["barrier.schedule=fixed",
                                                  "crane.preset=light"])))


@pytest.fixture
def first_step(solver: DDPSolver):
    """The first iterate from the holding controls and its backward pass: (cur, K, d, dv1,
    dv2). A fixed computation (no iteration path): its full and half steps raise the cost
    (the barrier of the obstacles), a quarter step lowers it as the model predicts."""
    prob = solver.prob
    cur = solver.open_loop(prob.x0, prob.start_controls(), prob.w)
    K, d, dv1, dv2 = solver.backward(cur.X, cur.V, prob.w, 1e-5)
    return cur, K, d, dv1, dv2


def test_lengthened_step_is_the_rollout_at_the_longer_alpha(solver: DDPSolver,
                                                            first_step) -> None:
    """``lengthen`` on a step that stops short of its model: the first step's direction cut
    to an eighth (its rollout at alpha is the real step's at alpha / 8) with a model whose
    curvature is too high (dv2 = 0.4 |dv1|: the Gauss-Newton case the rule is for). The full
    step beats that model by more than ``extrapolate``, so alpha 2 is tried and lowers the
    cost; alpha 4 (the real half step, which raises it) is tried and refused: the trial is
    the rollout at alpha 2, bit for bit, with a lower cost than alpha 1's."""
    cur, K, d, dv1, dv2 = first_step
    w = solver.prob.w
    base = solver.settings
    ds, m1 = d / 8, dv1 / 8
    m2 = -0.4 * m1
    try:
        solver.settings = base.model_copy(update={"max_alpha": 16.0, "extrapolate": 1.2})
        full = solver.rollout(cur.X, cur.V, K, ds, 1.0, w)
        # the premise, constructed: the full step beat the model by more than extrapolate
        assert extrapolate(1.0, cur.cost - full.cost, m1, m2, solver.settings) == 2.0
        alpha, longer, n = solver.lengthen(cur, K, ds, m1, m2, w, 1.0, full)
        more = extrapolate(alpha, cur.cost - longer.cost, m1, m2, solver.settings)
    finally:
        solver.settings = base
    assert alpha == 2.0 and longer.cost < full.cost
    again = solver.rollout(cur.X, cur.V, K, ds, alpha, w)
    assert again.cost == longer.cost and np.array_equal(again.V, longer.V)
    # it asked for alpha 4, whose rollout does not lower the cost: refused, one rollout more
    assert more == 4.0 and n == 2
    assert not solver.rollout(cur.X, cur.V, K, ds, more, w).cost < longer.cost
    # with its own model (dv1 / 8, dv2 / 64: it predicts the short step well) it is not
    # lengthened at all
    solver.settings = base.model_copy(update={"max_alpha": 16.0, "extrapolate": 1.2})
    try:
        same = solver.lengthen(cur, K, ds, m1, dv2 / 64, w, 1.0, full)
    finally:
        solver.settings = base
    assert same[0] == 1.0 and same[1] is full and same[2] == 0


def test_armijo_rejects_a_decreasing_step_that_falls_short(solver: DDPSolver,
                                                           first_step) -> None:
    """At the first iterate (a fixed computation), the line search with armijo = 0 takes the
    first step that lowers the cost (alpha 1/4: the full and half steps raise it). With
    armijo between that step's ratio of actual to predicted decrease and the next shorter
    step's (the ratio grows towards 1 as the step shrinks), the 1/4 step is refused and the
    shorter one, which meets the Armijo test, is taken; every longer step fails the test.
    (The default armijo = 1e-4 never binds on the shipped scenarios, so only a test like
    this one sees the rule.)"""
    cur, K, d, dv1, dv2 = first_step
    w = solver.prob.w
    base = solver.settings

    def ratio(a: float) -> float:
        trial = solver.rollout(cur.X, cur.V, K, d, a, w)
        return (cur.cost - trial.cost) / -(a * dv1 + a * a * dv2)

    try:
        solver.settings = base.model_copy(update={"armijo": 0.0})
        a0, step, n0 = solver.line_search(cur, K, d, dv1, dv2, w)
        assert step is not None and a0 < 1.0
        r0, r1 = ratio(a0), ratio(a0 / 2)
        assert 0 < r0 < r1 - 1e-3, (r0, r1)  # the premise: a shorter step meets more
        c = 0.5 * (r0 + r1)
        solver.settings = base.model_copy(update={"armijo": c})
        alpha, trial, n = solver.line_search(cur, K, d, dv1, dv2, w)
    finally:
        solver.settings = base
    assert trial is not None and alpha == a0 / 2 and n == n0 + 1
    assert ratio(alpha) >= c
    assert all(ratio(a) < c for a in BACKTRACK_ALPHAS if a > alpha)


@pytest.mark.parametrize("failure", ["no_step", "indefinite"])
def test_an_undamped_retry_that_finds_no_step_lets_the_damped_verdict_stand(
        solver: DDPSolver, monkeypatch: pytest.MonkeyPatch, failure: str) -> None:
    """A step at mu = 100 looks converged; judged again at 10 (``undamp``) the backward pass
    finds no step (no descent, or Q_uu indefinite). Raising mu again would repeat the damped
    step and undamp it once more, round and round without an iteration: the solve of a
    workspace task did so until stopped. The damped verdict stands: the stage, the last of
    the fixed schedule, ends converged, at the damped step's mu, after a bounded number of
    backward passes."""
    from kbplan.solvers.iterate import Step

    mus: list[float] = []

    def step(cur, w, mu, extend=True):  # noqa: ANN001, ANN202
        mus.append(mu)
        assert len(mus) < 100, f"went round: mu {mus[-6:]}"
        if mu >= 100.0:
            return Step(np.zeros(1), dv1=-1e-12)  # converged-looking, no step taken
        if failure == "indefinite" and mu > 1.0:
            return Step(None)
        return Step(np.zeros(1), dv1=-1.0)  # a decrease promised, no step found

    monkeypatch.setattr(solver, "step", step)
    res = solver.solve()
    assert res.status == "converged" and res.iterations == 0
    up = [m for m in mus if m >= 100.0]
    assert len(up) == 2 and mus[-1] == up[0]  # the damped step, once more, then the end
    assert 10.0 == pytest.approx(mus[mus.index(up[0]) + 1])  # undamped once


def test_passes_without_an_iteration_are_bounded(solver: DDPSolver,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever loop of passes takes no step, a solve ends: at most PASSES_PER_ITERATION per
    iteration of max_iter, and 100, then max_iter's status with the count in words."""
    passes: list[int] = []

    def idle(st, log):  # noqa: ANN001, ANN202
        passes.append(st.it)  # a pass that takes no step and never ends the stage
        return None

    monkeypatch.setattr(solver, "_iterate", idle)
    monkeypatch.setattr(solver, "settings", solver.settings.model_copy(update={"max_iter": 7}))
    res = solver.solve()
    assert len(passes) == ddp.PASSES_PER_ITERATION * 7 + 100 and res.iterations == 0
    assert res.status == "max_iter" and f"stopped after {len(passes)} backward passes" in \
        res.message


def test_solver_reads_its_options_from_the_scenario() -> None:
    sc = load_scenario("scenarios/paper_static_obstacles.yaml",
                       ["solver.ddp.armijo=0.25", "solver.ddp.short_step=0.3",
                        "solver.ddp.reg_step=0.5", "barrier.omega_min=0.05"])
    prob = build_problem(sc)
    s = DDPSolver(prob)
    assert (s.settings.armijo, s.settings.short_step, s.settings.reg_step) == (0.25, 0.3, 0.5)
    assert s.barrier.omega_min == 0.05
    assert np.array_equal(prob.start_controls()[3], prob.u_hold / prob.u_scale)


#: the light crane's whole-crane Sec. 4.2 problem, planned directly: its compiled code is the
#: regression case's (the whole-crane scenario) and the retry tests' below, so these tests
#: add no compile of their own (they used the executable scenario in full coordinates before:
#: four libraries only they needed)
WHOLE = "scenarios/paper_static_obstacles_whole_crane.yaml"
DIRECT = ["crane.preset=light", "solver.ddp.warm_start=false", "solver.ddp.retry_warm=false"]


def test_warm_start_off_plans_the_whole_crane_from_the_start() -> None:
    """solver.ddp.warm_start: false (the executable scenario sets it): ``kbplan solve``'s
    backend then runs exactly the direct solve of the whole-crane problem; with it on, the
    payload-only solve comes first and its iterations are counted in the total."""
    exe = build_problem(load_scenario("scenarios/static_obstacles_executable.yaml"))
    assert exe.whole_crane and not exe.scenario.solver.ddp.warm_start  # (not solved here)
    prob = build_problem(load_scenario(WHOLE, DIRECT))
    assert prob.whole_crane
    run = ddp.solve(prob)
    direct = DDPSolver(prob).solve()
    assert run.iterations == direct.iterations and "warm start" not in run.message
    assert np.array_equal(run.x, prob.controls(direct.X, direct.V)[0])
    warm = ddp.solve(build_problem(load_scenario(WHOLE, [*DIRECT,
                                                         "solver.ddp.warm_start=true"])))
    # the payload-only solve's iterations are counted with the whole crane's (not how many
    # more there are than the direct solve's: that depends on the machine's rounding)
    first = int(re.search(r"warm start: (\d+) iterations", warm.message).group(1))
    assert 0 < first <= warm.iterations == len(warm.history["cost"]) - 1


def test_threads_change_no_number() -> None:
    """solver.ddp.threads evaluates the stages' derivatives on several threads: the gains,
    steps and expected decrease are exactly those of one thread."""
    one, two = (DDPSolver(build_problem(load_scenario(WHOLE, [*DIRECT,
                                                              f"solver.ddp.threads={n}"])))
                for n in (1, 2))
    assert (one.settings.threads, two.settings.threads) == (1, 2)
    prob = one.prob
    # the holding controls with a wiggle; mu = 1 keeps Q_uu positive definite along it
    wiggle = 0.01 * np.sin(np.arange(prob.N * 4)).reshape(prob.N, 4)
    cur = one.open_loop(prob.z0, prob.start_controls() + wiggle, prob.w)
    a = one.backward(cur.X, cur.V, prob.w, 1.0)
    b = two.backward(cur.X, cur.V, prob.w, 1.0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[2:] == b[2:]


def _direct_cut_short(monkeypatch: pytest.MonkeyPatch, retry_finds_the_same: bool = False
                      ) -> None:
    """The premise of a retry, constructed: the direct solve (no warm start) stops after one
    iteration (the plan is then a quarter of the way, its goal missed by metres); the retry
    from the payload-only warm start solves as usual, or (``retry_finds_the_same``) returns
    the direct solve's plan again."""
    import copy

    real = ddp.solve_warm
    direct: list = []

    def solve_warm(solver, warm, progress):  # noqa: ANN001, ANN202
        if warm is None:
            base = solver.settings
            solver.settings = base.model_copy(update={"max_iter": 1})
            try:
                direct.append(real(solver, None, progress))
            finally:
                solver.settings = base
            return direct[-1]
        if retry_finds_the_same:
            return copy.deepcopy(direct[-1])
        return real(solver, warm, progress)

    monkeypatch.setattr(ddp, "solve_warm", solve_warm)


RETRY = ["solver.ddp.warm_start=false", "crane.preset=light"]


def test_an_infeasible_direct_plan_is_retried_from_the_warm_start(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """retry_warm: a direct solve whose plan breaks a hard constraint is retried from the
    payload-only warm start; the retry's plan keeps every hard constraint and is reported
    with both solves' iterations and time."""
    _direct_cut_short(monkeypatch)
    direct = ddp.solve(build_problem(load_scenario(WHOLE, [*RETRY,
                                                           "solver.ddp.retry_warm=false"])))
    assert not direct.feasible and direct.status == "max_iter"  # the premise
    retried = ddp.solve(build_problem(load_scenario(WHOLE, [*RETRY,
                                                            "solver.ddp.retry_warm=true"])))
    assert retried.feasible and "retried from the payload-only warm start" in retried.message
    assert retried.iterations > direct.iterations
    assert len(retried.history["cost"]) == retried.iterations + 1  # one row per iteration, + 0
    n = len(direct.history["cost"])
    assert np.array_equal(retried.history["cost"][:n], direct.history["cost"])  # direct rows
    assert retried.solve_time_s > direct.solve_time_s


def test_a_retry_that_does_no_better_keeps_the_direct_plan(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the retry does no better (here: it finds the same plan), the direct plan is kept
    as it was, and the message says so."""
    _direct_cut_short(monkeypatch, retry_finds_the_same=True)
    a = ddp.solve(build_problem(load_scenario(WHOLE, [*RETRY, "solver.ddp.retry_warm=false"])))
    b = ddp.solve(build_problem(load_scenario(WHOLE, [*RETRY, "solver.ddp.retry_warm=true"])))
    assert not a.feasible and not b.feasible and "did no better" in b.message
    assert np.array_equal(a.x, b.x) and a.iterations == b.iterations
