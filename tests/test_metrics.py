"""Every metric a run stores, re-derived by hand from the stored states and controls, in the
unit its name says; the payload radius (non-zero here) in every clearance; and the metrics as
read back from the result file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kbplan.io.result import read_result, write_result
from kbplan.ocp.evaluate import make_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.planner import plan
from kbplan.solvers.ddp import DDPSolver

STATIC = "scenarios/paper_static_obstacles.yaml"
R_PAY = 0.25


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    sc = load_scenario(STATIC, [f"crane.overrides.payload.radius={R_PAY}"])
    result = plan(sc)
    path = write_result(result, tmp_path_factory.mktemp("m") / "r.h5")
    return sc, build_problem(sc), result.runs[0], read_result(path).run("ddp")


def hand_clearance(sc, model, X: np.ndarray) -> np.ndarray:
    """Payload surface to each sphere's surface and the ground, m, (N+1, n_obs)."""
    P = np.array([model.payload_position(x[:10]) for x in X])
    r = sc.crane_params.payload.radius
    spheres = np.array([[np.linalg.norm(p - np.array(s.center)) - s.radius - r
                         for s in sc.obstacles.spheres] for p in P])
    ground = P[:, 2:] - sc.obstacles.ground.z - r  # the ground comes last
    return np.hstack([spheres, ground])


PARTS = {"column": ("base", "pivot"), "inner_boom": ("pivot", "knuckle"),
         "outer_boom": ("knuckle", "tip"), "inner_cylinder": ("inner_cyl_base", "inner_cyl_end"),
         "outer_cylinder": ("outer_cyl_base", "outer_cyl_end"), "cable": ("tip", "payload"),
         "payload": ("payload", None)}


def hand_part_clearance(sc, model, X: np.ndarray) -> dict[str, float]:
    """Per part, the least distance from any sphere or the ground (the column not from the
    ground it stands on) on the 10 ms resampling of q, by exact segment distances."""
    t = np.arange(len(X)) * sc.task.dt
    ts = np.linspace(0, t[-1], int(round(t[-1] / 0.01)) + 1)
    Q = np.column_stack([np.interp(ts, t, X[:, j]) for j in range(10)])
    radii = {**sc.crane_params.collision.model_dump(), "payload": sc.crane_params.payload.radius}
    out = {n: np.inf for n in PARTS}
    for q in Q:
        pts = model.crane_points(q)
        for n, (a, b) in PARTS.items():
            A = pts[a]
            B = A if b is None else pts[b]
            for sph in sc.obstacles.spheres:
                c = np.array(sph.center)
                ab = B - A
                s = 0.0 if not ab @ ab else min(max((c - A) @ ab / (ab @ ab), 0.0), 1.0)
                d = np.linalg.norm(A + s * ab - c) - sph.radius - radii[n]
                out[n] = min(out[n], d)
            if n != "column":
                out[n] = min(out[n], min(A[2], B[2]) - sc.obstacles.ground.z - radii[n])
    return out


def hand_metrics(sc, prob, run) -> dict[str, float]:
    m = prob.model
    X, U = run.x, run.u
    N = len(U)
    b = sc.bounds
    scale = np.maximum(np.abs(b.u_min), np.abs(b.u_max))
    V = U / scale
    E = X - prob.xg
    w = sc.weights
    cost = float(sum(w.Q * E[k] @ E[k] + w.R * V[k] @ V[k] for k in range(N))
                 + w.Qf * E[N] @ E[N])
    pay_N = m.payload_position(X[N, :10])
    sway = np.abs(X[:, 8:10])
    clr = hand_clearance(sc, m, X)
    out = {
        "cost": cost,
        "terminal_error_m": float(np.linalg.norm(pay_N - np.array(sc.task.goal.payload))),
        "max_sway_deg": math.degrees(sway.max()),
        "final_sway_deg": math.degrees(sway[-1].max()),
        "max_phi_m": max(float(np.linalg.norm(m.constraints(x[:10]))) for x in X),
        "iterations": float(len(run.history["cost"]) - 1),
        "barrier_schedule_shrink": float(sc.barrier.schedule == "shrink"),
    }
    for i in range(clr.shape[1]):
        out[f"min_clearance_{i + 1}_m"] = float(clr[:, i].min())
    for n, v in hand_part_clearance(sc, m, X).items():
        out[f"min_clearance_{n}_m"] = v
    return out


#: the KKT residual's figures: stationarity and complementarity are re-derived against finite
#: differences of the barrier cost and the rows in tests/test_kkt.py; here their relations
KKT = {"kkt_stationarity", "kkt_stationarity_rel", "kkt_complementarity", "kkt_primal",
       "kkt_dual", "kkt_row_violation", "kkt_goal", "kkt_defect"}


def test_every_metric_re_derived(planned) -> None:
    sc, prob, run, _ = planned
    hand = hand_metrics(sc, prob, run)
    assert set(run.metrics) - KKT == set(hand), "a metric without a re-derivation here"
    k = {name: run.metrics[name] for name in KKT}
    assert all(math.isfinite(v) and v >= 0.0 for v in k.values()), k
    assert k["kkt_goal"] == 0.0  # no goal constraint in this scenario
    assert k["kkt_defect"] < 1e-9  # a plan is a rollout of the model's own step
    assert k["kkt_primal"] == max(k["kkt_row_violation"], k["kkt_goal"], k["kkt_defect"])
    assert k["kkt_stationarity_rel"] <= k["kkt_stationarity"] * (1 + 1e-12)
    for k, v in hand.items():
        if k.startswith("min_clearance_") and not k[len("min_clearance_")].isdigit():
            assert run.metrics[k] == pytest.approx(v, abs=1e-6), k  # coal's GJK against exact
        else:
            assert run.metrics[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
    assert run.cost == run.metrics["cost"]
    assert run.iterations == run.metrics["iterations"]


def test_stored_arrays_re_derived(planned) -> None:
    sc, prob, run, _ = planned
    m = prob.model
    np.testing.assert_allclose(run.clearance, hand_clearance(sc, m, run.x), atol=1e-12)
    np.testing.assert_allclose(run.payload, [m.payload_position(x[:10]) for x in run.x],
                               atol=1e-12)
    np.testing.assert_allclose(run.constraint_violation,
                               [np.linalg.norm(m.constraints(x[:10])) for x in run.x],
                               atol=1e-15)
    np.testing.assert_allclose(run.t, np.arange(prob.N + 1) * sc.task.dt, atol=1e-12)


def test_the_payload_radius_is_kept_clear(planned) -> None:
    """The planner keeps the payload's surface (not its centre) d_safe from every sphere."""
    sc, prob, run, _ = planned
    assert run.status == "converged" and run.violations == [], run.violations
    clr = hand_clearance(sc, prob.model, run.x)
    assert clr.min() >= sc.obstacles.d_safe - 1e-6
    # the radius matters: the payload's centre passes closer than d_safe + radius would allow
    # without it (the constraint is active)
    assert clr.min() <= sc.obstacles.d_safe + 0.03  # (plan margin and mid-step rows aside)


def test_a_clearance_short_by_less_than_the_radius_is_a_violation(planned) -> None:
    """A sphere placed so the payload's centre clears it by R_PAY + d_safe / 2: the payload's
    surface is then d_safe / 2 from it (violated; a point payload would clear it by more than
    d_safe)."""
    sc, prob, run, _ = planned
    k = prob.N // 2
    p = prob.model.payload_position(run.x[k, :10])
    radius = 0.5
    gap = R_PAY + sc.obstacles.d_safe / 2
    others = [s.model_dump() for s in sc.obstacles.spheres]
    P = np.array([prob.model.payload_position(x[:10]) for x in run.x])
    for direction in ([0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [-1.0, 0, 0]):
        c = p + (radius + gap) * np.array(direction)
        if (np.linalg.norm(P - c, axis=1) - radius).min() >= gap - 1e-9:
            break
    else:
        pytest.fail("no direction where node k is the nearest")
    spheres = [*others, {"name": "probe", "center": [float(v) for v in c], "radius": radius}]
    sc2 = load_scenario(STATIC, [f"crane.overrides.payload.radius={R_PAY}",
                                 f"obstacles.spheres={json.dumps(spheres)}"])
    prob2 = build_problem(sc2)
    r2 = make_run(prob2, "ddp", "test", run.x, run.u, status="converged", message="",
                  iterations=0, solve_time_s=0.0, setup_time_s=0.0, history={})
    i = len(sc.obstacles.spheres)
    assert r2.metrics[f"min_clearance_{i + 1}_m"] == pytest.approx(gap - R_PAY, abs=1e-9)
    assert [v for v in r2.violations if "probe" in v] == [v for v in r2.violations], \
        r2.violations
    assert len(r2.violations) == 1 and "clearance" in r2.violations[0]


def _judged(prob, X, U):
    return make_run(prob, "ddp", "test", X, U, status="converged", message="", iterations=0,
                    solve_time_s=0.0, setup_time_s=0.0, history={})


@pytest.mark.parametrize("angle", [8, 9])  # phi1, phi2
def test_either_sway_angle_beyond_its_bound_is_a_violation(planned, angle: int) -> None:
    sc, prob, run, _ = planned
    X = run.x.copy()
    X[:, 8:10] = 0.0
    X[7, angle] = -math.radians(sc.bounds.phi_max_deg + 1)
    r = _judged(prob, X, run.u)
    assert r.metrics["max_sway_deg"] == pytest.approx(sc.bounds.phi_max_deg + 1)
    assert len(r.violations) == 1 and "sway" in r.violations[0], r.violations


@pytest.mark.parametrize(("j", "side"), [(0, "max"), (2, "min"), (3, "max")])
def test_a_control_beyond_one_of_its_bounds_is_a_violation(planned, j: int, side: str) -> None:
    sc, prob, run, _ = planned
    U = run.u.copy()
    b = sc.bounds
    U[5, j] = b.u_max[j] * 1.01 if side == "max" else b.u_min[j] * 1.01
    r = _judged(prob, run.x, U)
    assert len(r.violations) == 1 and f"[{b.u_min[j]:g}, {b.u_max[j]:g}]" in r.violations[0]
    assert _judged(prob, run.x, run.u).violations == []


def test_metrics_survive_the_result_file(planned) -> None:
    _, _, run, back = planned
    assert back.metrics == run.metrics
    np.testing.assert_array_equal(back.clearance, run.clearance)
    assert back.iterations == run.iterations and back.status == run.status
    assert run.gains is not None
    np.testing.assert_array_equal(back.gains, run.gains)


def test_feedback_gains_are_in_physical_units(planned) -> None:
    """Stored gains map a state deviation to a control deviation in N m / N: the backward
    pass's gains on normalized controls times u_scale, about the stored trajectory."""
    sc, prob, run, _ = planned
    solver = DDPSolver(prob)
    b = sc.barrier
    omega = float(run.history["omega"][-1])
    delta = b.delta * omega / b.omega  # omega and delta shrink together (delta above 1e-6)
    w = prob.with_barrier(omega, delta)
    V = run.u / prob.u_scale
    mu = max(float(run.history["reg"][-1]), sc.solver.ddp.reg_min)
    K = solver.gains(solver.backward(run.x, V, w, mu)[0]) * prob.u_scale[None, :, None]
    assert run.gains is not None and run.gains.shape == K.shape
    scale = np.abs(K).max()
    assert np.abs(run.gains - K).max() <= 0.05 * scale


def test_logged_violation_includes_the_terminal_state() -> None:
    """The rollout's worst violation counts x_N: the extension force at its bound in step N-2
    only (Euler: it moves the telescope in the very last step), from rest, pushes d4 past its
    upper stroke while every earlier state and every control stays within bounds."""
    prob = build_problem(load_scenario(STATIC, ["barrier.schedule=fixed"]))
    solver = DDPSolver(prob)
    N = prob.N
    V = prob.start_controls()
    V[N - 2, 1] = 0.999
    it = solver.open_loop(prob.x0, V, prob.w)
    g = prob.symbolic["g"]
    gs = prob.symbolic["g_state"]
    t = prob.stage_times()
    stage = min(float(np.asarray(g(it.X[k], V[k], prob.w, t[k])).min()) for k in range(N))
    term = float(np.asarray(gs(it.X[N], prob.w, t[N])).min())
    assert stage > 0 > term, (stage, term)  # only the terminal state is out of bounds
    assert it.metrics[2] == pytest.approx(-term, rel=1e-9)


def test_cable_clearance_by_hand() -> None:
    """A sphere beside the hanging cable, nearest to the point 80% of the way from the boom tip
    to the payload: the cable's clearance is the sideways gap (a check of the whole cable, not
    of one end)."""
    sc0 = load_scenario(STATIC)
    prob0 = build_problem(sc0)
    m = prob0.model
    tip, pay = m.tip_position(prob0.x0[:10]), m.payload_position(prob0.x0[:10])
    axis = (pay - tip) / np.linalg.norm(pay - tip)
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.array([1.0, 0, 0])
    side = side - axis * (side @ axis)
    side /= np.linalg.norm(side)
    radius, gap = 0.3, 0.25
    c = tip + 0.8 * (pay - tip) + (radius + gap) * side
    spheres = [{"name": "beside", "center": [float(v) for v in c], "radius": radius}]
    prob = build_problem(load_scenario(STATIC, [f"obstacles.spheres={json.dumps(spheres)}"]))
    X = np.tile(prob.x0, (prob.N + 1, 1))
    U = np.tile(prob.u_hold, (prob.N, 1))
    r = make_run(prob, "ddp", "test", X, U, status="converged", message="", iterations=0,
                 solve_time_s=0.0, setup_time_s=0.0, history={})
    # the cable is a capsule of the crane file's radius; verified by coal
    r_cable = prob.scenario.crane_params.collision.cable
    assert r.metrics["min_clearance_cable_m"] == pytest.approx(gap - r_cable, abs=1e-6)
    # the payload itself is farther: only the cable comes this close
    assert r.metrics["min_clearance_1_m"] > gap + 0.05
