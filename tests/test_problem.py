"""The optimal control problem's cost, barrier and Gauss-Newton Hessian against a hand
computation in numpy, at states where barriers are active (one below delta), with a non-zero
payload radius and control bounds that are not symmetric."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario

STATIC = "scenarios/paper_static_obstacles.yaml"
FREE = "scenarios/paper_no_obstacles.yaml"
R_PAY = 0.2
U_MIN = [-8e5, -6e5, -1e6, -1.5e6]  # |u_min| > u_max for the last control
U_MAX = [1e6, 1e6, 1.2e6, 1e6]
OVERRIDES = [f"crane.overrides.payload.radius={R_PAY}", f"bounds.u_min={U_MIN}",
             f"bounds.u_max={U_MAX}", "obstacles.ground=null"]
BOUNDED = {"d4": 3, "d6": 5, "d8": 7, "phi1": 8, "phi2": 9}


def barrier(g: float, omega: float, delta: float) -> float:
    """The relaxed log barrier (paper eqs. 16-17), written out."""
    if g >= delta:
        return -omega * math.log(g)
    return omega / 2 * (((g - 2 * delta) / delta) ** 2 - 1) - omega * math.log(delta)


def hand_rows(sc, model, x: np.ndarray, v: np.ndarray) -> tuple[list[float], list[float]]:
    """(bound rows, obstacle rows) of g(x, v) >= 0, normalized as docs/problem.md states."""
    b = sc.bounds
    phi = math.radians(b.phi_max_deg)
    lims = {"d4": b.d4, "d6": b.d6, "d8": b.d8, "phi1": (-phi, phi), "phi2": (-phi, phi)}
    rows = []
    for name, i in BOUNDED.items():
        lo, hi = lims[name]
        rows += [(x[i] - lo) / (hi - lo), (hi - x[i]) / (hi - lo)]
    scale = np.maximum(np.abs(b.u_min), np.abs(b.u_max))
    u = v * scale
    for j in range(4):
        lo, hi = b.u_min[j], b.u_max[j]
        rows += [(u[j] - lo) / (hi - lo), (hi - u[j]) / (hi - lo)]
    obs = []
    if sc.obstacles.avoid:
        # the payload ball at the node and at mid-step (q + dt/2 q'), kept d_safe + plan_margin
        dt = sc.task.dt
        pts = [model.payload_position(x[:10]),
               model.payload_position(x[:10] + 0.5 * dt * x[10:])]
        r_pay = sc.crane_params.payload.radius
        d = sc.obstacles.d_safe + sc.obstacles.plan_margin
        for s in sc.obstacles.spheres:
            for p in pts:
                y = (np.linalg.norm(p - np.array(s.center)) - s.radius - r_pay - d) \
                    / sc.barrier.clearance_scale
                obs.append(float(y))
    return rows, obs


def _state(prob, phi1_deg: float) -> np.ndarray:
    x = prob.x0.copy()
    x[8] = math.radians(phi1_deg)
    x[10:] = np.linspace(-0.1, 0.1, 10)
    return x


@pytest.fixture(scope="module")
def static():
    return build_problem(load_scenario(STATIC, OVERRIDES))


def test_u_scale_is_the_larger_bound(static) -> None:
    np.testing.assert_array_equal(static.u_scale, [1e6, 1e6, 1.2e6, 1.5e6])


@pytest.mark.parametrize("phi1_deg", [3.0, 9.95])  # 9.95 deg: the upper sway row below delta
def test_stage_cost_and_barrier_by_hand(static, phi1_deg: float) -> None:
    prob, sc = static, static.scenario
    x = _state(prob, phi1_deg)
    v = np.array([0.3, -0.2, 0.1, -0.4])
    rows, obs = hand_rows(sc, prob.model, x, v)
    b = sc.barrier
    assert min(rows) > 0 and (phi1_deg < 9 or min(rows) < b.delta)
    sat = [y / math.sqrt(1 + y * y) for y in obs]
    hand_barrier = sum(barrier(g, b.omega, b.delta) for g in rows + sat)
    e = x - prob.xg
    hand_cost = (sc.weights.Q * e @ e + sc.weights.R * v @ v)
    l, l_nb = (float(o) for o in prob.symbolic["stage"](x, v, prob.w, 0.0))
    assert l_nb == pytest.approx(hand_cost, rel=1e-12)
    assert l - l_nb == pytest.approx(hand_barrier, rel=1e-10)
    # the unsaturated rows are the inequalities Ipopt gets, the obstacle rows last
    g = np.asarray(prob.symbolic["g"](x, v, prob.w, 0.0)).ravel()
    np.testing.assert_allclose(g, rows + obs, rtol=1e-12, atol=1e-12)


def test_terminal_cost_and_state_rows_by_hand(static) -> None:
    prob, sc = static, static.scenario
    x = _state(prob, 9.95)
    rows, _ = hand_rows(sc, prob.model, x, np.zeros(4))
    rows = rows[:10]  # the state rows only
    b = sc.barrier
    e = x - prob.xg
    lf, lf_nb = (float(o) for o in prob.symbolic["terminal"](x, prob.w, 0.0))
    assert lf_nb == pytest.approx(sc.weights.Qf * e @ e, rel=1e-12)
    assert lf - lf_nb == pytest.approx(sum(barrier(g, b.omega, b.delta) for g in rows),
                                       rel=1e-10)
    np.testing.assert_allclose(np.asarray(prob.symbolic["g_state"](x, prob.w, 0.0)).ravel(), rows,
                               rtol=1e-12)


def test_gauss_newton_hessian_of_a_sway_bound_by_hand() -> None:
    """Without obstacle rows only the two sway rows of phi1 depend on phi1: the Hessian entry is
    2 Q + b''(g_lo) / span^2 + b''(g_hi) / span^2, with b'' = omega / g^2 above delta and
    omega / delta^2 below."""
    prob = build_problem(load_scenario(FREE, ["obstacles.ground=null"]))
    sc = prob.scenario
    assert not sc.obstacles.avoid and not any(o.planned for o in prob.obstacles)
    b = sc.barrier
    phi = math.radians(sc.bounds.phi_max_deg)
    for phi1_deg in (2.0, 9.95):
        x = _state(prob, phi1_deg)
        span = 2 * phi
        g_lo, g_hi = (x[8] + phi) / span, (phi - x[8]) / span

        def curv(g: float) -> float:
            return b.omega / g**2 if g >= b.delta else b.omega / b.delta**2

        out = prob.compiled["stage_derivs"](x, np.zeros(4), prob.w, 0.0)
        lxx = np.asarray(out[3])
        hand = 2 * sc.weights.Q + (curv(g_lo) + curv(g_hi)) / span**2
        assert lxx[8, 8] == pytest.approx(hand, rel=1e-10)
