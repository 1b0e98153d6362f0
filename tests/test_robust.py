"""The plan -> verify -> tighten -> replan loop (kbplan.sim.robust) on a small problem.

The "planner" here is a callable that returns a hold-still plan made on the problem it is
given (``make_run``, every figure derived as for a solver's plan): the loop's bookkeeping,
what it widens, how far, how often and which plan it keeps, is checked without a solve.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from kbplan.ocp.evaluate import make_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import scenario_from_data
from kbplan.sim.robust import CAPS, STEPS, causes, plan_robust

#: the loop's bookkeeping does not depend on compiled code, and this problem's structure
#: (reduced coordinates, RK4, first-order hold) is no other fast test's: uncompiled, the
#: file takes seconds, where gcc took 80 s on an empty cache
pytestmark = pytest.mark.usefixtures("uncompiled")


def problem(verify: list[dict], robust: dict | None = None, slew: float = 0.0,
            horizon: float = 3.0):
    """The hold-still task, its goal slewed by ``slew`` rad from the start; the first plan
    with the scenario's margins (``robust.start: given``) unless ``robust`` says otherwise."""
    r, a = math.hypot(4.7321, 8.1962), math.atan2(8.1962, 4.7321) + slew
    data = {"name": "robust_test",
            "crane": {"preset": "default", "overrides": {"payload": {"mass": 6000.0}}},
            "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
                     "goal": {"payload": [r * math.cos(a), r * math.sin(a), 3.0]},
                     "horizon": horizon, "dt": 0.1,
                     "integrator": "rk4", "hold": "foh", "coordinates": "reduced"},
            "bounds": {"u_rate_max": "valve"},
            "margins": {"force_fraction": 0.1, "rate_fraction": 0.25},
            "verify": verify}
    data["robust"] = {"start": "given", **(robust or {})}
    return build_problem(scenario_from_data(data, "<test>"))


def holding():
    """A planner that holds the crane still at the goal state, on any problem (executed
    from the start, the tracker takes the crane there); it records the margins of every
    problem it is asked to plan."""
    seen = []

    def solve(p):
        seen.append(p.scenario.margins.model_dump())
        X = np.tile(p.xg, (p.N + 1, 1))
        run = make_run(p, "ddp", "hold", X, np.tile(p.u_hold, (p.N + 1, 1)),
                       status="converged", message="", iterations=0, solve_time_s=0.0,
                       setup_time_s=0.0, history={})
        run.name = "ddp"
        return run

    return solve, seen


def test_a_plan_that_keeps_its_cases_is_planned_once() -> None:
    pb = problem([{"name": "mass1.1", "feedback": "track", "mass_scale": 1.1}])
    solve, seen = holding()
    run, planned, sims, rounds = plan_robust(pb, solve, 3)
    assert len(seen) == 1 and len(rounds) == 1 and rounds[0].failed == []
    assert all(s.feasible for s in sims) and planned is pb
    assert "every verify case kept" in rounds[0].describe(0)


def test_a_failing_case_widens_its_margins_a_bounded_number_of_times() -> None:
    """A plan 0.02 rad (19 cm) round from the start, a case that allows 1 mm at the end:
    executed, it misses in every round, so the force and rate headroom grow a step per
    round, never past their caps, and the loop ends after `rounds` replans with every round
    reported."""
    pb = problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                 slew=0.02)
    solve, seen = holding()
    run, planned, sims, rounds = plan_robust(pb, solve, 3)
    assert len(seen) == 4 and len(rounds) == 4  # the first plan and three replans
    for key, start in (("force_fraction", 0.1), ("rate_fraction", 0.25)):
        assert [m[key] for m in seen] == pytest.approx(
            [min(CAPS[key], start + i * STEPS[key]) for i in range(4)])
    assert all(r.failed == ["nominal"] for r in rounds)
    assert "force_fraction" in rounds[0].widened and "failed nominal" in rounds[0].describe(0)
    assert not sims[0].feasible  # judged against the scenario's own bounds and goal
    assert pb.scenario.margins.force_fraction == 0.1  # the user's scenario is not changed
    solve, seen = holding()
    plan_robust(pb, solve, 0)
    assert len(seen) == 1  # rounds: 0 plans once


def test_a_task_faster_than_the_sway_allows_is_not_replanned() -> None:
    """A 2.5 rad slew at 9.5 m in 3 s: the payload moves 17.9 m, which the 10 deg sway bound
    lets it do in no less than 5.4 s (kbplan/ocp/travel.py): the failing plan is not replanned
    with wider margins, and the round says why."""
    from kbplan.ocp.travel import problem_travel_bound

    pb = problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                 slew=2.5)
    tb = problem_travel_bound(pb)
    assert tb.ratio(3.0) < 1.0
    solve, seen = holding()
    run, planned, sims, rounds = plan_robust(pb, solve, 3)
    assert len(seen) == 1 and len(rounds) == 1 and rounds[0].failed == ["nominal"]
    assert f"under the {tb.time_s:.1f} s" in rounds[0].stop
    assert "not replanned" in rounds[0].describe(0)


def test_causes_name_the_margins_of_what_failed() -> None:
    class S:
        def __init__(self, v: list[str], sat: float = 0.0) -> None:
            self.violations, self.metrics, self.feasible = v, {"saturated_fraction": sat}, not v

    assert causes([S(["sway 11.2 deg exceeds 10.0 deg"])]) == {"sway_deg"}
    assert causes([S(["obstacle o: cable clearance 0.06 m < d_safe 0.1 m"])]) == {"clearance_m"}
    assert causes([S(["outer_cylinder_force rate 2.3e+06 exceeds u_rate_max 2e+06"])]) == \
        {"rate_fraction", "force_fraction"}
    assert causes([S(["stopped: stroke d6 left [0, 2] m at t = 1.2 s"])]) == \
        {"rate_fraction", "force_fraction", "stroke_m"}
    assert causes([S(["goal missed: terminal payload error 0.03 m > 0.02 m"])]) == \
        {"force_fraction", "rate_fraction"}
    assert causes([S(["d6 leaves [0.0, 2.0] m: range 1.295 .. 2.002"])]) == {"stroke_m"}
    assert causes([S([])]) == set()


def test_the_scenario_names_the_method() -> None:
    pb = problem([], {"method": "tighten", "rounds": 2})
    assert pb.scenario.robust.method == "tighten" and pb.scenario.robust.rounds == 2
    from kbplan.errors import KbplanError

    with pytest.raises(KbplanError, match="robust"):
        problem([], {"method": "multi"})


def test_the_stroke_margin_is_planned_inside_the_range_and_judged_on_it() -> None:
    """``margins.stroke_m`` moves the planner's stroke bounds inside by that much (numbers
    of w: the same code) while the judge keeps the range itself."""
    from kbplan.ocp.constraints import StateBound
    from kbplan.ocp.constraints.base import Trajectory

    base = problem([]).scenario.model_dump(mode="json")

    def with_stroke(m: float):
        data = copy.deepcopy(base)
        data["margins"]["stroke_m"] = m
        return build_problem(scenario_from_data(data, "<test>"))

    plain, tight = with_stroke(0.0), with_stroke(0.02)
    assert tight.code_key == plain.code_key
    d6 = next(c for c in tight.constraints if isinstance(c, StateBound) and c.name == "d6")
    assert d6.params() == pytest.approx([0.02, 1.98])
    X = np.zeros((2, 20))
    X[:, 5] = [1.99, 2.0]  # inside the range, outside the planned one
    assert d6.violations(Trajectory(np.arange(2.0), X, np.zeros((2, 4)),
                                    np.zeros((2, 0, 3)), ()), 1e-6) == []
    assert not np.array_equal(tight.w, plain.w)


def test_headroom_sizes_the_margins_from_what_the_feedback_used() -> None:
    """An open-loop replay adds nothing to the plan; the tracker taking the crane 19 cm round
    adds forces and rates, and ``headroom`` replans once with margins of 1.25 x that use."""
    from kbplan.sim import SimSettings, simulate
    from kbplan.sim.robust import HEADROOM_FACTOR, feedback_need, plan_headroom

    pb = problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                 slew=0.02)
    solve, seen = holding()
    run = solve(pb)
    replay = simulate(run, pb, SimSettings(feedback="none"))
    assert feedback_need(run, pb, [replay]) == {"force_fraction": 0.0, "rate_fraction": 0.0}
    tracked = simulate(run, pb, SimSettings(feedback="track"))
    need = feedback_need(run, pb, [tracked])
    assert 0.0 < need["force_fraction"] < 1.0 and 0.0 < need["rate_fraction"] <= 1.0 + 1e-9
    seen.clear()
    _, _, _, rounds = plan_headroom(pb, solve)
    assert len(seen) == 2 and len(rounds) == 2  # planned, then replanned once
    for k, start in (("force_fraction", 0.1), ("rate_fraction", 0.25)):
        want = min(CAPS[k], max(start, HEADROOM_FACTOR * need[k]))
        assert seen[1][k] == pytest.approx(want)


def test_solve_sweep_and_api_plan_through_the_robust_loop(monkeypatch) -> None:
    """planner.plan_run is the one place the robust: block is applied: with a method and
    verify cases it runs the loop on the backend's plans (every backend call is a round's
    plan), and the sweep's case runs through it too."""
    import kbplan.planner as planner
    import kbplan.sweep.case as case

    calls: list[str] = []
    hold, _ = holding()

    def backend(p, name, progress=None):  # noqa: ANN001, ANN202
        calls.append(name)
        return hold(p)

    monkeypatch.setattr(planner, "run_backend", backend)
    pb = problem([{"name": "nominal", "feedback": "track"}], {"method": "tighten", "rounds": 2})
    out = planner.plan_run(pb, "ddp")
    assert calls and set(calls) == {"ddp"} and len(out.rounds) == len(calls)
    assert out.executed is not None and [s.name for s in out.executed[out.run.name]] == ["nominal"]
    assert out.run.metrics["robust_rounds"] == len(calls) - 1
    calls.clear()
    once = planner.plan_run(problem([{"name": "nominal", "feedback": "track"}],
                                    {"method": "fixed"}), "ddp")
    assert calls == ["ddp"] and once.executed is None and once.rounds == []

    seen: list[str] = []
    real = planner.plan_run

    def spy(p, name, progress=None):  # noqa: ANN001, ANN202
        seen.append(p.scenario.robust.method)
        return real(p, name, progress)

    monkeypatch.setattr(planner, "plan_run", spy)
    row = case.run_case(pb.scenario.to_yaml(), "ddp").row
    assert seen == ["tighten"] and "error" not in row, row


def test_plan_verified_executes_each_verify_case_once(monkeypatch) -> None:
    """The verify cases the robust loop executed on the kept plan are the ones judged:
    plan_verified does not execute them a second time (the plan is unnamed until the
    Result names it), and the cases it reports are those simulations."""
    import kbplan.planner as planner
    import kbplan.sim.execute as ex

    hold, _ = holding()

    def backend(p, name, progress=None):  # noqa: ANN001, ANN202
        run = hold(p)
        run.name = ""  # as a backend returns it
        return run

    monkeypatch.setattr(planner, "run_backend", backend)
    runs: list[str] = []
    real = ex.simulate

    def counted(run, pb, settings, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        runs.append(settings.name)
        return real(run, pb, settings, *a, **k)

    monkeypatch.setattr(ex, "simulate", counted)
    pb = problem([{"name": "nominal", "feedback": "track"},
                  {"name": "mass1.1", "feedback": "track", "mass_scale": 1.1}],
                 {"method": "tighten", "rounds": 0})
    v = planner.plan_verified(pb, "ddp")
    assert len(runs) == 2, runs  # one round of two cases, none executed again
    assert [s.name for s in v.sims[v.result.runs[0].name]] == ["nominal", "mass1.1"]
    assert v.cases == 2
    name = v.result.runs[0].name
    assert name and all(s.run_name == name for s in v.sims[name])
    from kbplan.sweep.case import case_bytes

    assert case_bytes(v.result, v.sims)  # the result file stores the cases under their run


def test_a_widened_plan_that_breaks_its_own_constraints_ends_the_loop() -> None:
    """Round 0 keeps its own constraints and fails a case; the widened round 1 rides a
    stroke past its range (a violation the margins could mend): wider margins only make
    the task harder, so the loop stops there, keeps round 0's plan with its executed cases,
    and says why; round 1 is not executed."""
    from kbplan.ocp.evaluate import Run

    pb = problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                 slew=0.02)
    hold, seen = holding()
    plans: list[Run] = []

    def solve(p):  # noqa: ANN001, ANN202
        run = hold(p)
        if plans:
            run.violations.append("d6 leaves [0.0, 2.0] m: range 0.9 .. 2.003")
        plans.append(run)
        return run

    run, planned, sims, rounds = plan_robust(pb, solve, 3)
    assert len(seen) == 2 and len(rounds) == 2
    assert run is plans[0] and planned is pb and [s.name for s in sims] == ["nominal"]
    assert rounds[0].failed == ["nominal"] and rounds[0].widened
    assert not rounds[1].plan_ok and rounds[1].failed == []
    assert "kept the plan of round 0" in rounds[1].describe(1)


def test_mpc_executes_the_verify_cases_with_their_uncertainty() -> None:
    """run_verify_mpc runs each verify case with the closed loop of kbplan mpc: the case's
    payload mass on the plant, its name and goal tolerance, the settings it ran with in the
    file; a plan that holds the crane where it is stays feasible under it."""
    from kbplan.sim.verify import run_verify_mpc

    pb = problem([{"name": "heavy", "feedback": "track", "mass_scale": 1.1,
                   "goal_tolerance": 0.01}])
    hold, _ = holding()
    run = hold(pb)
    (sim,) = run_verify_mpc(run, pb)
    assert sim.name == "heavy" and sim.gains_source == "mpc" and sim.run_name == "ddp"
    assert sim.settings.feedback == "mpc" and sim.settings.mass_scale == 1.1
    assert sim.metrics["mass_true_kg"] == pytest.approx(1.1 * 6000.0)
    assert sim.t[-1] == pytest.approx(pb.scenario.task.horizon)
    assert sim.feasible, sim.violations
    assert sim.metrics["terminal_error_m"] < 0.01
    # timed by a clock that stands still: no cycle overruns on any machine, under any load
    assert sim.metrics["overruns"] == 0.0 and sim.metrics["solve_time_max_s"] == 0.0


def test_mpc_fallback_runs_the_trackers_failures_first_and_stops_at_a_failure(
        monkeypatch) -> None:
    """run_verify_mpc with ``first`` and ``stop_at_failure``: the named cases run first, no
    case runs after the first that fails, and the simulations come back in the cases'
    order; without them every case runs in order."""
    from types import SimpleNamespace

    import kbplan.sim.mpc as mpc
    from kbplan.sim.verify import run_verify_mpc

    pb = problem([{"name": n, "feedback": "track"} for n in ("a", "b", "c", "d")])
    ran: list[str] = []
    fails = {"c"}

    def fake_run_mpc(problem, offline, settings, clock):  # noqa: ANN001, ANN202
        ran.append(settings.name)
        return SimpleNamespace(sim=SimpleNamespace(name=settings.name,
                                                   feasible=settings.name not in fails))

    monkeypatch.setattr(mpc, "run_mpc", fake_run_mpc)
    sims = run_verify_mpc(None, pb, first=("d", "c"), stop_at_failure=True)
    assert ran == ["c"] and [s.name for s in sims] == ["c"]  # c, the first failure, of d, c
    ran.clear()
    sims = run_verify_mpc(None, pb, first=("d", "b"), stop_at_failure=True)
    assert ran == ["b", "d", "a", "c"]  # the named first (in the cases' order), then the rest
    assert [s.name for s in sims] == ["a", "b", "c", "d"]
    assert [s.settings.feedback for s in sims] == ["mpc"] * 4
    ran.clear()
    fails = set()
    assert [s.name for s in run_verify_mpc(None, pb)] == ["a", "b", "c", "d"] == ran


def _fallback_problem(fallback: str):
    """A plan 19 cm round from the goal: its tracker misses a 1 mm goal tolerance."""
    return problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                   {"method": "tighten", "rounds": 0, "fallback": fallback}, slew=0.02)


@pytest.mark.parametrize("mpc_holds", [True, False])
def test_the_mpc_fallback_stands_only_when_it_keeps_every_case(monkeypatch, mpc_holds) -> None:
    """robust.fallback: mpc executes a plan that keeps its own constraints and fails a
    tracker case again with MPC: when MPC keeps every case those are the plan's cases and
    the verdict says the crane must run so; when it fails, the tracker's cases stand and the
    message names MPC's failure. Without the fallback MPC is never run."""
    import kbplan.planner as planner
    import kbplan.sim.verify as sv
    from kbplan.verdict import verdict

    hold, _ = holding()

    def backend(p, name, progress=None):  # noqa: ANN001, ANN202
        run = hold(p)
        run.name = ""
        return run

    monkeypatch.setattr(planner, "run_backend", backend)
    asked: list[int] = []

    def fake_mpc(run, pb, **_):  # noqa: ANN001, ANN202, ANN003
        sims = sv.run_verify(run, pb)
        asked.append(len(sims))
        for s in sims:
            s.gains_source = "mpc"
            s.violations = [] if mpc_holds else ["sway 10.5 deg exceeds 10.0 deg"]
        return sims

    monkeypatch.setattr(sv, "run_verify_mpc", fake_mpc)
    pb = _fallback_problem("mpc")
    out = planner.plan_run(pb, "ddp")
    sims = out.executed[out.run.name]
    assert asked == [1] and out.run.metrics["mpc_fallback"] == 1.0
    assert out.run.metrics["mpc_fallback_kept"] == float(mpc_holds)
    v = verdict(pb, out.run, sims)
    if mpc_holds:
        assert [s.gains_source for s in sims] == ["mpc"] and v.ok and v.by_mpc
        assert "every case holds" in out.fallback and "kbplan mpc" in v.lines()[0]
    else:
        assert sims[0].gains_source != "mpc" and not v.ok
        assert "'nominal' fails too: sway 10.5 deg" in out.fallback
    asked.clear()
    none = planner.plan_run(_fallback_problem("none"), "ddp")
    assert asked == [] and none.fallback == "" and "mpc_fallback" not in none.run.metrics


@pytest.mark.parametrize("holds", [("plan",), ("soft",), ()])
def test_the_mpc_fallback_tries_the_plans_goal_then_the_soft_one(monkeypatch, holds) -> None:
    """A plan with the goal rows' multipliers is executed by MPC holding its goal as the plan
    does (``goal: plan``) and, when a case fails, by the terminal cost alone (``goal:
    soft``); the first controller that keeps every case stands, and the verdict names the
    command that runs it. A plan without them (the Ipopt's) is tried with the soft goal
    only (``test_the_mpc_fallback_stands_only_when_it_keeps_every_case``)."""
    import kbplan.planner as planner
    import kbplan.sim.verify as sv
    from kbplan.verdict import verdict

    hold, _ = holding()

    def backend(p, name, progress=None):  # noqa: ANN001, ANN202
        run = hold(p)
        run.name = ""
        run.goal_lam, run.goal_rho = np.zeros(11), 1e5
        return run

    monkeypatch.setattr(planner, "run_backend", backend)
    asked: list[str] = []

    def fake_mpc(run, pb, goal="plan", **_):  # noqa: ANN001, ANN202, ANN003
        sims = sv.run_verify(run, pb)
        asked.append(goal)
        for s in sims:
            s.gains_source = "mpc"
            s.violations = [] if goal in holds else [f"goal missed ({goal})"]
            if goal == "soft":
                s.metrics["mpc_soft_goal"] = 1.0
        return sims

    monkeypatch.setattr(sv, "run_verify_mpc", fake_mpc)
    pb = _fallback_problem("mpc")
    out = planner.plan_run(pb, "ddp")
    sims = out.executed[out.run.name]
    v = verdict(pb, out.run, sims)
    assert asked == (["plan"] if holds == ("plan",) else ["plan", "soft"])
    assert out.run.metrics["mpc_fallback_kept"] == float(bool(holds))
    if holds == ("plan",):
        assert v.ok and v.lines()[0].endswith("run the crane with kbplan mpc")
        assert "(kbplan mpc), every case holds" in out.fallback
        assert out.run.metrics["mpc_fallback_soft_goal"] == 0.0
    elif holds == ("soft",):
        assert v.ok and v.lines()[0].endswith("run the crane with kbplan mpc --goal soft")
        assert "(kbplan mpc --goal soft), every case holds" in out.fallback
        assert out.run.metrics["mpc_fallback_soft_goal"] == 1.0
    else:  # both failed: the tracker's cases stand, and both failures are named
        assert not v.ok and sims[0].gains_source != "mpc"
        assert "(kbplan mpc) 'nominal' fails too: goal missed (plan)" in out.fallback
        assert "(kbplan mpc --goal soft) 'nominal' fails too: goal missed (soft)" in out.fallback


def test_a_task_with_time_to_spare_starts_one_step_wider() -> None:
    """``robust.start: spare``: a 0.02 rad slew in 3 s (hundreds of times its sway-limited
    move time) is first planned with the force, rate, sway and stroke margins one step
    wider and the clearance as given; a 2.5 rad slew in 6 s (1.1 x its 5.4 s) with the
    scenario's margins."""
    from kbplan.ocp.travel import problem_travel_bound
    from kbplan.sim.robust import SPARE_MARGINS, SPARE_RATIO

    case = [{"name": "mass1.1", "feedback": "track", "mass_scale": 1.1}]
    pb = problem(case, robust={"start": "spare"}, slew=0.02)
    given = pb.scenario.margins.model_dump()
    solve, seen = holding()
    run, planned, sims, rounds = plan_robust(pb, solve, 3)
    assert len(seen) == 1 and rounds[0].failed == [] and all(s.feasible for s in sims)
    for key, value in given.items():
        want = min(CAPS[key], value + STEPS[key]) if key in SPARE_MARGINS else value
        assert seen[0][key] == pytest.approx(want), key
    assert planned is not pb and planned.scenario.margins.sway_deg > given["sway_deg"]
    assert "started one step wider" in rounds[0].describe(0)

    slow = problem(case, robust={"start": "spare"}, slew=2.5, horizon=6.0)
    assert 1.0 < problem_travel_bound(slow).ratio(6.0) < SPARE_RATIO
    solve, seen = holding()
    plan_robust(slow, solve, 0)
    assert seen == [slow.scenario.margins.model_dump()]


def test_a_spare_start_that_breaks_the_plan_is_planned_again_as_given() -> None:
    """The wider first plan breaks a bound no margin mends; the loop plans again with the
    scenario's margins in the same round, keeps that plan, and says so."""
    pb = problem([{"name": "mass1.1", "feedback": "track", "mass_scale": 1.1}],
                 robust={"start": "spare"}, slew=0.02)
    hold, seen = holding()

    def solve(p):  # noqa: ANN001, ANN202
        run = hold(p)
        if len(seen) == 1:
            run.violations.append("the outer cylinder's force leaves its bounds")
        return run

    run, planned, sims, rounds = plan_robust(pb, solve, 0)
    assert len(seen) == 2 and seen[1] == pb.scenario.margins.model_dump()
    assert seen[0]["sway_deg"] > seen[1]["sway_deg"]
    assert not rounds[0].plan_ok and rounds[0].retried
    assert "planned again with the scenario's margins" in rounds[0].describe(0)
    assert rounds[1].plan_ok and rounds[1].failed == [] and planned is pb
    assert run.ok and [s.name for s in sims] == ["mass1.1"]


def test_a_spare_start_that_fails_every_case_starts_the_loop_again_as_given() -> None:
    """The wider first plan keeps its constraints but fails its only case (1 mm allowed at
    the end of a 19 cm slew the holding plan never makes): the loop starts again from the
    scenario's margins with every round still to come, and widens from there."""
    pb = problem([{"name": "nominal", "feedback": "track", "goal_tolerance": 0.001}],
                 robust={"start": "spare"}, slew=0.02)
    given = pb.scenario.margins.model_dump()
    solve, seen = holding()
    run, planned, sims, rounds = plan_robust(pb, solve, 1)
    assert len(seen) == 3 and seen[1] == given
    assert seen[0]["force_fraction"] == pytest.approx(given["force_fraction"] + STEPS[
        "force_fraction"]) == pytest.approx(seen[2]["force_fraction"])
    assert rounds[0].retried and rounds[0].failed == ["nominal"] and not rounds[0].widened
    assert "planned again with the scenario's margins" in rounds[0].describe(0)
    assert not rounds[1].retried and rounds[1].widened and not rounds[2].widened
    assert not sims[0].feasible
