"""Measure the robust methods of docs/robust.md on a seeded set of varied tasks.

Each task is scenarios/static_obstacles_executable.yaml with only the start, the goal, the
payload mass and the spheres changed, as a user would copy it: slews of 30-170 deg both ways
(start and goal on the same side of the +-180 deg line), radii 6.5-9.5 m, heights 2-4.5 m,
2-7 t, 2 or 3 spheres near the path (the obstacle counts of the shipped scenarios, so the
compiled cost code is reused). Per task it plans once with the scenario's margins and
verifies the plan with the earlier tracking law (``old``: position weight 1e6, no integral)
and the shipped one (``fixed``), then runs the tighten loop (``tighten``, 3 rounds).

    python tools/robust_tasks.py --tasks 24 --seed 7 > robust.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]


def make_task(rng: np.random.Generator, i: int, stroke_m: float | None = None) -> dict:
    base = yaml.safe_load((ROOT / "scenarios" / "static_obstacles_executable.yaml").read_text())
    if stroke_m is not None:
        base["margins"]["stroke_m"] = stroke_m
    while True:
        slew = math.radians(rng.uniform(30, 170)) * rng.choice([-1, 1])
        a0 = rng.uniform(-math.pi + 0.05, math.pi - 0.05)
        a1 = a0 + slew
        if -math.pi + 0.05 < a1 < math.pi - 0.05:
            break
    r0, r1 = rng.uniform(6.5, 9.5, 2)
    z0, z1 = rng.uniform(2.0, 4.5, 2)
    mass = float(rng.uniform(2000, 7000))
    p0 = [r0 * math.cos(a0), r0 * math.sin(a0), z0]
    p1 = [r1 * math.cos(a1), r1 * math.sin(a1), z1]
    spheres = []
    for j in range(int(rng.integers(2, 4))):
        f = rng.uniform(0.25, 0.75)
        a, r, z = a0 + f * slew, r0 + f * (r1 - r0), z0 + f * (z1 - z0)
        rad = float(rng.uniform(0.4, 0.8))
        # beside or above the straight path: the path must bend round it, not be blocked
        off = rng.choice(["out", "in", "up"])
        if off == "out":
            r += rad + rng.uniform(0.4, 1.0)
        elif off == "in":
            r -= rad + rng.uniform(0.4, 1.0)
        else:
            z += rad + rng.uniform(0.6, 1.2)
        spheres.append({"name": f"obstacle {j + 1}",
                        "center": [round(r * math.cos(a), 4), round(r * math.sin(a), 4),
                                   round(z, 4)], "radius": round(rad, 3)})
    base["name"] = f"task{i:02d}"
    base["crane"]["overrides"]["payload"]["mass"] = round(mass, 1)
    base["task"]["start"] = {"payload": [round(v, 4) for v in p0]}
    base["task"]["goal"] = {"payload": [round(v, 4) for v in p1]}
    base["obstacles"]["spheres"] = spheres
    return base


def summary(sims) -> dict:
    return {s.name: (s.violations[0] if s.violations else "ok") for s in sims}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--stroke-m", type=float, default=None,
                    help="margins.stroke_m of every task (default: the scenario's)")
    ap.add_argument("--methods", default="old,fixed,tighten",
                    help="of old, fixed, tighten, headroom")
    args = ap.parse_args()
    import kbplan.sim.lqr as lqr
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import scenario_from_data
    from kbplan.sim.robust import plan_headroom, plan_robust
    from kbplan.sim.verify import run_verify, verified
    from kbplan.solvers import run_backend

    rng = np.random.default_rng(args.seed)
    tasks = [make_task(rng, i, args.stroke_m) for i in range(args.tasks)]
    for i, data in enumerate(tasks[args.first:], start=args.first):
        row: dict = {"task": i, "mass": data["crane"]["overrides"]["payload"]["mass"],
                     "start": data["task"]["start"]["payload"],
                     "goal": data["task"]["goal"]["payload"],
                     "spheres": len(data["obstacles"]["spheres"])}
        try:
            pb = build_problem(scenario_from_data(data, f"<task {i}>"))
            t0, c0 = time.perf_counter(), time.process_time()
            run = run_backend(pb, "ddp")
            row["solve_s"] = time.perf_counter() - t0
            row["solve_cpu_s"] = time.process_time() - c0
            row["plan_ok"] = run.ok
            row["plan_violations"] = run.violations[:2]
            t1, c1 = time.perf_counter(), time.process_time()
            sims = run_verify(run, pb)
            row["verify_s"] = time.perf_counter() - t1
            row["verify_cpu_s"] = time.process_time() - c1
            row["fixed"] = verified(run, sims)
            row["fixed_cases"] = summary(sims)
            methods = args.methods.split(",")
            if "old" in methods:
                base = lqr.TRACK_Q_POS, lqr.TRACK_Q_I
                lqr.TRACK_Q_POS, lqr.TRACK_Q_I = 1e6, 0.0
                try:
                    old = run_verify(run, pb)
                finally:
                    lqr.TRACK_Q_POS, lqr.TRACK_Q_I = base
                row["old"] = verified(run, old)
                row["old_cases"] = summary(old)
            for m in ("tighten", "headroom"):
                if m not in methods:
                    continue
                t2, c2 = time.perf_counter(), time.process_time()
                rr, _, rs, rounds = (plan_robust(pb, lambda p: run_backend(p, "ddp"), 3)
                                     if m == "tighten"
                                     else plan_headroom(pb, lambda p: run_backend(p, "ddp")))
                row[f"{m}_s"] = time.perf_counter() - t2
                row[f"{m}_cpu_s"] = time.process_time() - c2
                row[m] = verified(rr, rs)
                row[f"{m}_rounds"] = len(rounds) - 1
                row[f"{m}_report"] = [r.describe(k) for k, r in enumerate(rounds)]
                row[f"{m}_cases"] = summary(rs)
        except Exception as err:  # a task the tool cannot build or solve: reported, not fatal
            row["error"] = f"{type(err).__name__}: {err}"
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
