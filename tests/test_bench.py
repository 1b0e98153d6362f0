"""The shared "repeat and summarize" helper of ``make bench`` (no timing is asserted)."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from kbplan import bench


def test_repeat_calls_n_times_after_warmup_and_keeps_results():
    calls = []
    s = bench.repeat(lambda: calls.append(len(calls)) or len(calls), n=7, warmup=2,
                     key=lambda r: 10.0 * r)
    assert len(calls) == 9
    assert s.values == tuple(10.0 * k for k in range(3, 10))
    assert s.results == tuple(range(3, 10))
    assert s.median == 60.0 and s.min == 30.0 and s.max == 90.0


def test_repeat_without_key_measures_wall_time_and_load():
    s = bench.repeat(lambda: sum(range(1000)), n=5)
    assert len(s.values) == 5 and all(v >= 0.0 for v in s.values)
    assert all(r == 499500 for r in s.results)
    assert all(la >= 0.0 for la in s.load)


def test_default_repeats_is_at_least_five():
    assert bench.REPEATS >= 5 or "KBPLAN_BENCH_REPEATS" in __import__("os").environ


def test_summarize_matches_an_independent_median_and_quartiles():
    rng = np.random.default_rng(3)
    vals = rng.exponential(size=12)
    s = bench.summarize(vals)
    assert s.median == pytest.approx(statistics.median(vals))
    q1, q3 = s.quartiles()
    srt = np.sort(vals)
    assert srt[2] <= q1 <= srt[3] and srt[8] <= q3 <= srt[9]
    with pytest.raises(ValueError):
        bench.summarize([])


def test_fmt_prints_median_range_count_and_load_in_the_unit():
    s = bench.Spread((0.004, 0.005, 0.0052, 0.006, 0.0041), load=(1.25, 2.5))
    assert s.fmt() == "5.00 ms (4.00-6.00, 5 runs, load 2.5)"
    assert s.fmt("s", 3, load=False) == "0.005 s (0.004-0.006, 5 runs)"
    assert s.scaled(1e3).fmt("x", 1, load=False) == "5.0 x (4.0-6.0, 5 runs)"
    assert bench.Spread((2.0,)).fmt("s", 1) == "2.0 s (1 run, load 0.0)"


def test_every_section_is_registered_and_an_unknown_one_is_refused(capsys):
    names = {"setup", "ddp", "whole_crane", "solve", "scaling", "ipopt", "mpc", "sweep",
             "executable", "optimum"}
    assert names <= set(bench.SECTIONS)
    assert bench.main(["nonsense"]) == 2
    assert "sections:" in capsys.readouterr().err


def test_planned_rows_are_chosen_by_exit_class_from_the_sweep_table(tmp_path):
    """The sweep bench counts the planned rows of the table it reads back (CSV strings): by
    their exit class, so a planned row with no verify case ("0.0") counts and a row refused by
    the loader or lost with its worker (empty time cells) does not."""
    import csv

    from kbplan.sweep.case import EXIT_CLASSES
    from kbplan.sweep.table import Table

    t = Table(tmp_path / "table.csv", ["case", "backend"])
    for i, cls in enumerate(EXIT_CLASSES):
        row = {"case": f"c{i}", "backend": "ddp", "exit_class": cls}
        if cls in ("solved", "unsolved", "interrupted"):
            row.update(solve_time_s=0.1, verify_time_s=0.0, case_time_s=0.2)
        t.append(row)
    t.close()
    with open(tmp_path / "table.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(EXIT_CLASSES)
    assert all(r["verify_time_s"] for r in rows if r["exit_class"] == "interrupted")
    got = bench.planned_rows(rows)
    assert [r["exit_class"] for r in got] == ["solved", "unsolved"]
    assert all(float(r["verify_time_s"]) == 0.0 for r in got)
