"""What every block of the scenario schema shares: strict models, vectors, ranges."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict

from kbplan.crane.params import Number, Real

#: how far from the crane a point of the scene may lie, m: a site, not a continent (a
#: coordinate past it is a typo, and its square would overflow the clearance checks)
SITE_M = 1.0e4
Coord = Number(ge=-SITE_M, le=SITE_M)
Vec3 = tuple[Coord, Coord, Coord]
Range = tuple[Real, Real]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def short_repr(v: Any) -> str:
    """``repr(v)`` cut to 60 characters, for messages."""
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."
