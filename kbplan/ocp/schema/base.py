"""What every block of the scenario schema shares: strict models, vectors, ranges."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict

from kbplan.crane.params import Real

Vec3 = tuple[Real, Real, Real]
Range = tuple[Real, Real]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def short_repr(v: Any) -> str:
    """``repr(v)`` cut to 60 characters, for messages."""
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."
