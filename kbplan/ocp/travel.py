"""How fast the payload can be moved at all: the sway bound limits its acceleration.

The payload hangs on its cable; the only horizontal force on it is the cable's pull, so its
horizontal acceleration is ``(g + a_z) tan(tilt)``, with ``tilt`` the cable's angle from the
vertical. With both sway angles within ``phi_max`` (``bounds.phi_max_deg``; the cable's
direction is ``cos(phi1) sin(phi2) e_r - sin(phi1) e_t - cos(phi1) cos(phi2) e_z``, see
``kbplan/crane/symbolic.py``) the tilt is largest with both at ``phi_max``:

    tan(tilt_max) = sin(phi) sqrt(1 + cos(phi)^2) / cos(phi)^2

A rest-to-rest move over the horizontal straight distance ``D`` between the payload's start
and goal (no path is shorter) with the horizontal acceleration at most ``a = g tan(tilt_max)``
(vertical accelerations averaging out over a move that starts and ends at rest) takes at
least ``2 sqrt(D / a)``: accelerate at ``a`` for half the time, brake for the other half.
A real plan needs more: the cable cannot tilt at once, the sway must die out at the goal,
and obstacles and the column lengthen the path. A horizon near this bound leaves the
feedback nothing to correct with, so its plan rides its bounds and its verify cases fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kbplan.crane import symbolic as sym

__all__ = ["TravelBound", "max_tilt_tan", "problem_travel_bound", "travel_bound"]


def max_tilt_tan(phi_max_deg: float) -> float:
    """tan of the largest cable tilt from the vertical with both sway angles within
    ``phi_max_deg``."""
    p = math.radians(phi_max_deg)
    return math.sin(p) * math.sqrt(1.0 + math.cos(p) ** 2) / math.cos(p) ** 2


@dataclass(frozen=True)
class TravelBound:
    """The sway-limited minimum time of a rest-to-rest payload move."""

    distance_m: float  # horizontal straight distance between the payload's start and goal
    accel_ms2: float  # the largest horizontal acceleration the sway bound allows
    time_s: float  # 2 sqrt(distance / accel): no horizon shorter than this can work

    def ratio(self, horizon_s: float) -> float:
        """The horizon as a multiple of the bound (inf for a move of no distance)."""
        return math.inf if self.time_s <= 0 else horizon_s / self.time_s

    def words(self, horizon_s: float) -> str:
        """The bound in a crane engineer's words, against ``horizon_s``."""
        return (f"the payload moves {self.distance_m:.1f} m; with its sway kept within the "
                f"bound it accelerates at most {self.accel_ms2:.2f} m/s^2 sideways, so the "
                f"move takes at least {self.time_s:.1f} s (task.horizon {horizon_s:g} s is "
                f"{self.ratio(horizon_s):.2f} x that)")


def travel_bound(start_xyz: Any, goal_xyz: Any, phi_max_deg: float,
                 gravity: float = 9.81) -> TravelBound:
    """The sway-limited minimum time of moving the payload from ``start_xyz`` to
    ``goal_xyz`` (m, world frame) and back to rest (module doc)."""
    a, b = np.asarray(start_xyz, float), np.asarray(goal_xyz, float)
    d = float(np.linalg.norm(b[:2] - a[:2]))  # the horizontal distance the sway limits
    acc = gravity * max_tilt_tan(phi_max_deg)
    return TravelBound(d, acc, 2.0 * math.sqrt(d / acc) if d > 0 else 0.0)


def problem_travel_bound(problem: Any) -> TravelBound:
    """The bound of a built Problem: its start and goal payload positions, its sway bound
    and gravity."""
    m = problem.model
    p0 = m.payload_position(np.asarray(problem.x0)[:sym.NQ])
    pg = m.payload_position(np.asarray(problem.xg)[:sym.NQ])
    g = float(problem.scenario.crane_params.gravity)
    return travel_bound(p0, pg, float(problem.scenario.bounds.phi_max_deg), g)
