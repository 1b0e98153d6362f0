"""The shortest horizon whose plan verifies: ``task.horizon: auto``, and the horizon reported
beside a fixed one too short to be executable.

A trial plans the scenario at one horizon (a whole number of ``task.dt``) and, when the plan
converged and keeps every hard constraint, executes its verify cases; it verifies when they
all keep every hard constraint (``kbplan.sim.verify.verified``, the exit-0 rule). The search
lengthens a failing horizon by 40 % until one verifies (or ``longest`` is passed), shortens a
verifying one by 30 % until one fails (or ``shortest`` is reached), then bisects between the
two to ``task.dt``. It assumes a longer horizon is no harder to execute, which holds for
the time-optimal-like tasks here but is not guaranteed: the report lists every trial.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Search", "Trial", "search_horizon"]


@dataclass
class Trial:
    horizon_s: float
    ok: bool
    time_s: float  # plan + verify, wall
    why: str = ""  # the first failure, in the verdict's words


@dataclass
class Search:
    trials: list[Trial] = field(default_factory=list)
    best: float | None = None  # the shortest horizon that verified, s
    longest_failed: float | None = None
    time_s: float = 0.0
    floor_s: float = 0.0  # the sway-limited move time (kbplan/ocp/travel.py), s; 0: unknown

    def lines(self) -> list[str]:
        tried = ", ".join(f"{t.horizon_s:g} s {'ok' if t.ok else 'fails'}" for t in self.trials)
        if self.best is None:
            head = (f"no horizon up to {self.trials[-1].horizon_s:g} s verifies "
                    f"({len(self.trials)} trials, {self.time_s:.1f} s): the cause is not the "
                    "time the motion takes (see what to change)")
        else:
            head = (f"shortest horizon that verifies: {self.best:g} s (to the planning step; "
                    f"found in {self.time_s:.1f} s, {len(self.trials)} trials)")
        out = [head, f"  tried: {tried}"]
        if self.floor_s > 0:
            out.append(f"  (no horizon under {self.floor_s:.1f} s can work: the sway bound "
                       "limits how fast the payload can be moved; the search starts at "
                       f"{FLOOR_FACTOR:g} x that or above)")
        return out


def _on_grid(h: float, dt: float) -> float:
    return round(max(1, round(h / dt)) * dt, 10)


def trial(scenario: Any, horizon_s: float, backend: str = "ddp") -> Trial:
    """Plan ``scenario`` (a loaded Scenario) at ``horizon_s`` and verify it."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import apply_overrides, parse_yaml, scenario_from_data
    from kbplan.planner import plan_run
    from kbplan.sim.verify import run_verify, verified
    from kbplan.verdict import findings

    t0 = time.perf_counter()
    data = apply_overrides(parse_yaml(scenario.to_yaml(), scenario.source),
                           [f"task.horizon={horizon_s!r}"])
    sc = scenario_from_data(data, scenario.source)
    problem = build_problem(sc)
    planned = plan_run(problem, backend)  # as kbplan solve plans it, robust: loop included
    run = planned.run
    done = (planned.executed or {}).get(run.name)
    sims = (done if done is not None else run_verify(run, problem)) if run.ok else []
    ok = verified(run, sims)
    fs = findings(run, sims)
    return Trial(horizon_s, ok, time.perf_counter() - t0, fs[0].text() if fs else "")


#: the first trial is at least this times the sway-limited move time (kbplan/ocp/travel.py): no
#: plan nearer that bound leaves its feedback room
FLOOR_FACTOR = 1.2


def _floor(scenario: Any) -> float:
    """The sway-limited minimum move time of a loaded Scenario, s (0 for anything else)."""
    if not hasattr(scenario, "bounds"):
        return 0.0
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.travel import problem_travel_bound

    return problem_travel_bound(build_problem(scenario)).time_s


def _first(h: float, lo: float | None, floor: float, dt: float) -> tuple[float, float | None]:
    """The first horizon to try and the longest known to fail, with the sway-limited move
    time ``floor``: at least ``FLOOR_FACTOR`` x it, and a start under it taken as failing."""
    if floor > 0 and h < FLOOR_FACTOR * floor:
        if h < floor:  # below the bound no trial can verify: search above it
            lo = max(lo or 0.0, _on_grid(math.floor(floor / dt) * dt, dt))
        h = _on_grid(math.ceil(FLOOR_FACTOR * floor / dt) * dt, dt)
    return h, lo


def search_horizon(scenario: Any, backend: str = "ddp", start: float | None = None,
                   failed: float | None = None, shortest: float = 1.0, longest: float = 30.0,
                   max_trials: int = 12, floor: float | None = None,
                   log: Callable[[str], None] = lambda s: None) -> Search:
    """The shortest horizon (to ``task.dt``) whose plan of ``scenario`` verifies, starting
    at ``start`` (default the scenario's horizon, but at least ``FLOOR_FACTOR`` x ``floor``);
    ``failed``: a horizon already known to fail (the search then only lengthens and bisects
    above it); ``floor``: the sway-limited move time (default: from the scenario)."""
    dt = scenario.task.dt
    s = Search()
    s.floor_s = _floor(scenario) if floor is None else floor
    t0 = time.perf_counter()
    tried: dict[float, bool] = {}

    def test(h: float) -> bool:
        h = _on_grid(h, dt)
        if h not in tried:
            t = trial(scenario, h, backend)
            s.trials.append(t)
            tried[h] = t.ok
            log(f"horizon {h:g} s: {'verifies' if t.ok else 'fails'} ({t.time_s:.1f} s)"
                + (f" - {t.why}" if t.why else ""))
        return tried[h]

    lo = _on_grid(failed, dt) if failed is not None else None  # fails
    hi = None  # verifies
    h, lo = _first(_on_grid(start if start is not None else scenario.task.horizon, dt), lo,
                   s.floor_s, dt)
    if lo is not None and h <= lo:
        h = _on_grid(lo * 1.4, dt)
    while len(s.trials) < max_trials:
        if test(h):
            hi = h
            if lo is not None or h <= shortest:
                break
            nxt = _on_grid(max(shortest, h * 0.7, math.ceil(s.floor_s / dt) * dt), dt)
            if nxt >= h:
                break
            h = nxt
        else:
            lo = h
            if hi is not None:
                break
            if h >= longest:
                break
            h = _on_grid(min(longest, h * 1.4), dt)
    while hi is not None and lo is not None and hi - lo > dt * 1.5 \
            and len(s.trials) < max_trials:
        mid = _on_grid((lo + hi) / 2, dt)
        if mid in (lo, hi):
            break
        if test(mid):
            hi = mid
        else:
            lo = mid
    s.best, s.longest_failed = hi, lo
    s.time_s = time.perf_counter() - t0
    return s
