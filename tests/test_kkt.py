"""The interior-point DDP and the KKT residual of its plans (kbplan.ocp.kkt).

On a small version of the paper's Sec. 4.3 problem (N = 20, a sphere just above the slew, so
the clearance row is active): the residual's stationarity vector is checked against finite
differences of the barrier-augmented cost of the rollout (which it equals by the adjoint
method, whatever the plan), the interior plan's residual is small, and its objective agrees
with Ipopt's on the same discrete model with hard constraints.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import COMPARISON, small_overrides

from kbplan.ocp.kkt import kkt_residual
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers import ddp as dd
from kbplan.solvers import ipopt as ib

SCENARIO = COMPARISON


@pytest.fixture(scope="module")
def problem() -> Problem:
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides()))
    assert prob.N == 20 and prob.obstacles
    return prob


@pytest.fixture(scope="module")
def interior(problem: Problem) -> dd.DDPResult:
    b = problem.scenario.barrier.model_copy(update={"schedule": "interior"})
    return dd.DDPSolver(problem, barrier=b).solve()


def barrier_cost(solver: dd.DDPSolver, V: np.ndarray, w: np.ndarray) -> float:
    """The barrier-augmented cost of the rollout of V (the solver's own compiled rollout)."""
    return solver.open_loop(solver.prob.z0, V, w).cost


@pytest.mark.parametrize("omega", [0.1, 1e-3])
def test_stationarity_is_the_gradient_of_the_barrier_cost(problem, omega):
    """dL/dv_k with the barrier's multipliers and the costate recursion equals the gradient
    of the barrier problem's cost of the rollout: checked by central differences along
    random directions (and per component at a few stages), away from any solution."""
    solver = dd.DDPSolver(problem)
    w = problem.with_barrier(omega, 0.01 * omega / 0.1)
    rng = np.random.default_rng(3)
    V = problem.start_controls() + 0.02 * rng.standard_normal((problem.N, 4))
    res = kkt_residual(problem, solver.open_loop(problem.z0, V, w).X, V, w)
    assert np.abs(res.grad).max() > 1e-3  # not a solution: a gradient to check
    h = 1e-6
    for _ in range(3):
        D = rng.standard_normal(V.shape)
        fd = (barrier_cost(solver, V + h * D, w) - barrier_cost(solver, V - h * D, w)) / (2 * h)
        an = float(np.sum(res.grad * D))
        assert abs(fd - an) <= 1e-4 * max(1.0, np.abs(res.grad).sum()), (fd, an)
    for k, j in ((0, 0), (problem.N // 2, 2), (problem.N - 1, 3)):
        E = np.zeros_like(V)
        E[k, j] = 1.0
        fd = (barrier_cost(solver, V + h * E, w) - barrier_cost(solver, V - h * E, w)) / (2 * h)
        assert abs(fd - res.grad[k, j]) <= 1e-4 * max(1.0, abs(fd)), (k, j, fd, res.grad[k, j])


def test_complementarity_and_primal_are_those_of_the_rows(problem, interior):
    """Complementarity is max |lam g| with lam the barrier's dual estimate: omega for a row
    in the log region (g >= delta); the residual's row violation is the rows' own."""
    w = interior.w
    res = kkt_residual(problem, interior.X, interior.V, w)
    g, lam = (np.asarray(a) for a in problem.symbolic["g_lam"](
        interior.X[0], interior.V[0], w, 0.0))
    omega = float(w[problem.layout.slots["omega"]][0])
    delta = float(w[problem.layout.slots["delta"]][0])
    unsat = np.asarray(g).ravel() >= delta
    assert res.complementarity >= 0 and res.dual == 0.0
    assert res.complementarity <= 1.01 * omega
    assert res.row_violation == 0.0 and res.defect < 1e-9
    assert np.all(np.asarray(lam).ravel()[unsat] * np.asarray(g).ravel()[unsat]
                  <= omega * (1 + 1e-9))


def test_interior_plan_meets_kkt_and_ipopts_objective(problem, interior):
    """The interior schedule ends at omega_final with a small KKT residual, every hard row
    kept, and the objective of Ipopt on the same discrete model with hard constraints
    within 1e-4 (the barrier's duality gap, rows x omega_final, is far below)."""
    b = problem.scenario.barrier.model_copy(update={"schedule": "interior"})
    assert interior.status == "converged"
    assert float(interior.w[problem.layout.slots["omega"]][0]) == pytest.approx(b.omega_final)
    run = dd.run_of(problem, interior, 0.0, b)
    assert run.feasible, run.violations
    assert run.metrics["kkt_stationarity_rel"] < 1e-2
    assert run.metrics["kkt_complementarity"] <= 1.01 * b.omega_final
    assert run.metrics["kkt_primal"] <= 1e-9
    ip = ib.solve(problem, "baumgarte")
    assert ip.status == "converged"
    assert abs(run.cost - ip.cost) <= 1e-4 * ip.cost, (run.cost, ip.cost)
    # the fixed (paper) barrier stops well above it: the barrier's own optimum
    fixed = dd.run_of(problem, dd.DDPSolver(problem, barrier=b.model_copy(
        update={"schedule": "paper"})).solve(), 0.0, b)
    assert fixed.cost > ip.cost * 1.005


def test_interior_rules():
    """The monotone rule: omega times k, never below omega_final, delta in proportion; the
    last stage is the one at omega_final; a stage is centered when the expected decrease is
    below center_tol x omega (center_tol_final x omega for the last)."""
    from kbplan.ocp.scenario import Barrier

    b = Barrier(schedule="interior", omega=0.1, delta=0.01, shrink_factor=0.2,
                omega_final=1e-7, center_tol=10.0, center_tol_final=0.01)
    om, de = dd.shrink_barrier(0.1, 0.01, b)
    assert om == pytest.approx(0.02) and de == pytest.approx(0.002)
    assert dd.shrink_barrier(3e-7, 3e-8, b) == pytest.approx((1e-7, 1e-8))
    assert not dd.last_stage(2e-7, b) and dd.last_stage(1e-7, b)
    assert dd.centered(-0.9e-2, 1e-3, b) and not dd.centered(-1.1e-2, 1e-3, b)
    assert dd.centered(-0.9e-9, 1e-7, b, last=True)
    assert not dd.centered(-1.1e-9, 1e-7, b, last=True)
    paper = b.model_copy(update={"schedule": "paper"})
    assert dd.last_stage(0.1, paper) and dd.last_stage(0.1, b.model_copy(
        update={"schedule": "fixed"}))


def test_goal_update_rule():
    """The augmented Lagrangian's update: lam + rho c always; rho times goal_rho_factor (at
    most goal_rho_max) only when |c| fell by less than goal_decrease."""
    from kbplan.ocp.scenario import DDPSettings

    s = DDPSettings(goal_rho=10.0, goal_rho_factor=10.0, goal_decrease=0.25, goal_rho_max=500.0)
    lam, rho = dd.goal_update(np.array([1.0, -1.0]), 10.0, np.array([0.1, 0.2]), 1.0, s)
    assert np.allclose(lam, [2.0, 1.0]) and rho == 10.0  # 0.2 <= 0.25 x 1.0: kept
    lam, rho = dd.goal_update(lam, 10.0, np.array([0.1, 0.3]), 1.0, s)
    assert np.allclose(lam, [3.0, 4.0]) and rho == 100.0
    assert dd.goal_update(lam, 100.0, np.array([0.3]), 0.3, s)[1] == 500.0


@pytest.mark.slow
@pytest.mark.parametrize("schedule", ["shrink", "interior"])
def test_goal_constraint_reaches_the_goal_at_rest(schedule):
    """task.goal_constraint, on a 3 s horizon (in 2 s the goal at rest is out of reach within
    the bounds): with the paper's weights the plan ends on the goal (every goal row below
    solver.ddp.goal_tol, the payload within 2 cm) and at rest, every hard row kept; the KKT
    residual counts the goal rows; Ipopt with the goal rows as equalities reaches the goal
    too, at no lower objective (interior)."""
    prob = build_problem(load_scenario(SCENARIO, overrides=small_overrides(
        "task.goal_constraint=true", "task.goal_tolerance=0.02", "task.horizon=3.0")))
    free = build_problem(load_scenario(SCENARIO, overrides=small_overrides(
        "task.horizon=3.0")))
    b = prob.scenario.barrier.model_copy(update={"schedule": schedule})
    res = dd.DDPSolver(prob, barrier=b).solve()
    run = dd.run_of(prob, res, 0.0, b)
    assert res.status == "converged" and run.feasible, run.violations
    goal_tol = prob.scenario.solver.ddp.goal_tol
    c = np.asarray(prob.symbolic["goal"](res.X[-1], res.w)).ravel()
    assert np.abs(c).max() <= goal_tol
    assert run.metrics["terminal_error_m"] <= 0.02
    assert run.metrics["kkt_goal"] == pytest.approx(np.abs(c).max())
    unconstrained = dd.run_of(free, dd.DDPSolver(free, barrier=b).solve(), 0.0, b)
    assert unconstrained.metrics["terminal_error_m"] > 0.05  # what the constraint changes
    if schedule == "interior":
        ip = ib.solve(prob, "baumgarte")
        assert ip.status == "converged" and ip.metrics["terminal_error_m"] < 1e-3
        # measured: DDP 3.5233, Ipopt 3.5614 (another local minimum): DDP's constrained plan
        # is at least as good as Ipopt's
        assert run.cost <= ip.cost * (1 + 1e-3), (run.cost, ip.cost)


def test_crocoddyl_models_are_kbplans_functions(problem):
    """The bench's Crocoddyl action models (kbplan.bench) evaluate kbplan's own step and cost:
    next state, cost and every derivative equal DDPSolver.derivatives at a random point."""
    pytest.importorskip("crocoddyl")
    from kbplan import bench

    solver = dd.DDPSolver(problem)
    w = problem.with_barrier(0.01, 0.001)
    rng = np.random.default_rng(5)
    V = problem.start_controls() + 0.01 * rng.standard_normal((problem.N, 4))
    X = solver.open_loop(problem.z0, V, w).X
    D = solver.derivatives(X, V, w)
    running, terminal = bench._crocoddyl_models(problem, [w])
    for k in (0, problem.N // 2, problem.N - 1):
        m = running[k]
        data = m.createData()
        m.calc(data, X[k], V[k])
        m.calcDiff(data, X[k], V[k])
        assert np.allclose(data.xnext, X[k + 1], rtol=1e-12, atol=1e-12)
        assert np.allclose(data.Fx, D.A[k]) and np.allclose(data.Fu, D.B[k] * D.scale[None, :])
        assert np.allclose(data.Lx, D.lx[k]) and np.allclose(data.Lu, D.lu[k])
        assert np.allclose(data.Lxx, D.lxx[k]) and np.allclose(data.Luu, D.luu[k])
        assert np.allclose(data.Lxu, D.lux[k].T)
    data = terminal.createData()
    terminal.calc(data, X[-1])
    terminal.calcDiff(data, X[-1])
    assert np.allclose(data.Lx, D.lfx) and np.allclose(data.Lxx, D.lfxx)
