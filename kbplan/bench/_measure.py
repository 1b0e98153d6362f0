"""What every bench section shares: the shipped scenarios it times, ``Spread`` (a figure
measured several times, printed with its range and the load), ``repeat`` and ``summarize``,
and the machine and load lines."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

STATIC = "scenarios/paper_static_obstacles.yaml"


COMPARISON = "scenarios/paper_ipopt_comparison.yaml"


EXECUTABLE = "scenarios/static_obstacles_executable.yaml"


#: how many times every figure is measured (``KBPLAN_BENCH_REPEATS``; at least 1)
REPEATS = max(1, int(os.environ.get("KBPLAN_BENCH_REPEATS", "5")))


def load_average() -> float:
    """The 1-minute load average (0.0 where the platform has none)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return 0.0


@dataclass(frozen=True)
class Spread:
    """One figure measured several times: the values, the results they came from, and the
    1-minute load average before and after measuring."""

    values: tuple[float, ...]
    results: tuple[object, ...] = ()
    load: tuple[float, float] = (0.0, 0.0)

    @property
    def median(self) -> float:
        return statistics.median(self.values)

    @property
    def min(self) -> float:
        return min(self.values)

    @property
    def max(self) -> float:
        return max(self.values)

    def quartiles(self) -> tuple[float, float]:
        """(first, third) quartile (the median's for a single value)."""
        q1, _, q3 = np.percentile(self.values, [25, 50, 75])
        return float(q1), float(q3)

    def scaled(self, factor: float) -> Spread:
        """The same figure in other units (or per item: ``factor = 1 / items``)."""
        return Spread(tuple(v * factor for v in self.values), self.results, self.load)

    def fmt(self, unit: str = "ms", digits: int = 2, load: bool = True) -> str:
        """``5.17 ms (5.01-5.40, 5 runs, load 1.9)``: the median, the range, how many values,
        the load average while measuring (the larger of before and after). ``unit`` ``ms``
        or ``us`` scales seconds; any other unit prints the values as they are."""
        k = {"ms": 1e3, "us": 1e6}.get(unit, 1.0)
        f = f"{{:.{digits}f}}"
        head = f"{f.format(k * self.median)} {unit}".rstrip()
        if len(self.values) == 1:
            rng = "1 run"
        else:
            rng = (f"{f.format(k * self.min)}-{f.format(k * self.max)}, "
                   f"{len(self.values)} runs")
        tail = f", load {max(self.load):.1f}" if load else ""
        return f"{head} ({rng}{tail})"


def summarize(values: Iterable[float], results: Iterable[object] = (),
              load: tuple[float, float] | None = None) -> Spread:
    """A Spread of values measured elsewhere (e.g. every cycle's solve time)."""
    vals = tuple(float(v) for v in values)
    if not vals:
        raise ValueError("summarize: no values")
    la = load_average()
    return Spread(vals, tuple(results), load if load is not None else (la, la))


def repeat(f: Callable[[], object], n: int | None = None,
           key: Callable[[Any], float] | None = None, warmup: int = 0) -> Spread:
    """Call ``f`` ``n`` times (default ``REPEATS``, after ``warmup`` unmeasured calls). The
    figure of each call is ``key(result)`` (e.g. ``lambda r: r.solve_time_s``), or without
    ``key`` the wall-clock seconds of the call; the results are kept in ``Spread.results``."""
    n = REPEATS if n is None else n
    for _ in range(warmup):
        f()
    load0 = load_average()
    vals, results = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        r = f()
        dt = time.perf_counter() - t0
        vals.append(dt if key is None else float(key(r)))
        results.append(r)
    return Spread(tuple(vals), tuple(results), (load0, load_average()))


def load_line() -> str:
    """``load average 6.40 / 6.96 / 6.32 (1 / 5 / 15 min) on 2 cores``"""
    try:
        la = os.getloadavg()
        return (f"load average {la[0]:.2f} / {la[1]:.2f} / {la[2]:.2f} (1 / 5 / 15 min) "
                f"on {os.cpu_count()} cores")
    except OSError:
        return f"load average unknown, {os.cpu_count()} cores"


def time_per_call(f: Callable[[], object], n: int = 50) -> Spread:
    """Mean seconds per call of ``f`` over ``n`` calls, measured ``REPEATS`` times."""
    f()

    def batch() -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t0) / n

    return repeat(batch, key=float)


def machine_line() -> str:
    """``2026-12-25, Intel(R) Xeon(R) ... (2 cores)``: the date and the CPU model."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {model}, {os.cpu_count()} cores"

