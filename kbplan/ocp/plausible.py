"""Warnings about a valid scenario whose numbers look like a slip (a unit, most often): the
scenario loads and plans as written, the command line prints these beside it."""

from __future__ import annotations

from typing import Any

#: a payload lighter than this is most likely a mass given in tonnes (units are SI: kg)
LIGHT_PAYLOAD_KG = 50.0


def plausibility_warnings(sc: Any) -> list[str]:
    """Fields of the scenario ``sc`` whose values are allowed but unlikely meant."""
    out = []
    m = sc.crane_params.payload.mass
    if m < LIGHT_PAYLOAD_KG:
        out.append(f"crane payload mass {m:g} kg: lighter than {LIGHT_PAYLOAD_KG:g} kg; masses "
                   f"are in kg (for {m:g} t write {m * 1000:g})")
    return out
