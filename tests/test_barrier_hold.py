"""``barrier.hold``: a converged plan with a row in the relaxed region (below delta, where
the relaxed barrier lets a plan ride past a bound) is solved on with delta shrunk alone until
every row is at least delta; such a plan keeps every planning bound strictly."""

from __future__ import annotations

import pytest

from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers.ddp import solve as run_ddp

#: violations of a bound (not of the goal): what barrier.hold must leave none of
BOUND_WORDS = ("sway ", "d4 ", "d6 ", "d8 ", "slew_torque", "extension_force",
               "inner_cylinder_force", "outer_cylinder_force")


def _plan(hold: bool):
    # 2.5 s for the paper's 9.5 m move: half the sway-limited move time (kbplan/ocp/travel.py),
    # so the plan presses against the sway and force bounds
    sc = load_scenario("paper_no_obstacles", [
        "task.horizon=2.5", "barrier.schedule=shrink", f"barrier.hold={str(hold).lower()}",
        "barrier.hold_stages=20"])
    return run_ddp(build_problem(sc))


@pytest.fixture(scope="module")
def plans():
    return _plan(False), _plan(True)


def test_the_relaxed_barrier_rides_past_a_bound(plans) -> None:
    """The premise: without hold the plan presses past a bound (a sway or force row)."""
    free, _ = plans
    assert any(v.startswith(BOUND_WORDS) for v in free.violations), free.violations


def test_hold_keeps_every_bound(plans) -> None:
    _, held = plans
    assert held.status == "converged" and "hold stage(s)" in held.message
    assert not [v for v in held.violations if v.startswith(BOUND_WORDS)], held.violations
    assert held.metrics["max_sway_deg"] <= 10.0
    # what keeping them costs is reported, not hidden: only the goal and the final sway
    assert all(v.startswith(("goal missed", "final sway")) for v in held.violations)
