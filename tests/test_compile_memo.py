"""The in-process memo of built and compiled functions (``kbplan.codegen.compiled_once``,
``Problem.code_key``): a second problem of the same structure does no code generation and
plans exactly as a fresh build would; a structural difference gets its own functions."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from kbplan import codegen
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers.compiled import rollout_step_library
from kbplan.solvers.ddp import DDPSolver
from kbplan.solvers.ddp import solve as ddp_solve

STATIC = "scenarios/paper_static_obstacles.yaml"
#: runtime numbers only: goal, an obstacle, weights, the barrier, bounds, the crane's payload
RUNTIME = ["task.goal.payload[0]=-4.5", "obstacles.spheres[0].center[1]=9.0",
           "obstacles.spheres[1].radius=0.8", "weights.R=[0.2, 0.2, 0.2, 0.2]",
           "barrier.omega=0.2", "bounds.phi_max_deg=12", "crane.overrides.payload.mass=900"]


def fresh() -> None:
    """Forget every remembered function (the on-disk cache stays)."""
    codegen.forget()


def values(prob, rng: np.random.Generator) -> list[np.ndarray]:
    """The compiled cost and derivative functions at random points, with the problem's w."""
    c = prob.compiled
    out = []
    for _ in range(3):
        x = prob.x0 + rng.normal(size=prob.nx) * 0.05
        v = rng.normal(size=4) * 0.1
        out += [np.asarray(o) for o in c["stage_derivs"](x, v, prob.w, 0.7)]
        out += [np.asarray(o) for o in c["terminal_derivs"](x, prob.w, 5.0)]
    return out


def test_same_structure_shares_functions_and_gives_fresh_numbers() -> None:
    fresh()
    a = build_problem(load_scenario(STATIC))
    DDPSolver(a)
    misses, dumped = codegen.stats["memo_misses"], codegen.stats["codegen_s"]
    b = build_problem(load_scenario(STATIC, RUNTIME))
    assert b.code_key == a.code_key and not np.array_equal(b.w, a.w)
    DDPSolver(b)
    # nothing built or generated for the second problem: the same objects
    assert codegen.stats["memo_misses"] == misses and codegen.stats["codegen_s"] == dumped
    assert b.compiled is a.compiled and b.symbolic is a.symbolic
    assert rollout_step_library(b) is rollout_step_library(a)
    run_shared = ddp_solve(b)
    vals_shared = values(b, np.random.default_rng(1))
    fresh()  # the same problem built from nothing
    c = build_problem(load_scenario(STATIC, RUNTIME))
    run_fresh = ddp_solve(c)
    assert c.compiled is not b.compiled
    assert codegen.stats["memo_misses"] > misses
    for x, y in zip(vals_shared, values(c, np.random.default_rng(1)), strict=True):
        np.testing.assert_array_equal(x, y)
    assert run_shared.iterations == run_fresh.iterations > 1
    np.testing.assert_array_equal(run_shared.x, run_fresh.x)
    np.testing.assert_array_equal(run_shared.u, run_fresh.u)
    assert run_shared.metrics == run_fresh.metrics


@pytest.mark.parametrize(("override", "same"), [
    ("bounds.u_min=[-1e6, -1e6, -1e6, -1e6]", True),  # a runtime bound
    ("crane.overrides.collision.outer_boom=0.4", True),  # a part's radius (a number of w)
    ("obstacles.spheres[0].avoid=false", False),  # a constraint no longer planned
    ("obstacles.spheres[0].parts=[payload, cable]", False),  # another part kept
    ("task.hold=foh", False),  # the state grows
    ("weights.preset=smooth", False),  # more slots in w, another cost
])
def test_a_structural_difference_is_another_key(override: str, same: bool) -> None:
    a = build_problem(load_scenario(STATIC))
    b = build_problem(load_scenario(STATIC, [override]))
    assert (b.code_key == a.code_key) == same


def test_compiled_once_builds_once_per_key(tmp_path, monkeypatch) -> None:
    import casadi as ca

    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    built = []

    def build(k: float):
        def make() -> list:
            built.append(k)
            return [ca.Function("f", [x], [k * x])]
        return make

    f1 = codegen.compiled_once("memo_test", ("k", 2.0), build(2.0))
    f2 = codegen.compiled_once("memo_test", ("k", 2.0), build(2.0))
    f3 = codegen.compiled_once("memo_test", ("k", 3.0), build(3.0))
    assert f1 is f2 and f3 is not f1 and built == [2.0, 3.0]
    assert float(f1["f"]([1.0, 2.0])[1]) == 4.0 and float(f3["f"]([1.0, 2.0])[1]) == 6.0
    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path / "other"))  # another cache: rebuilt
    codegen.compiled_once("memo_test", ("k", 2.0), build(2.0))
    assert built == [2.0, 3.0, 2.0]


def test_the_rate_scale_baked_into_the_code_is_in_the_key() -> None:
    """With first-order hold the rates are scaled by a scenario number inside the graphs
    (``rate = v * v_scale``): another rate limit is another key; the same one is shared."""
    base = ["task.hold=foh", "bounds.u_rate_max=[2e5, 2e6, 2e6, 2e6]"]
    a = build_problem(load_scenario(STATIC, base))
    b = build_problem(load_scenario(STATIC, [*base, "task.goal.payload[0]=-4.5"]))
    c = build_problem(load_scenario(STATIC, ["task.hold=foh",
                                             "bounds.u_rate_max=[3e5, 2e6, 2e6, 2e6]"]))
    assert a.code_key == b.code_key
    assert c.code_key != a.code_key
    assert not np.array_equal(c.v_scale, a.v_scale)


def test_horizon_wrappers_are_shared_with_own_buffers_and_plan_as_fresh() -> None:
    """Solvers of problems that differ in w only (the crane's numbers too: the wrappers take
    them from w) share the horizon wrappers, each with its own output buffers, and plan as a
    solver built alone would."""
    fresh()
    a = DDPSolver(build_problem(load_scenario(STATIC)))
    goal = build_problem(load_scenario(STATIC, ["task.goal.payload[0]=-4.5"]))
    b = DDPSolver(goal)
    assert b._backward.f is a._backward.f and b._roll.f is a._roll.f
    assert all(x is not y for x, y in zip(b._backward.out, a._backward.out, strict=True))
    heavy = DDPSolver(build_problem(load_scenario(STATIC, ["crane.overrides.payload.mass=900"])))
    assert heavy._backward.f is a._backward.f
    dt = DDPSolver(build_problem(load_scenario(STATIC, ["task.dt=0.125"])))
    assert dt._backward.f is not a._backward.f  # dt is a constant of the wrapper
    a.solve()  # the shared wrapper used by another solver first
    shared = b.solve()
    fresh()
    alone = DDPSolver(build_problem(load_scenario(STATIC, ["task.goal.payload[0]=-4.5"])))
    assert alone._backward.f is not b._backward.f
    own = alone.solve()
    assert shared.iterations == own.iterations > 1
    np.testing.assert_array_equal(shared.X, own.X)
    np.testing.assert_array_equal(shared.V, own.V)


def test_remembered_builds_once_per_kind_and_key_until_forgotten() -> None:
    """The one process memo: a (kind, key) is built once; the same key of another kind is
    another entry; ``forget`` starts from nothing (as a fresh process)."""
    built: list[tuple[str, int]] = []

    def build(kind: str, k: int):
        def make() -> list[int]:
            built.append((kind, k))
            return [k]
        return make

    a = codegen.remembered("test_a", 1, build("test_a", 1))
    assert codegen.remembered("test_a", 1, build("test_a", 1)) is a
    b = codegen.remembered("test_b", 1, build("test_b", 1))
    assert b is not a and built == [("test_a", 1), ("test_b", 1)]
    codegen.forget()
    assert codegen.remembered("test_a", 1, build("test_a", 1)) is not a
    assert built == [("test_a", 1), ("test_b", 1), ("test_a", 1)]


def test_the_crane_numbers_in_w_reach_the_step_jacobians() -> None:
    """The iteration takes the crane's parameters from w, as the rollout does: a solver given
    w with another payload mass (the closed loop's estimate) computes the gains of a solver
    built for that mass, in a process that never saw the first (the values at 1e-12)."""
    fresh()
    light = build_problem(load_scenario(STATIC))
    heavy = build_problem(load_scenario(STATIC, ["crane.overrides.payload.mass=900"]))
    assert heavy.code_key == light.code_key
    a = DDPSolver(light)
    sol = a.solve()
    X, V = sol.X, sol.V
    slot = light.layout.slots["p"]
    w = light.w.copy()
    w[slot] = heavy.w[slot]
    assert not np.array_equal(w[slot], light.w[slot])
    K1, d1, *_ = a.backward(X, V, w, 0.0)
    K0, d0, *_ = a.backward(X, V, light.w, 0.0)
    fresh()
    K2, d2, *_ = DDPSolver(heavy).backward(X, V, w, 0.0)
    np.testing.assert_allclose(K1, K2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d1, d2, rtol=1e-12, atol=1e-12)
    assert not np.allclose(K1, K0)  # the mass matters
    # the inspection path too: the step Jacobians at the heavy crane's parameters
    D = a.derivatives(X, V, w)
    _, A, _ = heavy.step_jac_function(X[3], V[3] * a._scale, heavy.model.p, heavy.step_c)
    np.testing.assert_array_equal(D.A[3], np.asarray(ca.densify(A)))


def test_a_later_process_loads_a_structure_by_the_index(tmp_path, monkeypatch) -> None:
    """The cache's index (``codegen.compiled_once`` across processes): after the memo is
    forgotten, as in a new process, the library is loaded by its index entry without
    building the graphs; the same numbers. Another version of kbplan's code, or a library
    gone from the cache, builds again."""
    if codegen.compiler() is None:
        pytest.skip("no C compiler: nothing is compiled or indexed")
    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    built = []

    def make() -> list:
        built.append(1)
        return [ca.Function("f", [x], [ca.sin(x) * 3.0]), ca.Function("g", [x], [x[0] * x[1]])]

    def new_process() -> dict:
        codegen.forget()
        return codegen.compiled_once("index_test", ("k", 1), make)

    a = new_process()
    assert len(built) == 1 and len(list((tmp_path / "index").glob("index_test_*.json"))) == 1
    hits = codegen.stats["index_hits"]
    b = new_process()
    assert len(built) == 1 and codegen.stats["index_hits"] == hits + 1
    assert set(b) == {"f", "g"} and b["f"] is not a["f"]
    for name in ("f", "g"):
        np.testing.assert_array_equal(np.asarray(b[name]([0.3, -1.2])),
                                      np.asarray(a[name]([0.3, -1.2])))
    monkeypatch.setitem(codegen._fingerprint, "code", "another version of the code")
    new_process()
    assert len(built) == 2  # another code: another entry, built (the library is the same)
    monkeypatch.undo()
    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path))
    for lib in tmp_path.glob("index_test_*.so"):
        lib.unlink()
    compiled = codegen.stats["compiled"]
    c = new_process()
    assert len(built) == 3 and codegen.stats["compiled"] == compiled + 1  # stale: built anew
    np.testing.assert_array_equal(np.asarray(c["f"]([0.3, -1.2])),
                                  np.asarray(a["f"]([0.3, -1.2])))


def test_the_kkt_residual_builds_no_graph_of_the_obstacles() -> None:
    """The KKT residual takes the obstacles' rows from their compiled functions: a solve
    of the paper's obstacle scenario builds the graph without obstacle rows only (the
    whole problem's graph with every obstacle's rows took a second or more to build)."""
    fresh()
    prob = build_problem(load_scenario(STATIC))
    run = ddp_solve(prob)
    assert run.metrics["kkt_stationarity"] >= 0.0
    kinds = {k for k, _ in codegen._memo}
    assert "symbolic_base" in kinds and "symbolic" not in kinds
