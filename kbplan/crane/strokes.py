"""Where a cylinder's stroke bounds let its boom angle go: the dead points.

A cylinder's pin-to-pin length is largest where its pins line up (a dead point); past it the
length falls again, so a stroke bound below that length splits the boom angle into separate
intervals, and a crane on one cannot reach the other without its cylinder passing the dead
point, which the stroke does not allow. The inner cylinder's stroke d6 is a function of
theta2 alone, the outer's d8 of theta3 alone (``CraneModel.cylinder_coordinates``).
``kbplan.ocp.constraints.branch_bounds`` keeps a plan on its start's interval."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from kbplan.crane.model import CraneModel

#: the scans below, by the crane's numbers and the scan's arguments: they take tens of ms,
#: and a task builds its problem once per robust round and horizon trial, always from the
#: same start
_STROKE_SCANS: dict[tuple, object] = {}
#: the scans' step, rad
STEP = math.radians(0.25)


def stroke(model: CraneModel, cylinder: str, a: float) -> float:
    """The stroke d6 (theta2 = a) or d8 (theta3 = a), m."""
    _, d6, _, d8 = (model.cylinder_coordinates(a, 0.0) if cylinder == "d6"
                    else model.cylinder_coordinates(0.0, a))
    return d6 if cylinder == "d6" else d8


def _scan(model: CraneModel, key: tuple, scan: Callable[[], object]) -> object:
    """``scan()`` once per process for this crane's numbers and ``key``."""
    full = (tuple(model.p), *key)
    if full not in _STROKE_SCANS:
        if len(_STROKE_SCANS) >= 4096:  # a long sweep meets many starts: start afresh
            _STROKE_SCANS.clear()
        _STROKE_SCANS[full] = scan()
    return _STROKE_SCANS[full]


def stroke_angle_range(model: CraneModel, cylinder: str, lo: float, hi: float,
                       at: float) -> tuple[float, float] | None:
    """The interval (rad) of the boom angle a cylinder moves - theta2 for the inner cylinder
    (``"d6"``), theta3 for the outer (``"d8"``) - around ``at`` within which its stroke stays
    in [lo, hi]: the side of the cylinder's dead points the crane is on. None when ``at`` is
    outside [lo, hi], or the stroke stays within it all the way round."""
    if cylinder not in ("d6", "d8"):
        raise ValueError(f"cylinder {cylinder!r}: allowed d6, d8")

    def inside(a: float) -> bool:
        return lo <= stroke(model, cylinder, a) <= hi

    def scan() -> tuple[float, float] | None:
        if not inside(at):
            return None
        ends = []
        for sign in (-1.0, 1.0):
            a = at
            while inside(a + sign * STEP):
                a += sign * STEP
                if abs(a - at) >= 2 * math.pi:
                    return None  # within the bounds all the way round
            b = a + sign * STEP  # a inside, b outside: bisect to 1e-12 rad
            for _ in range(60):
                m = 0.5 * (a + b)
                a, b = (m, b) if inside(m) else (a, m)
            ends.append(a)
        return ends[0], ends[1]

    return _scan(model, ("range", cylinder, lo, hi, at), scan)  # type: ignore[return-value]


def stroke_reenters(model: CraneModel, cylinder: str, lo: float, hi: float, end: float,
                    sign: float, within: float) -> bool:
    """Whether past ``end`` (an end of ``stroke_angle_range``), going on in the direction
    ``sign``, the stroke is back in [lo, hi] within ``within`` rad: another interval a motion
    could jump to (sampled every ``STEP``)."""
    return _scan(model, ("reenters", cylinder, lo, hi, end, sign, within), lambda: any(
        lo <= stroke(model, cylinder, end + sign * k * STEP) <= hi
        for k in range(2, int(within / STEP) + 1)))  # type: ignore[return-value]
