"""Every rule of the scenario's meaning (beyond types and ranges), each with a change that breaks
only that rule (exactly the problems of that rule are reported) and, where the rule has an
edge, a change just on the allowed side that passes.

The base is the paper's obstacle scenario. Through the loader only, no solve.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from kbplan.errors import ScenarioError
from kbplan.ocp.scenario import scenario_from_data

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "scenarios" / "paper_static_obstacles.yaml").read_text())
START = BASE["task"]["start"]["payload"]


def problems(change: Callable[[dict], None]) -> list[str]:
    data = copy.deepcopy(BASE)
    change(data)
    try:
        scenario_from_data(data, "case.yaml", ROOT / "scenarios")
    except ScenarioError as err:
        return list(err.problems)
    return []


def setp(path: str, value: object) -> Callable[[dict], None]:
    def f(d: dict) -> None:
        *head, last = path.split(".")
        for p in head:
            d = d.setdefault(p, {}) if not p.isdigit() else d[int(p)]
        d[int(last) if last.isdigit() else last] = value
    return f


def both(*fs: Callable[[dict], None]) -> Callable[[dict], None]:
    def f(d: dict) -> None:
        for g in fs:
            g(d)
    return f


def sphere_near_start(gap: float) -> Callable[[dict], None]:
    """A sphere of radius 0.5 whose surface is ``gap`` m above the start payload position."""
    c = [START[0], START[1], START[2] + 0.5 + gap]
    return lambda d: d["obstacles"]["spheres"].append({"name": "near", "center": c,
                                                       "radius": 0.5})


#: rule id -> (a change that breaks only it, words every reported problem holds, count,
#:             a change at the edge that must pass, or None)
RULES = {
    # 5 / 0.0999 = 50.05 steps: a small remainder is as wrong as a large one
    "horizon_multiple": (setp("task.dt", 0.0999), ["task.horizon", "multiple"], 1,
                         both(setp("task.dt", 0.3), setp("task.horizon", 4.8))),
    "too_many_steps": (setp("task.dt", 0.0009), ["task.horizon", "5000"], 1,
                       setp("task.dt", 0.001)),
    "two_steps": (setp("task.horizon", 0.1), ["task.horizon", "at least 2"], 1,
                  setp("task.horizon", 0.2)),
    "stroke_order": (setp("bounds.d6", [1.0, 1.0]), ["bounds.d6", "below"], 1, None),
    "control_order": (both(setp("bounds.u_min", [-1e6, 0.0, -1e6, -1e6]),
                           setp("bounds.u_max", [1e6, 0.0, 1e6, 1e6])),
                      ["bounds.u_min[1]", "below"], 1, None),
    "control_contains_zero": (setp("bounds.u_max", [1e6, -1.0, 1e6, 1e6]),
                              ["bounds.u_min/u_max[1]", "contain 0"], 1,
                              setp("bounds.u_max", [1e6, 0.0, 1e6, 1e6])),
    "control_contains_zero_low": (setp("bounds.u_min", [-1e6, 1.0, -1e6, -1e6]),
                                  ["bounds.u_min/u_max[1]", "contain 0"], 1, None),
    "weight_length": (setp("weights.Q", [1.0] * 19), ["weights.Q", "20 entries"], 1,
                      setp("weights.Q", [1.0] * 20)),
    "omega_min": (setp("barrier.omega_min", 0.2), ["barrier.omega_min", "barrier.omega"], 1,
                  setp("barrier.omega_min", 0.1)),
    "reg_order": (both(setp("solver.ddp.reg_min", 1.0), setp("solver.ddp.reg_max", 0.5)),
                  ["solver.ddp.reg_min", "reg_max"], 1,
                  both(setp("solver.ddp.reg_min", 0.5), setp("solver.ddp.reg_max", 0.5))),
    "start_reachable": (setp("task.start.payload", [40.0, 0.0, 3.0]),
                        ["task.start.payload", "unreachable"], 1, None),
    "holding_force": (both(setp("bounds.u_min", [-1e6, -1e6, -1e6, -1e3]),
                           setp("bounds.u_max", [1e6, 1e6, 1e6, 1e3])),
                      ["holding the payload at rest", "bounds.u_min/u_max[3]"], 2, None),
    "start_clear_of_obstacles": (sphere_near_start(0.09), ["task.start", "d_safe"], 1,
                                 sphere_near_start(0.11)),
    "start_clear_with_payload_radius": (
        both(sphere_near_start(0.2), setp("crane.overrides.payload.radius", 0.15)),
        ["task.start", "obstacles.spheres[3]"], 1,
        both(sphere_near_start(0.26), setp("crane.overrides.payload.radius", 0.15))),
    "barrel_com": (setp("crane.overrides.inner_cylinder.barrel_com", 50.0),
                   ["crane.inner_cylinder.barrel_com", "closed"], 1, None),
    "pivot_height": (setp("crane.overrides.column.pivot", [0.5, 0.0]),
                     ["crane.column.pivot", "above the base"], 1, None),
    # a planning sway bound of zero width (or inverted): the rows divided by zero
    "sway_margin_below_bound": (setp("margins.sway_deg", 10.0),
                                ["margins.sway_deg", "bounds.phi_max_deg"], 1,
                                setp("margins.sway_deg", 9.5)),
    "sway_margin_beyond_bound": (setp("margins.sway_deg", 12.0),
                                 ["margins.sway_deg", "12.0", "10.0"], 1, None),
    # verify cases: found by the loader, not after the solve (a traceback there before)
    "verify_dt_divides": (setp("verify", [{"dt": 0.003}]), ["verify[0].dt", "0.003", "divide"],
                          1, setp("verify", [{"dt": 0.002}])),
    "verify_delay_multiple": (setp("verify", [{"delay_s": 0.0015}]),
                              ["verify[0].delay_s", "0.0015", "multiple"], 1,
                              setp("verify", [{"delay_s": 0.002}])),
    "verify_delay_multiple_of_own_dt": (setp("verify", [{"delay_s": 0.005, "dt": 0.002}]),
                                        ["verify[0].delay_s", "0.002"], 1,
                                        setp("verify", [{"delay_s": 0.006, "dt": 0.002}])),
    "verify_names_unique": (setp("verify", [{"name": "a"}, {"name": "b"}, {"name": "a"}]),
                            ["verify[2].name", "'a'", "verify[0]"], 1,
                            setp("verify", [{"name": "a"}, {"name": "b"}, {}])),
}


def test_the_base_scenario_is_valid() -> None:
    assert problems(lambda d: None) == []


@pytest.mark.parametrize("rule", list(RULES))
def test_a_change_breaking_one_rule_reports_only_it(rule: str) -> None:
    change, words, count, _ = RULES[rule]
    found = problems(change)
    assert len(found) == count, found
    for p in found:
        assert all(w in p for w in words), (words, p)


@pytest.mark.parametrize("rule", [r for r, v in RULES.items() if v[3] is not None])
def test_the_allowed_side_of_each_edge_passes(rule: str) -> None:
    assert problems(RULES[rule][3]) == []


# -- ranges of the DDP options (defined once, in the schema) ----------------------------------
@pytest.mark.parametrize(("field", "bad", "good"), [
    ("short_step", 0.0, 1.0), ("short_step", 1.5, 0.01), ("reg_step", 0.0, 1e-6),
    ("armijo", 1.0, 0.0), ("armijo", -0.1, 0.999), ("max_iter", 0, 1), ("tol", 0.0, 1e-12),
])
def test_ddp_option_ranges(field: str, bad: float, good: float) -> None:
    found = problems(setp(f"solver.ddp.{field}", bad))
    assert len(found) == 1 and f"solver.ddp.{field}" in found[0], found
    assert problems(setp(f"solver.ddp.{field}", good)) == []
