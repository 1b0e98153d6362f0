"""The backends: every one takes a built Problem and returns a Run.

A backend is named ``ddp`` or ``ipopt``, optionally with a variant after a colon:
``ddp:fixed`` (= ``ddp:paper``) / ``ddp:shrink`` / ``ddp:interior`` (barrier schedule) and
``ipopt:dae`` / ``ipopt:dae_index1`` / ``ipopt:baumgarte`` (transcription). Without a
variant the scenario's setting is used.

A new backend is one module with ``solve(problem, variant, progress) -> Run`` and one line in
``BACKENDS``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from kbplan.errors import UsageError
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem
from kbplan.ocp.scenario import Scenario

#: backend name -> (module, allowed variants)
BACKENDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "ddp": ("kbplan.solvers.ddp", ("fixed", "paper", "shrink", "interior")),
    "ipopt": ("kbplan.solvers.ipopt", ("dae", "dae_index1", "baumgarte")),
}


def parse_backend(spec: str) -> tuple[str, str | None]:
    """'ipopt:dae_index1' -> ('ipopt', 'dae_index1'); raises UsageError naming what is allowed."""
    name, _, variant = spec.strip().lower().partition(":")
    if name not in BACKENDS:
        raise UsageError(f"backend {spec!r}: unknown; allowed: "
                          + ", ".join(f"{b}[:{'|'.join(v)}]" for b, (_, v) in BACKENDS.items()))
    variants = BACKENDS[name][1]
    if variant and variant not in variants:
        raise UsageError(f"backend {spec!r}: unknown variant {variant!r}; allowed for {name}: "
                          + ", ".join(variants))
    return name, variant or None


def check_backend(scenario: Scenario, spec: str) -> None:
    """Raise KbplanError naming the conflict when backend ``spec`` cannot solve the scenario's
    problem (e.g. ipopt:dae with first-order hold): each backend module's optional
    ``check(scenario, variant)``, run before anything is built or solved."""
    name, variant = parse_backend(spec)
    check = getattr(importlib.import_module(BACKENDS[name][0]), "check", None)
    if check is not None:
        check(scenario, variant)


def run_backend(problem: Problem, spec: str,
                progress: Callable[[dict], None] | None = None) -> Run:
    """Solve ``problem`` with the backend ``spec``; ``progress`` gets one row per iteration."""
    name, variant = parse_backend(spec)
    module = importlib.import_module(BACKENDS[name][0])
    run = module.solve(problem, variant, progress)
    run.spec = spec.strip().lower()
    return run
