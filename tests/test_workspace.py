"""The workspace benchmark's task generator (kbplan/workspace.py): seeded, valid, across the
workspace. The benchmark itself (``make workspace``) plans them; it is not part of the tests."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from kbplan.ocp.scenario import crane_model, scenario_from_data, task_states
from kbplan.workspace import (
    TaskSpace,
    generate_tasks,
    horizon_ratio,
    move_time_s,
    ratio_class,
    summarize,
    task_slew_deg,
    write_tasks,
)

SPACE = TaskSpace()


@pytest.fixture(scope="module")
def tasks() -> list[dict]:
    return generate_tasks(seed=7, count=8)


def test_same_seed_same_tasks(tasks) -> None:
    assert generate_tasks(seed=7, count=8) == tasks
    assert generate_tasks(seed=7, count=4) == tasks[:4]
    assert generate_tasks(seed=8, count=4) != tasks[:4]


def test_tasks_are_minimal_valid_scenarios_across_the_workspace(tasks, tmp_path) -> None:
    for t, p in zip(tasks, write_tasks(tasks, tmp_path), strict=True):
        assert set(t) == {"name", "crane", "task", "obstacles"}
        assert set(t["task"]) == {"start", "goal", "horizon"}
        sc = scenario_from_data(t, t["name"])  # valid: reachable, clear, within the bounds
        assert sc.profile == "executable" and len(sc.verify) == 5
        mass = sc.crane_params.payload.mass
        assert SPACE.mass_kg[0] <= mass <= SPACE.mass_kg[1]
        for which in ("start", "goal"):
            x, y, z = t["task"][which]["payload"]
            assert SPACE.radius_m[0] - 1e-3 <= math.hypot(x, y) <= SPACE.radius_m[1] + 1e-3
            assert SPACE.height_m[0] - 1e-3 <= z <= SPACE.height_m[1] + 1e-3
        n = sum(len(v) for v in t["obstacles"].values())
        assert SPACE.obstacles[0] <= n <= SPACE.obstacles[1]
        # the slew planned is the one drawn: 30 .. 178 deg, the short way
        x0, xg = task_states(crane_model(sc), sc)
        slew = math.degrees(xg[0] - x0[0])
        assert slew == pytest.approx(task_slew_deg(t), abs=1.0)
        assert 29.0 <= abs(slew) <= 179.0
        assert p.read_text().startswith(f"name: {t['name']}")


def test_both_ways_and_every_shape() -> None:
    ts = generate_tasks(seed=2026, count=24)
    slews = np.array([task_slew_deg(t) for t in ts])
    assert (slews > 0).sum() >= 6 and (slews < 0).sum() >= 6
    assert (np.abs(slews) > 150).sum() >= 2 and (np.abs(slews) < 60).sum() >= 2
    shapes = Counter(k for t in ts for k, v in t["obstacles"].items() for _ in v)
    assert all(shapes[k] >= 4 for k in ("spheres", "boxes", "cylinders")), shapes
    counts = Counter(sum(len(v) for v in t["obstacles"].values()) for t in ts)
    assert all(counts[n] >= 2 for n in range(4)), counts


def test_summary_counts_and_reasons(tmp_path) -> None:
    rows = [{"exit_class": "solved", "status": "converged", "feasible": "True",
             "backend_time_s": "0.5", "execute_time_s": "1.0", "exec_mass1.1_feasible": "True",
             "case_cpu_s": "2.0"},
            {"exit_class": "unsolved", "status": "converged", "feasible": "True",
             "backend_time_s": "1.0", "execute_time_s": "2.0",
             "exec_mass1.1_feasible": "False"},
            {"exit_class": "invalid", "error": "bad"}]
    s = summarize(rows, tmp_path)
    assert (s.total, s.planned, s.kept, s.invalid) == (3, 2, 1, 1)
    assert s.times == [1.5, 3.0] and s.cases_failing == Counter({"mass1.1": 1})
    text = "\n".join(s.lines())
    assert "1 of 3 (33 %)" in text and "2.25 / 3.00" in text and s.cpu == [2.0]
    assert "solve + verify <= 2 s (target)     1 of 2" in text  # 1.5 s in, 3.0 s not
    assert s.mpc == [0, 0] and "MPC" not in text
    rows[0].update(metric_mpc_fallback="1.0", metric_mpc_fallback_kept="1.0")
    rows[1].update(metric_mpc_fallback="1.0", metric_mpc_fallback_kept="0.0")
    s = summarize(rows, tmp_path)
    assert s.mpc == [2, 1] and "executed with MPC (fallback)       2, of which kept 1" in \
        "\n".join(s.lines())


def test_horizon_factor_sizes_each_horizon_from_the_move_time() -> None:
    """With a horizon factor the tasks are the same moves, each horizon F x its sway-limited
    move time up to 0.5 s (at least 5 s); the ratio classes count them."""
    plain = generate_tasks(7, 6)
    sized = generate_tasks(7, 6, TaskSpace(horizon_factor=1.5))
    for a, b in zip(plain, sized, strict=True):
        assert a["task"]["start"] == b["task"]["start"] and a["task"]["goal"] == b["task"]["goal"]
        assert a["task"]["horizon"] == 5.0
        need = 1.5 * move_time_s(b["task"]["start"]["payload"], b["task"]["goal"]["payload"])
        h = b["task"]["horizon"]
        assert h >= 5.0 and h >= need - 1e-9 and (h == 5.0 or h - need < 0.5)
        assert horizon_ratio(b) >= 1.5 - 1e-9 or h == 5.0
    assert ratio_class(0.99) == "< 1" and ratio_class(1.0) == "1 - 1.25"
    assert ratio_class(1.3) == "1.25 - 1.5" and ratio_class(math.inf) == ">= 1.5"
    rows = [{"exit_class": "solved", "horizon_ratio": "1.6"},
            {"exit_class": "unsolved", "horizon_ratio": "0.9"},
            {"exit_class": "solved", "horizon_ratio": "0.95"}]
    s = summarize(rows, Path("."))
    assert s.by_ratio == {"< 1": [1, 2], ">= 1.5": [1, 1]}
    assert "< 1 1 of 2, >= 1.5 1 of 1" in "\n".join(s.lines())

