"""The sway-limited minimum move time (kbplan/ocp/travel.py) against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbplan.crane import symbolic as sym
from kbplan.ocp.scenario import crane_model, scenario_from_data
from kbplan.ocp.travel import max_tilt_tan, problem_travel_bound, travel_bound


@pytest.fixture(scope="module")
def model():
    sc = scenario_from_data({
        "name": "travel", "crane": {"preset": "default"},
        "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
                 "goal": {"payload": [-4.7321, 8.1962, 3.0]}, "horizon": 5.0}}, "travel")
    return sc, crane_model(sc)


@pytest.mark.parametrize("phi_deg", [5.0, 10.0, 20.0])
def test_max_tilt_is_the_model_cables_largest_tilt(model, phi_deg):
    """The cable's tilt from the vertical, taken from the model's tip and payload points over
    a grid of both sway angles within phi, is largest at tan = max_tilt_tan(phi)."""
    _, m = model
    q = np.zeros(sym.NQ)
    q[[1, 2, 3]] = [math.radians(30), math.radians(-30), 3.0]
    i1, i2 = sym.Q_NAMES.index("phi1"), sym.Q_NAMES.index("phi2")
    best = 0.0
    for a in np.linspace(-phi_deg, phi_deg, 9):
        for b in np.linspace(-phi_deg, phi_deg, 9):
            q[i1], q[i2] = math.radians(a), math.radians(b)
            c = m.payload_position(q) - m.tip_position(q)
            best = max(best, math.hypot(c[0], c[1]) / -c[2])
    assert best == pytest.approx(max_tilt_tan(phi_deg), rel=1e-9)
    assert best > math.tan(math.radians(phi_deg))  # the diagonal tilts more than one angle


def test_bang_bang_at_the_bound_covers_the_distance():
    """Accelerating at the bound for half the time and braking for the other half covers
    exactly the distance, and ends at rest (integrated numerically)."""
    tb = travel_bound([8.0, 0.0, 2.0], [0.0, 8.0, 5.0], 10.0)
    assert tb.distance_m == pytest.approx(8.0 * math.sqrt(2))  # horizontal only
    n = 200000
    dt = tb.time_s / n
    t = (np.arange(n) + 0.5) * dt
    a = np.where(t < tb.time_s / 2, tb.accel_ms2, -tb.accel_ms2)
    v = np.cumsum(a) * dt
    assert abs(v[-1]) < 1e-9 * tb.accel_ms2 * tb.time_s
    assert np.sum(v) * dt == pytest.approx(tb.distance_m, rel=1e-4)
    assert tb.ratio(2 * tb.time_s) == pytest.approx(2.0)
    assert travel_bound([1, 2, 3], [1, 2, 7], 10.0).time_s == 0.0  # a pure lift


def test_problem_bound_uses_the_tasks_payload_positions(model):
    """The bound of a built problem is that of the scenario's start and goal payload."""
    from kbplan.ocp.problem import build_problem

    sc, _ = model
    tb = problem_travel_bound(build_problem(sc))
    ref = travel_bound([4.7321, 8.1962, 3.0], [-4.7321, 8.1962, 3.0], sc.bounds.phi_max_deg,
                       sc.crane_params.gravity)
    assert tb.distance_m == pytest.approx(2 * 4.7321, abs=1e-4)
    assert tb.time_s == pytest.approx(ref.time_s, rel=1e-5)
    assert "at least" in tb.words(5.0) and f"{tb.time_s:.1f} s" in tb.words(5.0)
