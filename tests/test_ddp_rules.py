"""The rules of the DDP iteration, each a pure function, tested on numbers worked out by hand;
and the Armijo acceptance binding inside the real line search."""

from __future__ import annotations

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


#: the executable scenario's tests below plan in full coordinates (state 24), as before it
#: switched to reduced ones: its reduced RK4 step compiles in about 3x the time of the full
#: one (gcc 235 against 80 s, side by side under load 3-4), more than a fresh make test can
#: afford; the reduced solve is tested by the slow shipped-scenario test and regression case
FULL = "task.coordinates=full"


def _line(solver: DDPSolver):
    """The first Newton direction from the holding controls, and the cost along it at
    alpha = 2^-8 .. 2^2 (rollouts with the direction's feedback; inf where one diverged)."""
    prob = solver.prob
    cur = solver.open_loop(prob.x0, prob.start_controls(), prob.w)
    K, d, dv1, dv2 = solver.backward(cur.X, cur.V, prob.w, 1e-5)
    alphas = 2.0 ** np.arange(-8, 3)
    costs = np.array([solver.rollout(cur.X, cur.V, K, d, a, prob.w).cost for a in alphas])
    costs[~np.isfinite(costs)] = np.inf  # a rollout that diverged
    return cur, K, d, dv1, dv2, alphas, costs


def test_lengthened_step_is_the_rollout_at_the_longer_alpha(solver: DDPSolver) -> None:
    """``lengthen`` returns a trial that is the rollout at its alpha, with a lower cost than
    the full step, and stops at the first longer step that does not lower the cost; a full
    step at the line's minimum is refused at once. The premise is constructed, not hoped for
    along some iteration path: the step is a fraction s of the Newton step along which the
    cost falls, and the model handed over expects a quarter of the step's linear decrease, so
    every full step beats it and ``extrapolate`` always asks for a longer one."""
    prob = solver.prob
    base = solver.settings
    cur, K, d, dv1, dv2, alphas, costs = _line(solver)
    best = int(np.argmin(costs[:-1]))  # the line's lowest grid point (2 alpha on the grid too)
    assert best >= 3 and costs[best] < cur.cost, costs  # the cost falls along the direction
    try:
        solver.settings = base.model_copy(update={"max_alpha": 16.0, "extrapolate": 1.5})
        # lengthened: from an eighth of the line's lowest point, every doubling lowers the
        # cost up to that point (the grid's costs fall monotonically there)
        s = alphas[best - 3]
        assert np.all(np.diff(costs[best - 3:best + 1]) < 0), costs
        ds, m1, m2 = s * d, 0.25 * s * dv1, 0.0
        trial = solver.rollout(cur.X, cur.V, K, ds, 1.0, prob.w)
        assert extrapolate(1.0, cur.cost - trial.cost, m1, m2, solver.settings) == 2.0
        alpha, longer, n = solver.lengthen(cur, K, ds, m1, m2, prob.w, 1.0, trial)
        assert alpha >= 8.0 and longer.cost < trial.cost
        again = solver.rollout(cur.X, cur.V, K, ds, alpha, prob.w)
        assert again.cost == longer.cost and np.array_equal(again.V, longer.V)
        half = solver.rollout(cur.X, cur.V, K, ds, alpha / 2, prob.w)
        assert longer.cost < half.cost  # every doubling lowered the cost
        doublings = round(np.log2(alpha))
        more = extrapolate(alpha, cur.cost - longer.cost, m1, m2, solver.settings)
        if more is None:  # it stopped because max_alpha asks for no longer step
            assert n == doublings and alpha == 16.0
        else:  # or because the longer one was refused
            assert n == doublings + 1
            assert not solver.rollout(cur.X, cur.V, K, ds, more, prob.w).cost < longer.cost
        # refused: a full step at the line's lowest point; its double costs more
        s = alphas[best]
        trial = solver.rollout(cur.X, cur.V, K, s * d, 1.0, prob.w)
        m1 = 0.25 * s * dv1
        assert extrapolate(1.0, cur.cost - trial.cost, m1, 0.0, solver.settings) == 2.0
        alpha, kept, n = solver.lengthen(cur, K, s * d, m1, 0.0, prob.w, 1.0, trial)
        assert (alpha, n) == (1.0, 1) and kept is trial
    finally:
        solver.settings = base


@pytest.fixture(scope="module")
def solver() -> DDPSolver:
    # the light crane: its first step from the holding controls falls short of the model
    return DDPSolver(build_problem(load_scenario("scenarios/paper_static_obstacles.yaml",
                                                 ["barrier.schedule=fixed",
                                                  "crane.preset=light"])))


def test_armijo_rejects_a_decreasing_step_that_falls_short(solver: DDPSolver) -> None:
    """Along the iterates from the holding controls, the first accepted step that gains much
    less than the quadratic model predicts (the obstacle terms bend the cost). With
    armijo = 0 it is taken; with armijo just above its ratio it is refused and a shorter step
    that meets the Armijo test is taken instead. (The default armijo = 1e-4 never binds on the
    shipped scenarios, so only a test like this one sees the rule.)"""
    prob = solver.prob
    cur = solver.open_loop(prob.x0, prob.start_controls(), prob.w)
    base = solver.settings

    def ratio(a: float) -> float:
        trial = solver.rollout(cur.X, cur.V, K, d, a, prob.w)
        return (cur.cost - trial.cost) / -(a * dv1 + a * a * dv2)

    try:
        solver.settings = base.model_copy(update={"armijo": 0.0})
        # the iterates of the armijo = 0 line search, up to the first whose accepted step
        # decreases the cost far less than predicted
        for _ in range(20):
            K, d, dv1, dv2 = solver.backward(cur.X, cur.V, prob.w, 1e-5)
            a0, step, n0 = solver.line_search(cur, K, d, dv1, dv2, prob.w)
            assert step is not None
            r0 = ratio(a0)
            if r0 < 0.5:
                break
            cur = step
        assert 0 < r0 < 0.5, r0  # a decrease, well short of the prediction
        c = r0 + 0.5 * (1 - r0)
        solver.settings = base.model_copy(update={"armijo": c})
        alpha, trial, n = solver.line_search(cur, K, d, dv1, dv2, prob.w)
    finally:
        solver.settings = base
    assert trial is not None and alpha < a0 and n > n0
    assert ratio(alpha) >= c
    assert all(ratio(a) < c for a in BACKTRACK_ALPHAS if a > alpha)


def test_solver_reads_its_options_from_the_scenario() -> None:
    sc = load_scenario("scenarios/paper_static_obstacles.yaml",
                       ["solver.ddp.armijo=0.25", "solver.ddp.short_step=0.3",
                        "solver.ddp.reg_step=0.5", "barrier.omega_min=0.05"])
    prob = build_problem(sc)
    s = DDPSolver(prob)
    assert (s.settings.armijo, s.settings.short_step, s.settings.reg_step) == (0.25, 0.3, 0.5)
    assert s.barrier.omega_min == 0.05
    assert np.array_equal(prob.start_controls()[3], prob.u_hold / prob.u_scale)


def test_warm_start_off_plans_the_whole_crane_from_the_start() -> None:
    """The executable scenario sets solver.ddp.warm_start: false: ``kbplan solve``'s backend
    then runs exactly the direct solve of the whole-crane problem; with it on, the
    payload-only solve comes first."""
    from kbplan.solvers import ddp

    path = "scenarios/static_obstacles_executable.yaml"
    prob = build_problem(load_scenario(path, [FULL]))
    assert prob.whole_crane and not prob.scenario.solver.ddp.warm_start
    run = ddp.solve(prob)
    direct = DDPSolver(prob).solve()
    assert run.iterations == direct.iterations and "warm start" not in run.message
    assert np.array_equal(run.x, prob.controls(direct.X, direct.V)[0])
    warm = ddp.solve(build_problem(load_scenario(path, ["solver.ddp.warm_start=true", FULL])))
    assert "warm start" in warm.message and warm.iterations > direct.iterations


def test_threads_change_no_number() -> None:
    """solver.ddp.threads evaluates the stages' derivatives on several threads: the gains,
    steps and expected decrease are exactly those of one thread."""
    path = "scenarios/static_obstacles_executable.yaml"
    one, two = (DDPSolver(build_problem(load_scenario(path, [f"solver.ddp.threads={n}", FULL])))
                for n in (1, 2))
    assert (one.settings.threads, two.settings.threads) == (1, 2)
    prob = one.prob
    cur = one.open_loop(prob.z0, 0.3 * np.sin(np.arange(prob.N * 4)).reshape(prob.N, 4),
                        prob.w)
    a = one.backward(cur.X, cur.V, prob.w, 1e-3)
    b = two.backward(cur.X, cur.V, prob.w, 1e-3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[2:] == b[2:]


def _direct(retry: bool) -> list[str]:
    """The whole-crane Sec. 4.2 scenario planned directly (no warm start)."""
    return ["solver.ddp.warm_start=false", f"solver.ddp.retry_warm={str(retry).lower()}"]


PATH_WHOLE = "scenarios/paper_static_obstacles_whole_crane.yaml"


def _cut_direct(monkeypatch, max_iter: int) -> None:
    """The direct solve (no warm start) stops after ``max_iter`` iterations, so its plan is
    far from the goal and violates a hard constraint on any machine; a solve from the warm
    start runs as it would."""
    real = ddp._solve_warm

    def cut(solver, warm, progress):
        if warm is not None:
            return real(solver, warm, progress)
        kept = solver.settings
        solver.settings = kept.model_copy(update={"max_iter": max_iter})
        try:
            return real(solver, warm, progress)
        finally:
            solver.settings = kept

    monkeypatch.setattr(ddp, "_solve_warm", cut)


def test_an_infeasible_direct_plan_is_retried_from_the_warm_start(monkeypatch) -> None:
    """retry_warm: a direct solve whose plan violates a hard constraint (constructed: it is
    stopped after 2 iterations) is solved again from the payload-only warm start; the retry's
    plan keeps every hard constraint, and its iterations, history and time are reported with
    the direct solve's. Without retry_warm the direct plan is returned as it is."""
    _cut_direct(monkeypatch, 2)
    direct = ddp.solve(build_problem(load_scenario(PATH_WHOLE, _direct(False))))
    assert not direct.feasible and direct.iterations == 2
    retried = ddp.solve(build_problem(load_scenario(PATH_WHOLE, _direct(True))))
    assert retried.feasible and "retried from the payload-only warm start" in retried.message
    assert retried.iterations > direct.iterations
    assert len(retried.history["cost"]) == retried.iterations + 1  # one row per iteration, + 0
    assert np.array_equal(retried.history["cost"][:3], direct.history["cost"])  # direct rows
    assert retried.solve_time_s > direct.solve_time_s


def test_a_retry_that_does_no_better_keeps_the_direct_plan(monkeypatch) -> None:
    """When the retry's plan violates as many hard constraints as the direct one
    (constructed: the retry returns the direct solve's result again), the direct plan is kept
    as it was, its time grows by the retry's, and the message says so."""
    _cut_direct(monkeypatch, 2)
    first: list = []
    real = ddp._solve_warm

    def same_again(solver, warm, progress):
        if warm is None:
            first.append(real(solver, warm, progress))
            return first[-1]
        res = first[-1]
        return ddp.DDPResult(**{**res.__dict__, "history": dict(res.history)})

    monkeypatch.setattr(ddp, "_solve_warm", same_again)
    a = ddp.solve(build_problem(load_scenario(PATH_WHOLE, _direct(False))))
    b = ddp.solve(build_problem(load_scenario(PATH_WHOLE, _direct(True))))
    assert not a.feasible and not b.feasible and "did no better" in b.message
    assert np.array_equal(a.x, b.x) and a.iterations == b.iterations
