"""Speed figures (``make bench``): prints, does not judge. Targets are in docs/speed.md.

1. The one-time setup, in a fresh cache (a subprocess): model derivation, code generation and
   compilation of the DDP functions.
2. DDP on the obstacle scenario with the paper's fixed barrier: iterations, solve time (median of
   5), time per iteration split into derivatives, backward pass and forward pass.
3. A second ``kbplan solve`` of each shipped scenario, end to end without plots (warm cache);
   then new workspace tasks, each in a new process: plan -> verify timed in the process and
   ``kbplan solve`` as a whole process (``python -m kbplan.bench tasks``).
4. Time per iteration for N = 50, 100, 200, 400 (the same 5 s horizon, dt = 5 / N).
5. Ipopt's setup and solve times beside DDP's, measured in the same run, and the ratio.
6. Sweeps: throughput of ``kbplan sweep`` with 2 Dask workers against one in-process loop over
   the same cases, and the cost per case beyond planning it (``python -m kbplan.bench sweep``
   runs this section alone).
7. Replanning in the loop (``kbplan mpc``, rti, period 0.1 s) on the obstacle scenario with RK4:
   median, p99 and max time per cycle, overruns, beside the offline solve time, with the load.
   ``python -m kbplan.bench mpc`` runs this part alone.
8. DDP on the executable scenario (RK4, first-order hold, rate bounds; target 0.1 s);
   ``python -m kbplan.bench executable`` runs this part alone.

Every figure is repeated (``KBPLAN_BENCH_REPEATS``, default 5) and printed as its median with
the minimum and maximum over the repeats and the 1-minute load average while it was measured
(``repeat`` / ``summarize`` / ``Spread``: use them for new sections too), so a loaded run is
visible. ``python -m kbplan.bench SECTION ...`` runs only the named sections (``SECTIONS``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from kbplan.bench._measure import (
    REPEATS,
    Spread,
    load_average,
    load_line,
    machine_line,
    repeat,
    summarize,
)
from kbplan.bench.constrained import optimum
from kbplan.bench.ddp import (
    ddp_breakdown,
    executable,
    first_setup,
    fresh_tasks,
    ipopt_beside,
    scaling,
    second_solve,
    whole_crane,
)
from kbplan.bench.mpc import mpc_timing
from kbplan.bench.sweep import planned_rows, sweep_throughput

#: the sections of ``make bench`` in order; ``python -m kbplan.bench NAME ...`` runs some
SECTIONS: dict[str, Callable[[], object]] = {
    "setup": first_setup,
    "ddp": ddp_breakdown,
    "whole_crane": whole_crane,
    "solve": second_solve,
    "tasks": fresh_tasks,
    "scaling": scaling,
    "ipopt": ipopt_beside,
    "mpc": mpc_timing,
    "sweep": sweep_throughput,
    "executable": executable,
}
SECTIONS["optimum"] = optimum


def main(argv: list[str] | None = None) -> int:
    names = sys.argv[1:] if argv is None else argv
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"unknown section {unknown[0]!r}; sections: {', '.join(SECTIONS)}",
              file=sys.stderr)
        return 2
    print(f"kbplan bench on {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
          f"{REPEATS} run(s) of every figure (KBPLAN_BENCH_REPEATS), median (min-max); "
          f"{load_line()}")
    for name in names or SECTIONS:
        SECTIONS[name]()
    print(f"done; {load_line()}")
    return 0


__all__ = ["REPEATS", "SECTIONS", "Spread", "load_average", "load_line", "machine_line", "main",
           "planned_rows", "repeat", "summarize"]
