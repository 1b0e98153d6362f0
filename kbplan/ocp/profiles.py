"""Named settings profiles a scenario builds on (``profile:``), and the ``uncertainty:`` block
that writes a scenario's verify cases.

A profile is a partial scenario mapping laid under the file's own mapping before validation:
whatever the file gives wins, key by key (a list, e.g. ``verify``, as a whole). Two ship:

- ``executable`` (the default of a scenario that names none): the settings of
  ``scenarios/static_obstacles_executable.yaml`` - RK4, first-order hold with the valve's
  force-rate bound, reduced coordinates, the goal as a constraint (``task.goal_constraint``),
  the smooth cost, planning margins the plan keeps exactly (``barrier.hold``), verify cases
  for payload mass x0.9 .. x1.1 and a 0.1 s control delay with prediction, and the robust
  loop that replans with wider margins when a case fails (``robust: {method: tighten}``);
- ``paper``: nothing laid under the file: the schema's own defaults, which are the paper's
  (Euler, zero-order hold, eq. (10)); every paper scenario names it.
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from kbplan.crane.params import Number, Pos

DEFAULT_PROFILE = "executable"

#: each profile's partial scenario mapping (YAML-shaped data; deep-merged under the file's)
PROFILES: dict[str, dict[str, Any]] = {
    "paper": {},
    "executable": {
        "task": {"dt": 0.1, "integrator": "rk4", "substeps": 1, "hold": "foh",
                 "coordinates": "reduced", "goal_constraint": True},
        "obstacles": {"d_safe": 0.1},
        "bounds": {"d4": [0.0, 5.0], "d6": [0.0, 2.0], "d8": [0.0, 1.6], "phi_max_deg": 10.0,
                   "u_min": [-1.0e6, -1.0e6, -1.0e6, -1.0e6],
                   "u_max": [1.0e6, 1.0e6, 1.0e6, 1.0e6], "u_rate_max": "valve",
                   "keep_branch": True},
        "margins": {"clearance_m": 0.05, "sway_deg": 1.0, "force_fraction": 0.1,
                    "rate_fraction": 0.25, "stroke_m": 0.02},
        "weights": {"preset": "smooth",
                    "Q": [0, 10, 10, 10, 0, 0, 0, 0, 20, 20, 0.1, 0.1, 0.1, 0.1, 0, 0, 0, 0,
                          1, 1],
                    "Qf": 10000.0, "Qf_u": 1000.0, "R": 0.1, "R_rate": 0.01},
        "baumgarte": {"xi1": 10.0, "xi2": 20.0},
        "barrier": {"omega": 0.1, "delta": 0.01, "schedule": "shrink", "omega_min": 1.0e-3,
                    "hold": True},
        "solver": {"ddp": {"max_iter": 2000, "tol": 1.0e-6, "line_search": "backtracking",
                           "reg_init": 1.0e-5, "tol_stage": 3.0e-2, "max_alpha": 4.0,
                           "warm_start": False, "threads": 2},
                   "ipopt": {"formulation": "baumgarte", "tol": 1.0e-6}},
        # the verify cases come from it (see Uncertainty.cases)
        "uncertainty": {"mass_scale": [0.9, 1.1], "delay_s": 0.1},
        # a plan whose verify cases fail is replanned with the margins of what failed
        # widened (kbplan/sim/robust.py)
        "robust": {"method": "tighten", "rounds": 3, "fallback": "mpc", "start": "spare"},
    },
}

PROFILE_NAMES: tuple[str, ...] = tuple(PROFILES)


class Uncertainty(BaseModel):
    """What the plan must hold against when executed with its tracking law: the verify cases
    it stands for (``cases``), unless the scenario lists its own ``verify``."""

    model_config = ConfigDict(extra="forbid")

    mass_scale: tuple[Number(ge=0.1, le=10), Number(ge=0.1, le=10)] = Field(
        (1.0, 1.0), description="the payload's true mass / planned, lowest and highest: a "
        "case at each end")
    cable_scale: tuple[Number(ge=0.1, le=10), Number(ge=0.1, le=10)] | None = Field(
        None, description="the cable's true length / planned, lowest and highest (at "
        "nominal mass): a case at each end; none: not varied")
    delay_s: Number(ge=0, le=10) = Field(
        0.0, description="s of control delay the feedback predicts over: a case at nominal "
        "and one at the highest mass; 0: none")
    delay_goal_tolerance: Pos | None = Field(
        0.05, description="m: the goal tolerance of the case with the delay at the highest "
        "mass (a stability case); none: task.goal_tolerance")

    @model_validator(mode="after")
    def _ordered(self) -> Uncertainty:
        for key in ("mass_scale", "cable_scale"):
            r = getattr(self, key)
            if r is not None and r[0] > r[1]:
                raise ValueError(f"{key}: the lowest {r[0]:g} is above the highest {r[1]:g}")
        return self

    def cases(self) -> list[dict[str, Any]]:
        """The verify cases (``verify:`` entries) for this uncertainty, tracking feedback."""
        lo, hi = self.mass_scale
        out: list[dict[str, Any]] = []
        if lo != 1.0:
            out.append({"name": f"mass{lo:g}", "feedback": "track", "mass_scale": lo})
        out.append({"name": "nominal", "feedback": "track"})
        if hi != 1.0:
            out.append({"name": f"mass{hi:g}", "feedback": "track", "mass_scale": hi})
        if self.cable_scale is not None:
            for c in dict.fromkeys(self.cable_scale):
                if c != 1.0:
                    out.append({"name": f"cable{c:g}", "feedback": "track", "cable_scale": c})
        if self.delay_s > 0:
            d = f"delay{self.delay_s:g}_predict"
            out.append({"name": d, "feedback": "track", "delay_s": self.delay_s,
                        "predict": True})
            if hi != 1.0:
                case = {"name": f"{d}_mass{hi:g}", "feedback": "track",
                        "delay_s": self.delay_s, "predict": True, "mass_scale": hi}
                if self.delay_goal_tolerance is not None:
                    case["goal_tolerance"] = self.delay_goal_tolerance
                out.append(case)
        return out


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` laid on ``base`` key by key (nested mappings merged, anything else replaced);
    neither is changed."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def apply_profile(data: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The file's mapping over its profile's (``data['profile']``, default
    ``DEFAULT_PROFILE``), with ``verify`` written from ``uncertainty`` where the file lists no
    cases of its own; and the problems found (an unknown profile; a bad uncertainty block
    is left to the schema's check)."""
    name = data.get("profile", DEFAULT_PROFILE)
    if not isinstance(name, str) or name not in PROFILES:
        return data, [f"profile: unknown profile {name!r}; allowed: {', '.join(PROFILES)} "
                      f"(default {DEFAULT_PROFILE})"]
    out = deep_merge(PROFILES[name], data)
    out["profile"] = name
    unc = out.get("uncertainty")
    if unc is None:
        return out, []
    try:
        u = Uncertainty.model_validate(unc)
    except ValueError:  # pydantic's ValidationError: the scenario's schema reports it
        return out, []
    if "verify" not in data:
        out["verify"] = u.cases()
    out["uncertainty"] = u.model_dump(mode="json")
    return out, []



#: the first horizon ``task.horizon: auto`` tries, s
AUTO_START = 5.0


def take_auto_horizon(data: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """``task.horizon: auto`` replaced by ``AUTO_START`` (the search's first trial), and
    whether it was asked for (``kbplan solve`` then searches, kbplan/horizon.py)."""
    task = data.get("task")
    h = task.get("horizon") if isinstance(task, dict) else None
    if isinstance(h, str) and h.strip().lower() == "auto":
        return {**data, "task": {**task, "horizon": AUTO_START}}, True
    return data, False


def profile_note(problem: str, given: dict[str, Any], profile: str) -> str:
    """A problem about a field the profile set and the file did not, saying so (the user
    never wrote it)."""
    path = problem.split(":", 1)[0].split(" ", 1)[0]
    head = path.split("[", 1)[0].split(".")
    node: Any = PROFILES.get(profile, {})
    mine: Any = given
    for part in head:
        node = node.get(part) if isinstance(node, dict) else None
        mine = mine.get(part) if isinstance(mine, dict) else None
    if node is None or mine is not None:
        return problem
    return (f"{problem} [{path} comes from the {profile} profile: set it in the file, or "
            "write profile: paper]")
