"""Plans that keep their verify cases: plan -> verify -> tighten -> replan (``robust:``).

The scenario's ``margins`` shrink the planner's bounds so the executed motion has room for
its feedback. Fixed fractions fit some tasks and not others (docs/robust.md). With
``robust: {method: tighten, rounds: R}`` a plan whose verify cases fail is replanned with
the margins of what failed widened, at most R times:

* a rate past ``u_rate_max``, a stopped or diverged execution: ``rate_fraction`` (the
  tracker's rates need room) and ``force_fraction``;
* a force clipped at its bound, or the goal missed under another mass or a delay:
  ``force_fraction`` (the tracker's forces need room);
* the sway past its bound (or the final sway): ``sway_deg``;
* an obstacle's clearance: ``clearance_m``;
* a stroke past its range (the plan's own, by the few mm the relaxed barrier allows, or an
  execution's): ``stroke_m``.

With ``robust.start: spare`` (the executable profile's) a task with time to spare (horizon at
least ``SPARE_RATIO`` x the sway-limited move time, kbplan/ocp/travel.py) is first planned
with the force, rate, sway and stroke margins one step wider, where most replans end up;
if that plan breaks its own constraints or fails every case, the loop starts again from the
scenario's margins (with all its rounds).

Each margin grows by a fixed step up to a cap (``STEPS``, ``CAPS``): the margins are numbers
of the planner's parameter vector, so a replan compiles nothing. The loop keeps the plan that
fails the fewest cases; it stops when every case holds, when the plan itself fails its
constraints (other than by a stroke, the sway or the goal, which the margins mend: that is reported
as the plan's own failure), when a widened plan fails its own constraints after a narrower one
kept them (wider margins only make such a task harder: the narrower plan is kept), when
nothing can be widened further, or after R rounds. Every round is reported
(``RobustRound``), and the executed cases are judged against the scenario's bounds, never the
tightened ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kbplan.ocp.constraints import rate_limits
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Scenario
from kbplan.ocp.travel import TravelBound, problem_travel_bound
from kbplan.sim.execute import Simulation
from kbplan.sim.verify import run_verify, verified

#: how much one round widens each margin, and how far at most
STEPS = {"force_fraction": 0.05, "rate_fraction": 0.1, "sway_deg": 1.0, "clearance_m": 0.05,
         "stroke_m": 0.01}
CAPS = {"force_fraction": 0.3, "rate_fraction": 0.6, "sway_deg": 4.0, "clearance_m": 0.2,
        "stroke_m": 0.05}


@dataclass
class RobustRound:
    """One plan of the loop: its margins, the cases it failed and what they widened."""

    margins: dict[str, float]
    failed: list[str]
    widened: list[str] = field(default_factory=list)
    plan_ok: bool = True
    time_s: float = 0.0
    stop: str = ""  # why the loop replanned no further, when not for the rounds or margins
    start: str = ""  # why this round's margins are not the scenario's or the last round's
    retried: bool = False  # a spare start given up: planned again with the scenario's margins

    def describe(self, i: int) -> str:
        m = ", ".join(f"{k} {v:g}" for k, v in self.margins.items())
        if self.start:
            m = f"{m} ({self.start})"
        tail = f"; not replanned: {self.stop}" if self.stop else ""
        again = "; planned again with the scenario's margins" if self.retried else ""
        if not self.plan_ok:
            return f"round {i}: margins {m}: the plan itself fails its constraints{again}{tail}"
        if not self.failed:
            return f"round {i}: margins {m}: every verify case kept"
        if again:
            return f"round {i}: margins {m}: failed {', '.join(self.failed)}{again}"
        w = f"; widened {', '.join(self.widened)}" if self.widened else "; nothing to widen"
        return f"round {i}: margins {m}: failed {', '.join(self.failed)}{tail or w}"


def violation_causes(v: str) -> set[str]:
    """The margins one violation (a plan's or an executed case's) asks to widen."""
    out: set[str] = set()
    if "rate" in v or v.startswith(("stopped", "the motion diverged")):
        out |= {"rate_fraction", "force_fraction"}
    if v.startswith("goal missed"):  # the tracker needs room, and a gentler plan
        out |= {"force_fraction", "rate_fraction"}
    if ("force" in v and "rate" not in v) or v.startswith("the trajectory is not finite"):
        out.add("force_fraction")
    if "sway" in v:
        out.add("sway_deg")
    if "clearance" in v:
        out.add("clearance_m")
    if v.startswith(("d4 leaves", "d6 leaves", "d8 leaves", "stopped: stroke")):
        out.add("stroke_m")
    return out


def causes(sims: list[Simulation]) -> set[str]:
    """The margins the failing cases ask to widen (see the module doc)."""
    out: set[str] = set()
    for s in sims:
        for v in s.violations:
            out |= violation_causes(v)
        if not s.feasible and s.metrics.get("saturated_fraction", 0.0) > 0:
            out.add("force_fraction")
    return out


#: a plan's own violations the margins can mend (the relaxed barrier lets a plan ride a
#: bound by a few mm: planning further inside it keeps it; such a plan often misses the
#: goal by mm too, and a gentler one does not)
MENDABLE = ("d4 leaves", "d6 leaves", "d8 leaves", "sway ", "goal missed")


def _margins(sc: Scenario) -> dict[str, float]:
    return {k: float(getattr(sc.margins, k)) for k in STEPS}


def _widened(sc: Scenario, want: set[str]) -> tuple[Scenario, list[str]]:
    """The scenario with the margins in ``want`` widened one step (those not at their cap)."""
    new = sc.model_copy(deep=True)
    new._crane, new._source = sc._crane, sc._source
    done = []
    for k in sorted(want):
        v = float(getattr(sc.margins, k))
        w = min(CAPS[k], v + STEPS[k])
        if w > v + 1e-12:
            setattr(new.margins, k, w)
            done.append(k)
    return new, done


def plan_robust(problem: Problem, solve: Callable[[Problem], Run], rounds: int
                ) -> tuple[Run, Problem, list[Simulation], list[RobustRound]]:
    """Plan ``problem`` with ``solve``, verify, and replan with widened margins up to
    ``rounds`` times (module doc). Returns the kept plan, the problem it was planned on (its
    margins), its verify cases (executed on ``problem``'s bounds) and the rounds."""
    best = None
    report: list[RobustRound] = []
    tb = problem_travel_bound(problem)
    too_fast = _too_fast(problem, tb)
    pb, start = _start(problem, tb)
    i = 0  # replans so far (a spare start given up is not one)
    while True:
        t0 = time.perf_counter()
        run = solve(pb)
        broke = not run.ok and best is not None  # an earlier plan kept its own constraints
        # the kept plan's cases are judged on the scenario's bounds
        sims = [] if broke or (start and not run.ok) else run_verify(run, problem)
        failed = [s.name for s in sims if not s.feasible]
        rd = RobustRound(_margins(pb.scenario), failed, plan_ok=run.ok, start=start)
        report.append(rd)
        if start and (not run.ok or len(failed) == len(sims)):
            # a wider plan that breaks its constraints or fails every case is no step
            # towards one that keeps them: from the scenario's margins, as without it
            rd.retried, rd.time_s = True, time.perf_counter() - t0
            pb, start = problem, ""
            continue
        start = ""
        score = (not run.ok, len(failed))
        if run.ok and (best is None or score < best[0]):
            best = (score, run, pb, sims, len(report) - 1)
        mend = not run.ok and run.violations and all(v.startswith(MENDABLE)
                                                      for v in run.violations)
        if too_fast and not verified(run, sims):
            rd.stop = too_fast
        if broke:
            rd.stop = ("with these margins the plan breaks its own constraints; kept the "
                       f"plan of round {best[4]}")
        if (not run.ok and not mend) or verified(run, sims) or i == rounds or too_fast \
                or broke:
            rd.time_s = time.perf_counter() - t0
            break
        want = causes([s for s in sims if not s.feasible])
        if not run.ok:
            want = set().union(*(violation_causes(v) for v in run.violations))
        sc, rd.widened = _widened(pb.scenario, want)
        rd.time_s = time.perf_counter() - t0
        if not rd.widened:
            break
        pb = build_problem(sc)  # the same code (margins are numbers in w): nothing compiled
        i += 1
    if best is None:  # the first plan already failed its own constraints: keep it as it is
        return run, pb, sims, report
    _, run, pb, sims, _ = best
    return run, pb, sims, report


#: ``robust.start: spare``: a horizon at least this many times the sway-limited move time
#: has time to spare; one step wider sway margin (8 deg of 10) lengthens that move time by
#: 1.12 x, so the first plan keeps 1.16 x of it at its own sway bound
SPARE_RATIO = 1.3
#: the margins a spare start widens by one step: those the replans widen most (clearance
#: only when an obstacle's case fails)
SPARE_MARGINS = ("force_fraction", "rate_fraction", "sway_deg", "stroke_m")


def _start(problem: Problem, tb: TravelBound) -> tuple[Problem, str]:
    """The first round's problem, and why its margins are wider than the scenario's ('' when
    they are not): ``robust.start: spare`` widens ``SPARE_MARGINS`` one step for a horizon of
    at least ``SPARE_RATIO`` x the sway-limited move time ``tb``."""
    sc = problem.scenario
    if sc.robust.start != "spare":
        return problem, ""
    ratio = tb.ratio(sc.task.horizon)
    if ratio < SPARE_RATIO:
        return problem, ""
    wide, done = _widened(sc, set(SPARE_MARGINS))
    if not done:
        return problem, ""
    r = "no move" if ratio == float("inf") else f"{ratio:.2f} x the move time"
    return build_problem(wide), f"started one step wider: task.horizon is {r}"


def _too_fast(problem: Problem, tb: TravelBound) -> str:
    """Why no margin can make the task executable when its horizon is under the sway-limited
    move time ``tb`` (kbplan/ocp/travel.py): wider margins only slow a plan that is already
    too slow; '' otherwise."""
    h = problem.scenario.task.horizon
    if tb.time_s <= 0 or tb.ratio(h) >= 1.0:
        return ""
    return (f"task.horizon {h:g} s is under the {tb.time_s:.1f} s the sway bound lets the "
            "payload move in; wider margins cannot help")


#: ``headroom``: the margins are the feedback's measured need times this
HEADROOM_FACTOR = 1.25


def feedback_need(run: Run, problem: Problem, sims: list[Simulation]) -> dict[str, float]:
    """What the feedback added to the plan in the executed cases ``sims``: the largest
    |u - u_plan| as a fraction of each force's bound and the largest |du/dt - du_plan/dt| as
    a fraction of its rate bound (``force_fraction``, ``rate_fraction``), over the cases and
    the actuators, on the fine grid up to where a case stopped."""
    b = problem.scenario.bounds
    scale = np.maximum(np.abs(b.u_min), np.abs(b.u_max))
    rmax = rate_limits(problem.scenario)
    tn = np.arange(len(run.u)) * problem.dt
    need = {"force_fraction": 0.0, "rate_fraction": 0.0}
    for s in sims:
        ok = np.all(np.isfinite(s.u), axis=1)
        t, U = s.t[ok], s.u[ok]
        if len(t) < 2:
            continue
        ff = np.column_stack([np.interp(t, tn, run.u[:, j]) for j in range(U.shape[1])])
        need["force_fraction"] = max(need["force_fraction"],
                                     float(np.max(np.abs(U - ff) / scale)))
        if rmax is not None:
            dt = np.diff(t)[:, None]
            dr = np.diff(U, axis=0) / dt - np.diff(ff, axis=0) / dt
            need["rate_fraction"] = max(need["rate_fraction"],
                                        float(np.max(np.abs(dr) / np.asarray(rmax))))
    return need


def plan_headroom(problem: Problem, solve: Callable[[Problem], Run]
                  ) -> tuple[Run, Problem, list[Simulation], list[RobustRound]]:
    """``headroom``: plan, execute the verify cases, and replan once with the force and
    rate margins sized from what the feedback used (``feedback_need`` x
    ``HEADROOM_FACTOR``, never below the scenario's, at most ``CAPS``); the plan that fails
    fewer cases is kept."""
    t0 = time.perf_counter()
    run = solve(problem)
    sims = run_verify(run, problem)
    first = RobustRound(_margins(problem.scenario), [s.name for s in sims if not s.feasible],
                        plan_ok=run.ok)
    report = [first]
    if not run.ok or verified(run, sims):
        first.time_s = time.perf_counter() - t0
        return run, problem, sims, report
    need = feedback_need(run, problem, sims)
    sc = problem.scenario.model_copy(deep=True)
    for k, v in need.items():
        w = min(CAPS[k], max(float(getattr(sc.margins, k)), HEADROOM_FACTOR * v))
        if w > getattr(sc.margins, k) + 1e-12:
            setattr(sc.margins, k, w)
            first.widened.append(k)
    first.time_s = time.perf_counter() - t0
    if not first.widened:
        return run, problem, sims, report
    t0 = time.perf_counter()
    pb = build_problem(sc)
    run2 = solve(pb)
    sims2 = run_verify(run2, problem)
    failed2 = [s.name for s in sims2 if not s.feasible]
    report.append(RobustRound(_margins(sc), failed2, plan_ok=run2.ok,
                              time_s=time.perf_counter() - t0))
    if run2.ok and len(failed2) < len(first.failed):
        return run2, pb, sims2, report
    return run, problem, sims, report
