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

Each margin grows by a fixed step up to a cap (``STEPS``, ``CAPS``): the margins are numbers
of the planner's parameter vector, so a replan compiles nothing. The loop keeps the plan that
fails the fewest cases; it stops when every case holds, when the plan itself fails its
constraints (other than by a stroke or the sway, which the margins mend: that is reported as the
plan's own failure), when
nothing can be widened further, or after R rounds. Every round is reported
(``RobustRound``), and the executed cases are judged against the scenario's bounds, never the
tightened ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem, build_problem
from kbplan.ocp.scenario import Scenario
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

    def describe(self, i: int) -> str:
        m = ", ".join(f"{k} {v:g}" for k, v in self.margins.items())
        if not self.plan_ok:
            return f"round {i}: margins {m}: the plan itself fails its constraints"
        if not self.failed:
            return f"round {i}: margins {m}: every verify case kept"
        w = f"; widened {', '.join(self.widened)}" if self.widened else "; nothing to widen"
        return f"round {i}: margins {m}: failed {', '.join(self.failed)}{w}"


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
#: bound by a few mm: planning further inside it keeps it)
MENDABLE = ("d4 leaves", "d6 leaves", "d8 leaves", "sway ")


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
    pb = problem
    for i in range(rounds + 1):
        t0 = time.perf_counter()
        run = solve(pb)
        sims = run_verify(run, problem)
        failed = [s.name for s in sims if not s.feasible]
        rd = RobustRound(_margins(pb.scenario), failed, plan_ok=run.ok)
        report.append(rd)
        score = (not run.ok, len(failed))
        if run.ok and (best is None or score < best[0]):
            best = (score, run, pb, sims)
        mend = not run.ok and run.violations and all(v.startswith(MENDABLE)
                                                      for v in run.violations)
        if (not run.ok and not mend) or verified(run, sims) or i == rounds:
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
    if best is None:  # the first plan already failed its own constraints: keep it as it is
        return run, pb, sims, report
    _, run, pb, sims = best
    return run, pb, sims, report
