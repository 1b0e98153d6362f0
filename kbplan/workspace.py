"""The workspace benchmark (``make workspace``): tasks across the crane's reachable workspace,
written as a user writes a scenario (the minimal fields over the default profile), planned and
verified on the Dask sweep, and the table: how many plans are feasible, how many keep every
verify case, the time each took, and why the others failed.

:func:`generate_tasks` is the task generator (seeded: the same tasks for the same seed and
count), shared with other benchmarks: each task is the raw mapping of a minimal scenario -
the crane with its payload mass, ``task.start``, ``task.goal``, ``task.horizon`` and the
obstacles - that validates (start and goal reachable at rest within the bounds and clear of
every obstacle). ``python -m kbplan.workspace --help`` for the options.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = ["SHAPES", "TaskSpace", "generate_tasks", "main", "run_workspace", "summarize"]

SHAPES = ("sphere", "box", "cylinder")


@dataclass(frozen=True)
class TaskSpace:
    """Where tasks are drawn from (payload positions in cylinder coordinates about the column).

    The radii and heights span the default crane's reach at rest (its boom extension 0 .. 5 m,
    the outer boom horizontal at rest); a drawn pose the crane cannot hold is drawn again."""

    slew_deg: tuple[float, float] = (30.0, 178.0)  # |slew|, either way (under 180: one way)
    radius_m: tuple[float, float] = (4.5, 11.5)
    height_m: tuple[float, float] = (0.5, 6.0)
    mass_kg: tuple[float, float] = (2000.0, 7000.0)
    obstacles: tuple[int, int] = (0, 3)
    horizon_s: float = 5.0
    mixed_shapes: bool = True  # False: each task's obstacles are all of one shape
    #: None: every task's horizon is horizon_s (as a user copies it from a shipped scenario);
    #: F: F x the task's sway-limited move time (kbplan/ocp/travel.py), up to 0.5 s, at least
    #: horizon_s (as a user who knows how fast the crane can move a load sizes it)
    horizon_factor: float | None = None


def _r(v: float, nd: int = 3) -> float:
    return float(round(float(v), nd))


def _point(a_deg: float, r: float, z: float) -> list[float]:
    a = math.radians(a_deg)
    return [_r(r * math.cos(a)), _r(r * math.sin(a)), _r(z)]


def _obstacle(rng: np.random.Generator, shape: str, at: list[float]) -> dict[str, Any]:
    if shape == "sphere":
        return {"center": at, "radius": _r(rng.uniform(0.4, 0.9), 2)}
    if shape == "box":
        return {"center": at, "size": [_r(rng.uniform(0.6, 1.6), 2) for _ in range(3)],
                "yaw_deg": _r(rng.uniform(0.0, 90.0), 1)}
    return {"center": at, "radius": _r(rng.uniform(0.3, 0.7), 2),
            "height": _r(rng.uniform(1.0, 3.0), 2)}


def _draw_task(rng: np.random.Generator, i: int, space: TaskSpace) -> dict[str, Any]:
    """One task's minimal scenario mapping without obstacles (not yet validated); its path
    (start bearing, slew, radii, heights) in ``_path``."""
    a0 = rng.uniform(-180.0, 180.0)
    slew = rng.uniform(*space.slew_deg) * (1 if rng.random() < 0.5 else -1)
    r0, r1 = rng.uniform(*space.radius_m, size=2)
    z0, z1 = rng.uniform(*space.height_m, size=2)
    mass = round(rng.uniform(*space.mass_kg) / 100.0) * 100.0
    start, goal = _point(a0, r0, z0), _point(a0 + slew, r1, z1)
    horizon = space.horizon_s
    if space.horizon_factor is not None:
        need = space.horizon_factor * move_time_s(start, goal)
        horizon = max(horizon, math.ceil(need / 0.5) * 0.5)
    return {
        "name": f"workspace_{i:03d}",
        "crane": {"preset": "default", "overrides": {"payload": {"mass": mass}}},
        "task": {"start": {"payload": start}, "goal": {"payload": goal},
                 "horizon": horizon},
        "obstacles": {},
        "_path": (a0, slew, r0, r1, z0, z1),
    }


def _draw_obstacles(rng: np.random.Generator, n: int, path: tuple,
                    space: TaskSpace) -> dict[str, list]:
    """``n`` obstacles near the payload's path (a point along the slew, moved up to 1.5 m
    in or out and 1.5 m down or 1 m up), named in file order as a user would."""
    a0, slew, r0, r1, z0, z1 = path
    one = SHAPES[int(rng.integers(len(SHAPES)))]
    drawn: dict[str, list] = {}
    for _ in range(n):
        shape = SHAPES[int(rng.integers(len(SHAPES)))] if space.mixed_shapes else one
        s = rng.uniform(0.25, 0.75)
        at = _point(a0 + s * slew, r0 + s * (r1 - r0) + rng.uniform(-1.5, 1.5),
                    z0 + s * (z1 - z0) + rng.uniform(-1.5, 1.0))
        drawn.setdefault({"box": "boxes"}.get(shape, f"{shape}s"), []).append(
            _obstacle(rng, shape, at))
    out: dict[str, list] = {}
    k = 0
    for key in ("spheres", "boxes", "cylinders"):
        for o in drawn.get(key, []):
            k += 1
            out.setdefault(key, []).append({"name": f"obstacle {k}", **o})
    return out


def generate_tasks(seed: int = 2026, count: int = 60, space: TaskSpace | None = None,
                   max_draws: int = 100000) -> list[dict[str, Any]]:
    """``count`` minimal scenario mappings drawn from ``space`` with ``seed``, each one valid
    (``kbplan validate`` accepts it: start and goal reachable at rest within the bounds,
    clear of every obstacle); drawn again until it is. The same seed and count give the same
    tasks; a larger count starts with the smaller one's tasks."""
    from kbplan.errors import KbplanError
    from kbplan.ocp.scenario import scenario_from_data

    space = space or TaskSpace()
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = []
    draws = 0

    def valid(data: dict[str, Any]) -> bool:
        try:
            scenario_from_data({k: v for k, v in data.items() if k != "_path"}, data["name"])
        except KbplanError:
            return False
        return True

    while len(out) < count:
        draws += 1
        if draws > max_draws:
            raise RuntimeError(f"no valid task in {max_draws} draws: the task space "
                               f"{space} holds too few reachable poses")
        data = _draw_task(rng, len(out), space)
        if not valid(data):
            continue
        # the obstacles drawn again (up to 50 times) until start and goal are clear of them,
        # so the counts are as drawn, not biased to the fewer
        n = int(rng.integers(space.obstacles[0], space.obstacles[1] + 1))
        for _ in range(50 if n else 1):
            data["obstacles"] = _draw_obstacles(rng, n, data["_path"], space)
            if not n or valid(data):
                break
        else:
            continue
        data.pop("_path")
        out.append(data)
    return out


def move_time_s(start: list[float], goal: list[float]) -> float:
    """The sway-limited move time (kbplan/ocp/travel.py) of a payload move under the default
    profile's sway bound, s."""
    from kbplan.ocp.profiles import PROFILES
    from kbplan.ocp.travel import travel_bound

    phi = float(PROFILES["executable"]["bounds"]["phi_max_deg"])
    return travel_bound(start, goal, phi).time_s


def horizon_ratio(data: dict[str, Any]) -> float:
    """A task's horizon over its sway-limited move time."""
    t = data["task"]
    need = move_time_s(t["start"]["payload"], t["goal"]["payload"])
    return math.inf if need <= 0 else float(t["horizon"]) / need


def task_slew_deg(data: dict[str, Any]) -> float:
    """The slew a task asks for (the short way, as the planner takes it), deg."""
    (x0, y0, _), (x1, y1, _) = data["task"]["start"]["payload"], data["task"]["goal"]["payload"]
    d = math.degrees(math.atan2(y1, x1) - math.atan2(y0, x0))
    return (d + 180.0) % 360.0 - 180.0


def write_tasks(tasks: list[dict[str, Any]], folder: Path) -> list[Path]:
    """Each task as the scenario file a user would write (``folder/<name>.yaml``)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for t in tasks:
        p = folder / f"{t['name']}.yaml"
        p.write_text(yaml.safe_dump(t, sort_keys=False, default_flow_style=None, width=100))
        paths.append(p)
    return paths


def _reasons(h5: Path) -> list[str]:
    """What failed in a case's result file, one ``case: constraint`` label per failure."""
    import h5py

    from kbplan.verdict import parse

    out: list[str] = []
    with h5py.File(h5, "r") as f:
        for run in f.attrs.get("runs", []):
            run = run.decode() if isinstance(run, bytes) else str(run)
            g = f[run]
            status = str(g.attrs.get("status", ""))
            if status != "converged":
                out.append(f"plan: not converged ({status})")
            for v in g.attrs.get("violations", []):
                out.append(f"plan: {parse('plan', _text(v)).kind}")
            for name, s in g.get("simulations", {}).items():
                fs = [parse(name, _text(v)) for v in s.attrs.get("violations", [])]
                if fs:
                    out.append(f"{name}: {_primary(fs)}")
    return out


#: the first of these a failed case shows is its reason (a diverging motion shows them all)
_ORDER = ("diverged", "stroke", "force", "rate", "sway", "clearance", "ground", "goal",
          "final_sway", "other")


def _primary(fs: list) -> str:
    """One failed case's reason: diverged (not finite, or swaying past 60 deg), else the
    first constraint of ``_ORDER`` it broke."""
    if any(f.kind == "diverged" or (f.kind == "sway" and f.excess > 50.0) for f in fs):
        return "diverged"
    return min((f.kind for f in fs), key=lambda k: _ORDER.index(k) if k in _ORDER else 99)


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


#: the issue's target for a task's solve + verify, s (its median): the summary counts the
#: tasks within it
TARGET_S = 2.0


@dataclass
class Summary:
    total: int
    planned: int  # converged and every hard constraint of the plan kept
    kept: int  # ... and every verify case kept (exit 0)
    invalid: int
    times: list[float]  # solve + verify, s, per planned case
    reasons: Counter
    cases_failing: Counter  # verify case name -> tasks where it failed
    cpu: list[float] = field(default_factory=list)  # the whole case's CPU time, s
    #: horizon / sway-limited move time class -> [kept, tasks]
    by_ratio: dict[str, list[int]] = field(default_factory=dict)
    #: tasks whose tracker failed a case and were executed with MPC (robust.fallback), and
    #: of those the ones MPC kept every case of
    mpc: list[int] = field(default_factory=lambda: [0, 0])

    def lines(self) -> list[str]:
        med = statistics.median(self.times) if self.times else float("nan")
        mx = max(self.times) if self.times else float("nan")
        pct = 100.0 * self.kept / self.total if self.total else 0.0
        out = [f"tasks                              {self.total}",
               f"planned feasible                   {self.planned} of {self.total}",
               f"every verify case kept (exit 0)    {self.kept} of {self.total} ({pct:.0f} %)",
               f"invalid or error                   {self.invalid}",
               f"solve + verify [s], median / max   {med:.2f} / {mx:.2f}"]
        if self.times:
            within = sum(t <= TARGET_S for t in self.times)
            out.append(f"solve + verify <= {TARGET_S:g} s (target)     {within} of "
                       f"{len(self.times)}")
        if self.cpu:
            out.append(f"CPU per case [s], median / max     {statistics.median(self.cpu):.2f} / "
                       f"{max(self.cpu):.2f}")
        if self.mpc[0]:
            out.append(f"executed with MPC (fallback)       {self.mpc[0]}, of which kept "
                       f"{self.mpc[1]}")
        if self.by_ratio:
            out.append("kept, by horizon / sway-limited move time: " + ", ".join(
                f"{k} {v[0]} of {v[1]}" for k, v in self.by_ratio.items() if v[1]))
        if self.cases_failing:
            out.append("verify cases failed (tasks): " + ", ".join(
                f"{k} {v}" for k, v in self.cases_failing.most_common()))
        if self.reasons:
            out.append("failure reasons (count):")
            out += [f"  {v:3d}  {k}" for k, v in self.reasons.most_common()]
        return out


def summarize(rows: list[dict[str, Any]], out: Path) -> Summary:
    """The benchmark's figures from the sweep's rows (and its case files, for the reasons)."""
    planned = kept = invalid = 0
    times: list[float] = []
    cpu: list[float] = []
    reasons: Counter = Counter()
    failing: Counter = Counter()
    by_ratio = {k: [0, 0] for k in RATIO_CLASSES}
    mpc = [0, 0]
    for r in rows:
        cls = r.get("exit_class")
        if cls in ("invalid", "error", "lost"):
            invalid += 1
            reasons[f"{cls}: {str(r.get('error', ''))[:60]}"] += 1
            continue
        if str(r.get("status")) == "converged" and _true(r.get("feasible")):
            planned += 1
        kept += cls == "solved"
        if _float(r.get("metric_mpc_fallback")) == 1.0:
            mpc[0] += 1
            mpc[1] += cls == "solved" and _float(r.get("metric_mpc_fallback_kept")) == 1.0
        q = _float(r.get("horizon_ratio"))
        if not math.isnan(q):
            c = by_ratio[ratio_class(q)]
            c[0] += cls == "solved"
            c[1] += 1
        t = _float(r.get("backend_time_s")) + _float(r.get("execute_time_s"))
        if math.isfinite(t):
            times.append(t)
        if math.isfinite(_float(r.get("case_cpu_s"))):
            cpu.append(_float(r.get("case_cpu_s")))
        for k, v in r.items():
            if k.startswith("exec_") and k.endswith("_feasible") and not _true(v):
                failing[k[5:-9]] += 1
        if cls != "solved" and r.get("file"):
            reasons.update(set(_reasons(out / str(r["file"]))))
    return Summary(len(rows), planned, kept, invalid, times, reasons, failing, cpu,
                   {k: v for k, v in by_ratio.items() if v[1]}, mpc)


#: the classes of horizon / sway-limited move time the summary counts
RATIO_CLASSES = ("< 1", "1 - 1.25", "1.25 - 1.5", ">= 1.5")


def ratio_class(q: float) -> str:
    """The class of a task's horizon / sway-limited move time."""
    return RATIO_CLASSES[int(np.searchsorted([1.0, 1.25, 1.5], q, side="right"))]


def _true(v: Any) -> bool:
    return v is True or str(v).lower() == "true"


def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def run_workspace(seed: int, count: int, workers: int | None, out: Path,
                  space: TaskSpace | None = None, backend: str = "ddp",
                  log: Any = print) -> Summary:
    """Generate, write, plan and verify the tasks on the Dask sweep; the summary."""
    from kbplan.ocp.scenario import load_scenario
    from kbplan.sweep.runner import run_sweep
    from kbplan.sweep.spec import Case, Sweep, scenario_hash
    from kbplan.sweep.table import Table

    space = space or TaskSpace()
    t0 = time.perf_counter()
    tasks = generate_tasks(seed, count, space)
    paths = write_tasks(tasks, out / "scenarios")
    log(f"{len(tasks)} tasks (seed {seed}) written to {out / 'scenarios'} in "
        f"{time.perf_counter() - t0:.1f} s")
    cases = []
    for i, (t, p) in enumerate(zip(tasks, paths, strict=True)):
        text = load_scenario(p).to_yaml()
        n_obs = sum(len(v) for v in t["obstacles"].values())
        cases.append(Case(i, {"slew_deg": _r(task_slew_deg(t), 1),
                              "mass_t": t["crane"]["overrides"]["payload"]["mass"] / 1e3,
                              "obstacles": n_obs, "horizon_s": float(t["task"]["horizon"]),
                              "horizon_ratio": _r(horizon_ratio(t), 3)},
                          [], text, scenario_hash(text)))
    spec = out / "workspace.yaml"
    spec.write_text(yaml.safe_dump({"seed": seed, "count": count, "backend": backend,
                                    "space": {k: list(v) if isinstance(v, tuple) else v
                                              for k, v in space.__dict__.items()}},
                                   sort_keys=False))
    sweep = Sweep(f"workspace_{seed}", spec, paths[0], [backend],
                  ["slew_deg", "mass_t", "obstacles", "horizon_s", "horizon_ratio"], cases)
    import kbplan.sweep.runner as runner
    from kbplan import codegen

    if codegen.compiler() is None:  # KBPLAN_NO_COMPILE: a warm-up would compile nothing
        runner._warm_many, runner._warm_on_workers = (lambda reps: 0), (lambda c, reps: None)
        log("no compiler (KBPLAN_NO_COMPILE): CasADi's virtual machine, no warm-up")
    rep = run_sweep(sweep, out, workers=workers, log=log,
                    progress=lambda row, c: log(
                        f"[{c.done}/{c.total}] case {row['case']}: {row.get('exit_class')} "
                        f"({_float(row.get('case_time_s')):.1f} s)"))
    log(f"sweep: {rep.wall_s:.0f} s wall, warm-up {rep.warm_s:.0f} s ({rep.warm_compiled} "
        f"librar{'y' if rep.warm_compiled == 1 else 'ies'} compiled), {rep.workers} worker(s)")
    table = Table(rep.table, sweep.fields)
    hashes = {c.hash for c in cases}
    rows = [r for r in table.rows if r.get("hash") in hashes]
    return summarize(rows, out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kbplan.workspace", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--seed", type=int, default=2026, help="task generator seed (2026)")
    p.add_argument("--count", type=int, default=60, help="number of tasks (60)")
    p.add_argument("--workers", type=int, default=None,
                   help="Dask workers (default: one per core; 0: in this process)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder (default results/workspace/seed<SEED>_n<COUNT>)")
    p.add_argument("--one-shape", action="store_true",
                   help="each task's obstacles all of one shape (fewer kinds of compiled "
                   "library)")
    p.add_argument("--backend", default="ddp", help="ddp (default) or ipopt")
    p.add_argument("--horizon-factor", type=float, default=None, metavar="F",
                   help="each task's horizon F x its sway-limited move time (at least 5 s); "
                   "default: 5 s for every task")
    a = p.parse_args(argv)
    if a.count < 1:
        p.error(f"--count {a.count}: at least 1")
    if a.horizon_factor is not None and not a.horizon_factor > 0:
        p.error(f"--horizon-factor {a.horizon_factor:g}: a positive number")
    tail = "" if a.horizon_factor is None else f"_h{a.horizon_factor:g}"
    out = a.out or Path("results") / "workspace" / f"seed{a.seed}_n{a.count}{tail}"
    s = run_workspace(a.seed, a.count, a.workers, out,
                      TaskSpace(mixed_shapes=not a.one_shape,
                                horizon_factor=a.horizon_factor), a.backend)
    print("\n".join(s.lines()))
    return 0 if s.kept == s.total else 3


if __name__ == "__main__":
    sys.exit(main())
