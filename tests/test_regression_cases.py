"""The regression suite (``scenarios/suites/ci.yaml``) against ``results/baselines/``, a test
per case: what ``kbplan regress`` prints, run inside pytest so that its cases share the two
worker processes of ``make test`` with the rest of the suite instead of running before it on
one core. A failing case shows its table (metric, baseline, now, change, tolerance). The
cases marked ``slow: true`` in the suite are slow here too (``make test-all``); ``make
regress`` runs every case from the command line.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from rich.console import Console

from kbplan.regress import check_case, load_suite

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "scenarios" / "suites" / "ci.yaml"
BASELINES = ROOT / "results" / "baselines"

CASES = [pytest.param(c, id=c.id, marks=[pytest.mark.baseline]
                      + ([pytest.mark.slow] if c.slow else []))
         for c in load_suite(SUITE)]


@pytest.mark.parametrize("case", CASES)
def test_case_is_within_tolerance_of_its_baseline(case) -> None:  # noqa: ANN001
    console = Console(record=True, width=120, color_system=None, file=io.StringIO())
    ok = check_case(case, BASELINES, console)
    assert ok, "\n" + console.export_text()


def test_every_case_has_a_baseline_and_every_baseline_a_case() -> None:
    """A renamed case or a stale baseline file is found before any case runs."""
    ids = {c.values[0].id for c in CASES}
    stored = {p.stem for p in BASELINES.glob("*.json")}
    assert ids == stored, (sorted(ids - stored), sorted(stored - ids))
