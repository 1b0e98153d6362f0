"""The verdict on a plan, in words a crane engineer acts on: which case failed, which
constraint, by how much, and what to change (a longer horizon, a lighter payload, a goal inside
the reach, the obstacle moved).

It reads what the plan and its verify cases report - the run's status and the hard
constraints each one violates (``Run.violations``, ``Simulation.violations``, worded by the
constraint objects) - and turns each into a ``Finding``; ``advice`` then says what to change
for the findings together. Nothing here changes the outcome: the exit code is 0 exactly when
there is no finding.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kbplan.ocp.constraints.bounds import BOUNDED_STATES

__all__ = ["Finding", "Verdict", "findings", "verdict"]

#: what a control bound is called in the advice
_FORCE_WORDS = {"slew_torque": "the slew torque", "extension_force": "the extension force",
                "inner_cylinder_force": "the inner cylinder's force",
                "outer_cylinder_force": "the outer cylinder's force"}
_STROKE_WORDS = {"d4": "the boom extension d4", "d6": "the inner cylinder's stroke d6",
                 "d8": "the outer cylinder's stroke d8"}

_NUM = r"([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)"
_STROKE = re.compile(rf"^(d4|d6|d8) leaves \[{_NUM}, {_NUM}\] m: range {_NUM} \.\. {_NUM}")
_BRANCH = re.compile(rf"^(theta2|theta3) passes the dead point of (d6|d8): {_NUM} deg, "
                     rf"where \[{_NUM}, {_NUM}\] deg keeps \w+ in \[{_NUM}, {_NUM}\] m "
                     rf"\({_NUM} deg past it\)")
_SWAY = re.compile(rf"^sway {_NUM} deg exceeds {_NUM} deg")
_FORCE = re.compile(rf"^(\w+) leaves \[{_NUM}, {_NUM}\]$")
_RATE = re.compile(rf"^(\w+) rate {_NUM} exceeds u_rate_max {_NUM}")
_OBST = re.compile(rf"^obstacle (.+): (\w+) clearance {_NUM} m < d_safe {_NUM} m")
_GROUND = re.compile(rf"^(\w+) (?:below the ground|too close to the ground): clearance "
                     rf"{_NUM} m < d_safe {_NUM} m")
_GOAL = re.compile(rf"^goal missed: terminal payload error {_NUM} m > .* {_NUM} m")
_FINAL = re.compile(rf"^final sway {_NUM} deg > task.final_sway_deg {_NUM} deg")


@dataclass
class Finding:
    """One thing that failed: in which case (``plan`` or a verify case's name), which kind of
    constraint (stroke, branch, sway, force, rate, clearance, ground, goal, final_sway, diverged,
    solver), what exactly, and by how much (in words, with the unit)."""

    case: str
    kind: str
    what: str
    by: str = ""
    raw: str = ""
    excess: float = 0.0  # the amount past the bound, in the bound's unit (advice sizes on it)
    part: str = ""  # a stroke finding's stroke (d4, d6, d8)

    def text(self) -> str:
        where = "the plan" if self.case == "plan" else f"executed '{self.case}'"
        return f"{where}: {self.what}" + (f", {self.by}" if self.by else "")


def _mm(m: float) -> str:
    return f"{1e3 * m:.1f} mm" if abs(m) < 1.0 else f"{m:.3f} m"


def parse(case: str, v: str) -> Finding:
    """A violation's words (as the constraint objects write them) as a Finding."""
    if m := _STROKE.match(v):
        name, lo, hi, a, b = m.group(1), *map(float, m.groups()[1:])
        past = max(lo - a, b - hi)
        end = "below" if lo - a >= b - hi else "above"
        return Finding(case, "stroke", f"{_STROKE_WORDS[name]} leaves [{lo:g}, {hi:g}] m",
                       f"{_mm(past)} {end} it (range {a:.4g} .. {b:.4g} m)", v, past, name)
    if m := _BRANCH.match(v):
        angle, stroke = m.group(1), m.group(2)
        a, lo, hi, slo, shi, past = map(float, m.groups()[2:])
        joint = "the knuckle (theta3)" if angle == "theta3" else "the inner boom (theta2)"
        cyl = "outer" if stroke == "d8" else "inner"
        return Finding(case, "branch", f"{joint} folds the {cyl} cylinder through its dead "
                       f"point to {a:.1f} deg: its stroke {stroke} keeps [{slo:g}, {shi:g}] m "
                       f"only within [{lo:.1f}, {hi:.1f}] deg", f"{past:.1f} deg past it", v,
                       past)
    if m := _SWAY.match(v):
        s, lim = map(float, m.groups())
        return Finding(case, "sway", f"the payload sways {s:.2f} deg, over its {lim:g} deg",
                       f"{s - lim:.2f} deg too much", v, s - lim)
    if m := _RATE.match(v):
        name, r, lim = m.group(1), float(m.group(2)), float(m.group(3))
        return Finding(case, "rate", f"{_FORCE_WORDS.get(name, name)} changes at {r:.3g} "
                       f"per s, over its valve rate {lim:.3g}",
                       f"{100 * (r / lim - 1):.0f} % too fast", v, r / lim - 1)
    if m := _FORCE.match(v):
        name, lo, hi = m.group(1), float(m.group(2)), float(m.group(3))
        return Finding(case, "force", f"{_FORCE_WORDS.get(name, name)} leaves its bounds "
                       f"[{lo:.3g}, {hi:.3g}]", "", v)
    if m := _OBST.match(v):
        name, part, c, d = m.group(1), m.group(2), float(m.group(3)), float(m.group(4))
        return Finding(case, "clearance", f"the {part} passes {name} at {c:.3f} m, inside "
                       f"d_safe {d:g} m", f"{_mm(d - c)} too close", v, d - c)
    if m := _GROUND.match(v):
        part, c, d = m.group(1), float(m.group(2)), float(m.group(3))
        what = (f"the {part} goes {-c:.3f} m below the ground" if c < 0 else
                f"the {part} comes {c:.3f} m from the ground, inside d_safe {d:g} m")
        return Finding(case, "ground", what, f"{_mm(d - c)} too low", v, d - c)
    if m := _GOAL.match(v):
        e, tol = map(float, m.groups())
        return Finding(case, "goal", f"the payload ends {_mm(e)} from the goal (allowed "
                       f"{_mm(tol)})", f"{_mm(e - tol)} too far", v, e - tol)
    if m := _FINAL.match(v):
        s, lim = map(float, m.groups())
        return Finding(case, "final_sway", f"the payload still sways {s:.2f} deg at the end "
                       f"(allowed {lim:g} deg)", f"{s - lim:.2f} deg too much", v, s - lim)
    if "not finite" in v:
        return Finding(case, "diverged", "the motion diverged (its numbers blew up)", "", v)
    return Finding(case, "other", v, "", v)


def findings(run: Any, sims: list[Any]) -> list[Finding]:
    """Every failure of a plan (its status and hard constraints) and of its executed verify
    cases, in that order."""
    out = []
    if run.status != "converged":
        why = {"max_iter": "the planner stopped at its iteration limit before converging",
               "failed": "the planner failed to find a descent",
               "interrupted": "the planner was interrupted"}.get(run.status, run.status)
        out.append(Finding("plan", "solver", why, run.message, run.message))
    out += _collapsed([_sized(parse("plan", v), run.u) for v in run.violations])
    for s in sims:
        out += _collapsed([_sized(parse(s.name, v), s.u) for v in s.violations])
    return out


def _more_iterations(problem: Any, run: Any) -> list[str]:
    """For a plan stopped at its solver's iteration limit: the setting to raise, and to what
    (at least the backend's default, or twice the limit)."""
    if getattr(run, "status", "") != "max_iter":
        return []
    backend = (getattr(run, "backend", "ddp") or "ddp").split(":")[0]
    settings = getattr(problem.scenario.solver, backend)
    n = int(settings.max_iter)
    more = max(2 * n, int(type(settings).model_fields["max_iter"].default))
    return [f"more iterations: the planner stopped at its limit of {n} before converging "
            f"(--set solver.{backend}.max_iter={more})"]


#: sway past its bound by more than this, deg: the motion diverged (no tracking error sways so)
DIVERGED_SWAY_DEG = 50.0


def _collapsed(fs: list[Finding]) -> list[Finding]:
    """One case's findings; a diverged motion (not finite, or swaying far past its bound),
    which crosses every bound at once, as one finding saying how far it went."""
    if not any(f.kind == "diverged" or (f.kind == "sway" and f.excess > DIVERGED_SWAY_DEG)
               for f in fs):
        return fs
    sway = max((f.excess for f in fs if f.kind in ("sway", "final_sway")), default=0.0)
    goal = next((f for f in fs if f.kind == "goal"), None)
    parts = [f"sway {sway:.0f} deg past its bound"] if sway else []
    if goal is not None:
        parts.append(goal.what.split(" (allowed")[0].replace("the payload ends", "ending"))
    return [Finding(fs[0].case, "diverged", "the executed motion diverged under its "
                    "tracking law" + (f" ({', '.join(parts)})" if parts else ""),
                    f"{len(fs)} constraints broken", "; ".join(f.raw for f in fs), sway)]


def _sized(f: Finding, u: Any) -> Finding:
    """A force finding with the amount past the bound, from the controls ``u`` (n, 4)."""
    m = _FORCE.match(f.raw)
    if f.kind != "force" or m is None or u is None:
        return f
    from kbplan.crane.symbolic import U_NAMES, U_UNITS

    if m.group(1) not in U_NAMES:
        return f
    j = U_NAMES.index(m.group(1))
    lo, hi = float(m.group(2)), float(m.group(3))
    z = np.asarray(u, dtype=float)[:, j]
    z = z[np.isfinite(z)]
    if not len(z):
        return f
    past = max(lo - z.min(), z.max() - hi)
    f.excess = past / max(abs(lo), abs(hi))
    unit = U_UNITS[j]
    f.by = f"{past / 1e3:.3g} k{unit} past it ({100 * f.excess:.1f} % of the bound)"
    return f


@dataclass
class Verdict:
    ok: bool
    findings: list[Finding] = field(default_factory=list)
    advice: list[str] = field(default_factory=list)
    by_mpc: bool = False  # the verify cases were executed with the closed loop of kbplan mpc
    mpc_command: str = "kbplan mpc"  # the command of that closed loop (its goal option)

    def lines(self) -> list[str]:
        if self.ok and self.by_mpc:
            return ["verdict: executable with replanning - the plan and every verify case, "
                    f"executed with the closed loop of {self.mpc_command} (replanning every "
                    "0.1 s), keep every constraint; its tracking law alone does not: run the "
                    f"crane with {self.mpc_command}"]
        if self.ok:
            return ["verdict: executable - the plan and every verify case keep every "
                    "constraint"]
        cases = sorted({f.case for f in self.findings}, key=lambda c: (c != "plan", c))
        out = [f"verdict: NOT executable - {len(self.findings)} failure(s) in "
               + ", ".join("the plan" if c == "plan" else f"'{c}'" for c in cases)]
        out += [f"  - {f.text()}" for f in self.findings]
        out += ["what to change:"] + [f"  - {a}" for a in self.advice]
        return out


def _next_horizon(h: float, factor: float) -> float:
    """A horizon ``factor`` times longer, on a 0.5 s grid."""
    return math.ceil(h * factor / 0.5) * 0.5


#: a horizon under this multiple of the sway-limited move time is called too short for the
#: crane in the advice (kbplan/ocp/travel.py): its plan rides the sway bound and leaves the
#: feedback no room
TIGHT_RATIO = 1.25
#: the longer horizon advised is at least this multiple of it (the margin of time the
#: workspace benchmark's executable tasks had, docs/workspace.md)
ADVISE_RATIO = 1.5


def _travel(problem: Any) -> Any:
    """The sway-limited move time of a built Problem (None for anything else)."""
    if not hasattr(problem, "model"):
        return None
    from kbplan.ocp.travel import problem_travel_bound

    return problem_travel_bound(problem)


def advice(problem: Any, fs: list[Finding], run: Any = None) -> list[str]:
    """What to change for these findings, most useful first (each said once); ``run``: the
    plan, to say where it already rides a stroke an executed case left."""
    sc = problem.scenario
    h = sc.task.horizon
    # far off the goal: the motion is much too fast for the crane, else a little
    far = any(f.kind == "goal" and f.excess > 0.5 for f in fs)
    tb = _travel(problem)
    to = _next_horizon(h, 2.0 if far else 1.3)
    if tb is not None and tb.time_s > 0:
        to = max(to, _next_horizon(tb.time_s, ADVISE_RATIO))
    longer = f"a longer task.horizon: {h:g} s -> {to:g} s (or task.horizon: auto)"
    mass = float(sc.crane_params.payload.mass)
    lighter = f"a lighter payload: {mass / 1e3:g} t -> {0.85 * mass / 1e3:.2g} t"
    kinds = {f.kind for f in fs}
    mass_cases = {f.case for f in fs if re.search(r"mass1\.[0-9]", f.case)}
    out: list[str] = []

    def say(text: str) -> None:
        if text not in out:
            out.append(text)

    timing = {"goal", "final_sway", "sway", "rate", "solver", "stroke", "force", "diverged",
              "branch"}
    if tb is not None and tb.time_s > 0 and tb.ratio(h) < TIGHT_RATIO and kinds & timing:
        say(("the task is faster than the crane can move its payload: " if tb.ratio(h) < 1
             else "the task is at the edge of how fast the crane can move its payload: ")
            + tb.words(h) + f"; give it {ADVISE_RATIO:g} x that or more")
    for text in _more_iterations(problem, run) + _plan_rides(problem, run, fs):
        say(text)
    edge = _goal_at_edge(problem)
    for f in fs:
        if f.kind == "stroke" and edge:
            say(f"a goal inside the reach: at the goal {edge}; bring it nearer the column or "
                "higher/lower into mid-stroke")
        if f.kind in ("clearance", "ground"):
            if f.kind == "clearance":
                name = f.what.split(" passes ", 1)[1].split(" at ", 1)[0]
                say(f"move {name} at least {_mm(f.excess + 0.05)} away from the path (or the "
                    "start/goal away from it), or plan with a larger margins.clearance_m")
            else:
                say("raise the start/goal or the path's low point: the payload is lowered "
                    "too near the ground")
    diverged = sorted({f.case for f in fs if f.kind == "diverged"})
    if diverged:
        say(f"{', '.join(repr(c) for c in diverged)} diverged: the plan is too aggressive for "
            "its tracking law there; " + longer.replace("a longer", "give it a longer"))
    if kinds & (timing - {"diverged"}):  # a diverged case has its own words above
        say(longer)
    if mass_cases or kinds & {"force"}:
        if mass_cases:
            who = ", ".join(f"'{c}'" for c in sorted(mass_cases))
            say(f"{lighter} (the heavier payload of {who} is not held: the feedback runs out "
                "of force or sways past its bound)")
        else:
            say(f"{lighter} (the plan needs more force than the cylinders give)")
    if not out:
        say(longer)
    return out


def _plan_rides(problem: Any, run: Any, fs: list[Finding]) -> list[str]:
    """For each stroke an executed case left: where the plan itself already takes it within
    half its planning margin of that end (the margin was not kept: the planner's barrier.hold
    gave up), in words; a tracking error there crosses the end."""
    x = getattr(run, "x", None)
    if x is None:
        return []
    b = problem.scenario.bounds
    margins = getattr(problem.scenario, "margins", None)
    m = getattr(run, "metrics", {}).get("robust_stroke_m",
                                        float(getattr(margins, "stroke_m", 0.0)))
    out = []
    for n in sorted({f.part for f in fs if f.kind == "stroke" and f.case != "plan"}):
        lo, hi = getattr(b, n)
        z = np.asarray(x, dtype=float)[:, BOUNDED_STATES[n]]
        z = z[np.isfinite(z)]
        if not len(z) or m <= 0:
            continue
        end, v = (hi, float(z.max())) if hi - z.max() <= z.min() - lo else (lo, float(z.min()))
        if abs(end - v) < m / 2:
            out.append(f"the plan itself takes {_STROKE_WORDS[n]} to {v:.4f} m, "
                       f"{_mm(abs(end - v))} from its end at {end:g} m (it was to keep "
                       f"{_mm(m)} inside it): a tracking error there crosses the end; "
                       "a longer horizon or a goal away from that end gives it room")
    return out


def _goal_at_edge(problem: Any) -> str:
    """Which stroke the goal's rest pose holds within 5 % of its range from a bound ('' if
    none): a goal at the edge of the crane's reach."""
    b = problem.scenario.bounds
    out = []
    for n in _STROKE_WORDS:
        lo, hi = getattr(b, n)
        z = float(problem.xg[BOUNDED_STATES[n]])
        if min(z - lo, hi - z) < 0.05 * (hi - lo):
            out.append(f"{_STROKE_WORDS[n]} is {z:.3f} m of [{lo:g}, {hi:g}] m")
    return "; ".join(out)


def verdict(problem: Any, run: Any, sims: list[Any]) -> Verdict:
    """The verdict on ``run`` of ``problem`` and its executed verify cases ``sims``."""
    from kbplan.sim.mpc.settings import MPC_COMMAND

    fs = findings(run, sims)
    soft = any(getattr(s, "metrics", {}).get("mpc_soft_goal") == 1.0 for s in sims)
    return Verdict(ok=not fs, findings=fs, advice=advice(problem, fs, run) if fs else [],
                   by_mpc=any(getattr(s, "gains_source", "") == "mpc" for s in sims),
                   mpc_command=MPC_COMMAND["soft" if soft else "plan"])
