"""The HDF5 result file (format: docs/result-file.md).

A ``Result`` holds one scenario and one or more ``Run``s (one per backend, see
:mod:`kbplan.ocp.evaluate`). Files are written to a temporary name beside the target
and renamed, so a crash never leaves a half-written file under the final name.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import h5py
import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.model import POINT_NAMES
from kbplan.errors import KbplanError
from kbplan.formats import FORMAT, FORMAT_VERSION
from kbplan.io.h5write import Attrs, dataset, strings
from kbplan.ocp.evaluate import Run
from kbplan.ocp.problem import Problem
from kbplan.ocp.verify import PartClearance
from kbplan.sim.execute import Simulation
from kbplan.sim.mpc import MPCRun
from kbplan.version import __version__


@dataclass
class Result:
    scenario_name: str
    scenario_yaml: str
    runs: list[Run]
    obstacles: dict[str, np.ndarray]  # center (n, 3), radius (n,), avoid (bool as 0/1)
    limits: dict[str, np.ndarray]  # phi_max_rad, u_min, u_max, d_safe, goal, start, strokes
    obstacle_names: list[str] = field(default_factory=list)
    created: str = ""
    versions: dict[str, str] = field(default_factory=dict)

    def run(self, name: str) -> Run:
        for r in self.runs:
            if r.name == name:
                return r
        raise KeyError(name)


def kept_pairs(result: Result) -> dict[str, set[str]]:
    """Obstacle name -> the crane parts the plan keeps clear of it (from the stored scenario);
    a part not listed for an obstacle is only reported against it. {} for a file whose
    scenario no longer loads."""
    return {k: set(v) for k, v in _kept_of(result.scenario_yaml).items()}


@lru_cache(maxsize=8)
def _kept_of(scenario_yaml: str) -> dict[str, frozenset[str]]:
    """:func:`kept_pairs` of a scenario's text, validated once per text in a process (the
    summary, the tables and the file each ask; a validation checks the poses' clearances)."""
    from kbplan.ocp.constraints import obstacles
    from kbplan.ocp.scenario import loads_scenario

    try:
        sc = loads_scenario(scenario_yaml)
        return {o.name: frozenset(o.kept) if o.avoided else frozenset()
                for o in obstacles(sc)}
    except Exception:  # noqa: BLE001  (an old file: nothing known as avoided)
        return {}


def versions() -> dict[str, str]:
    import casadi
    import h5py as _h5

    return {"kbplan_version": __version__, "casadi_version": casadi.__version__,
            "numpy_version": np.__version__, "h5py_version": _h5.__version__,
            "python_version": platform.python_version()}


def make_result(problem: Problem, runs: list[Run], scenario_yaml: str | None = None) -> Result:
    """The result of ``runs`` on ``problem``; ``scenario_yaml`` the scenario's resolved text
    when the caller has it (a sweep case is run from ``Scenario.to_yaml()`` text, which loads
    and dumps to itself), else made here."""
    sc = problem.scenario
    names: dict[str, int] = {}
    for r in runs:
        base = (r.spec or r.backend).replace(":", "_")
        n = names.get(base, 0)
        names[base] = n + 1
        r.name = base if n == 0 else f"{base}_{n + 1}"
    obs = problem.obstacles
    b = sc.bounds
    m = problem.model
    return Result(
        scenario_name=sc.name,
        scenario_yaml=sc.to_yaml() if scenario_yaml is None else scenario_yaml,
        runs=runs,
        obstacles={"center": np.array([o.shape.anchor for o in obs]).reshape(-1, 3),
                   "radius": np.array([getattr(o.shape, "radius", np.nan) for o in obs],
                                      dtype=float),
                   "avoid": np.array([o.avoided for o in obs], dtype=bool),
                   "kind": strings(o.shape.kind for o in obs)},
        limits={"phi_max_rad": np.array(math.radians(b.phi_max_deg)),
                "u_min": np.array(b.u_min, dtype=float), "u_max": np.array(b.u_max, dtype=float),
                "d_safe": np.array(sc.obstacles.d_safe),
                "goal": m.payload_position(problem.xg[sym.Q_PART]),
                "start": m.payload_position(problem.x0[sym.Q_PART]),
                "strokes": np.array([b.d4, b.d6, b.d8], dtype=float)},
        obstacle_names=[o.name for o in obs],
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        versions=versions(),
    )


_UNITS = {"t": "s", "payload": "m", "constraint_violation": "m", "clearance": "m",
          "crane_points": "m"}
XYZ = ("x", "y", "z")
#: rows of limits/strokes
STROKE_NAMES = ("d4", "d6", "d8")
#: the coordinate frame of every position in the file (root attribute ``frame``)
FRAME = ("world frame, m: origin at the foot of the slewing column, z up (against gravity), x and "
         "y horizontal; the column slews by theta1 about z from the x axis, so a boom at theta1 "
         "points along (cos theta1, sin theta1, 0)")
#: history columns that carry a unit (the others are dimensionless)
HISTORY_UNITS = {"max_phi": "m", "time_s": "s"}


def gain_units() -> np.ndarray:
    """(4, 20) units of the feedback gains K[k, i, j] = d u_i / d x_j (control unit per state
    unit), e.g. 'N m/rad' for the slew torque against theta1."""
    return np.array([[f"{u}/({x})" if "/" in x else f"{u}/{x}" for x in sym.X_UNITS]
                     for u in sym.U_UNITS])


def check_writable(path: Path) -> None:
    """Fail early (before any solving) when ``path`` cannot be written."""
    path = Path(path)
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise KbplanError(f"{path}: cannot create the folder {parent} ({err.strerror})") from None
    if path.is_dir():
        raise KbplanError(f"{path}: is a folder; give a file name ending in .h5")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise KbplanError(f"{path}: not writable")


def figures_dir(path: str | Path) -> Path:
    """The figure folder of a result file: ``<stem>_figures`` beside it."""
    path = Path(path)
    return path.parent / f"{path.stem}_figures"


def free_path(path: str | Path) -> Path:
    """``path`` if neither it nor its figure folder exists, else the first free
    ``<stem>_2<suffix>``, ``<stem>_3<suffix>``, ... (a result is never overwritten unasked)."""
    path = Path(path)
    cand, n = path, 1
    while cand.exists() or figures_dir(cand).exists():
        n += 1
        cand = path.with_name(f"{path.stem}_{n}{path.suffix}")
    return cand


def write_result(result: Result, path: str | Path) -> Path:
    """Write atomically: a temporary file beside ``path``, then a rename."""
    path = Path(path)
    check_writable(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            _write(f, result)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; a result is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def result_bytes(result: Result) -> bytes:
    """The bytes of the result file :func:`write_result` writes (the same groups, datasets and
    attributes), made in memory (HDF5's core driver, no file on disk): a sweep case sends
    them to the machine that keeps the table."""
    name = f"kbplan-result-{os.getpid()}-{id(result)}.h5"  # a name HDF5 knows it by, no file
    with h5py.File(name, "w", driver="core", backing_store=False) as f:
        _write(f, result)
        f.flush()
        return f.id.get_file_image()


def _write(f: h5py.File, res: Result) -> None:
    a = Attrs(f, new=True)
    a["format"] = FORMAT
    a["format_version"] = FORMAT_VERSION
    a["created"] = res.created
    a["scenario_name"] = res.scenario_name
    a["scenario_yaml"] = res.scenario_yaml
    a.update(res.versions)
    obstacle_names = strings(res.obstacle_names)
    a["obstacle_names"] = obstacle_names
    a["runs"] = strings(r.name for r in res.runs)
    a["frame"] = FRAME
    _write_obstacles(f, res, obstacle_names)
    _write_limits(f, res)
    for r in res.runs:
        _write_run(f.create_group(r.name), r, obstacle_names)


def _write_obstacles(f: h5py.File, res: Result, obstacle_names: np.ndarray) -> None:
    og = f.create_group("obstacles")
    for k, v in res.obstacles.items():
        units = "m" if k in ("center", "radius") else "1"
        if k == "center":
            dataset(og, k, v, units=units, names=strings(XYZ), row_names=obstacle_names,
                     description="each obstacle's anchor at t = 0 (a sphere's, box's or "
                     "cylinder's centre, a point of a half-space's plane); the full shapes "
                     "and motions are in scenario_yaml")
        elif k == "radius":
            dataset(og, k, v, units=units, names=obstacle_names,
                     description="spheres and cylinders; NaN for other shapes")
        else:
            dataset(og, k, v, units=units, names=obstacle_names)


def _write_limits(f: h5py.File, res: Result) -> None:
    lg = f.create_group("limits")
    for k, v in res.limits.items():
        if k in ("u_min", "u_max"):
            dataset(lg, k, v, units=strings(sym.U_UNITS), names=strings(sym.U_NAMES))
        elif k in ("start", "goal"):
            dataset(lg, k, v, units="m", names=strings(XYZ),
                     description=f"payload position at the {k}, {FRAME}")
        elif k == "strokes":
            dataset(lg, k, v, units="m", names=strings(("min", "max")),
                     row_names=strings(STROKE_NAMES),
                     description="bounds of the strokes d4 (extension), d6, d8 (cylinders)")
        else:
            dataset(lg, k, v, units={"phi_max_rad": "rad"}.get(k, "m"))


def _write_run(g: h5py.Group, r: Run, obstacle_names: np.ndarray) -> None:
    """One run's group: its attributes, metrics, trajectories, gains and history."""
    ga = Attrs(g, new=True)
    for k in ("backend", "spec", "formulation", "status", "message", "iterations",
              "solve_time_s", "setup_time_s", "cost"):
        ga[k] = getattr(r, k)
    ga["violations"] = np.array(r.violations, dtype=h5py.string_dtype())
    # the slew planned (task.slew): theta1 at the end minus at the start, deg, signed
    ga["slew_deg"] = float(np.degrees(r.x[-1, 0] - r.x[0, 0]))
    ga.update({f"metric_{k}": v for k, v in r.metrics.items()})
    dataset(g, "t", r.t, units=_UNITS["t"])
    dataset(g, "payload", r.payload, units=_UNITS["payload"], names=strings(XYZ))
    dataset(g, "constraint_violation", r.constraint_violation,
             units=_UNITS["constraint_violation"])
    dataset(g, "clearance", r.clearance, units=_UNITS["clearance"],
             names=obstacle_names, description="payload ball to each obstacle's surface "
             "at the nodes, m (the planner's clearance function)")
    dataset(g, "crane_points", r.crane_points, units=_UNITS["crane_points"],
             row_names=strings(POINT_NAMES),  # axis 1: the points
             names=strings(XYZ))  # axis 2: coordinates
    if r.clearance_parts is not None:
        _write_part_clearance(g, r.clearance_parts, "the motion resampled every 10 ms (q "
                              "interpolated linearly between the nodes)")
    dataset(g, "x", r.x, names=strings(sym.X_NAMES), units=strings(sym.X_UNITS))
    dataset(g, "u", r.u, names=strings(sym.U_NAMES), units=strings(sym.U_UNITS),
             hold=r.hold)
    if r.gains is not None:
        dataset(g, "gains", r.gains,
                 units=gain_units().astype(object).astype(h5py.string_dtype()),
                 row_names=strings(sym.U_NAMES), names=strings(sym.X_NAMES),
                 description="K[k, i, j] = d u_i / d x_j at step k, physical units: "
                 "u_k = u_plan_k + K_k (x_k - x_plan_k)")
    if r.goal_lam is not None:
        dataset(g, "goal_multipliers", r.goal_lam, rho=r.goal_rho,
                description="the goal rows' multipliers at the plan (task.goal_constraint: "
                "lam + rho c of the augmented Lagrangian) and, as rho, its last penalty; "
                "kbplan mpc's goal holds the goal with them")
    h = g.create_group("history")
    for k, v in r.history.items():
        dataset(h, k, v, units=HISTORY_UNITS.get(k, "1"))


def _write_part_clearance(g: h5py.Group, cpv: PartClearance, where: str) -> None:
    """``clearance_parts`` (samples, parts, obstacles) and its times ``clearance_parts_t``."""
    dataset(g, "clearance_parts", cpv.values, units="m", parts=strings(cpv.parts),
             obstacles=strings(cpv.obstacles),
             row_names=strings(cpv.parts),  # axis 1
             names=strings(cpv.obstacles),  # axis 2
             axes=strings(("samples", "parts", "obstacles")),
             description="signed distance (negative: penetration) of every crane part (capsule "
             f"or ball) from every obstacle, computed by the coal collision library on {where}; "
             "NaN: not checked (the column's foot on the ground it stands on)")
    dataset(g, "clearance_parts_t", cpv.t, units="s")


def read_result(path: str | Path) -> Result:
    """Read a result file written by :func:`write_result`."""
    path = Path(path)
    if not path.is_file():
        raise KbplanError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise KbplanError(f"{path}: not an HDF5 file") from None
    with f:
        a = f.attrs
        if a.get("format") != FORMAT:
            raise KbplanError(f"{path}: not a kbplan result file (format = "
                              f"{a.get('format')!r})")
        try:
            return _read_open(f)
        except KeyError as err:  # h5py names the missing object or attribute
            raise KbplanError(f"{path}: an incomplete kbplan result file (damaged, or not "
                              f"written by kbplan): {err.args[0] if err.args else err}") from None


def _read_open(f: h5py.File) -> Result:
    """``read_result``'s reading of a file whose format tag it checked."""
    a = f.attrs
    runs = []
    for name in a["runs"]:
        name = name.decode() if isinstance(name, bytes) else str(name)
        g = f[name]
        ga = g.attrs
        metrics = {k[7:]: float(v) for k, v in ga.items() if k.startswith("metric_")}
        runs.append(Run(
            backend=str(ga["backend"]), spec=str(ga.get("spec", "")),
            formulation=str(ga["formulation"]),
            status=str(ga["status"]), message=str(ga["message"]),
            iterations=int(ga["iterations"]), solve_time_s=float(ga["solve_time_s"]),
            setup_time_s=float(ga["setup_time_s"]), cost=float(ga["cost"]),
            t=g["t"][()], x=g["x"][()], u=g["u"][()], payload=g["payload"][()],
            constraint_violation=g["constraint_violation"][()],
            clearance=g["clearance"][()], crane_points=g["crane_points"][()],
            history={k: v[()] for k, v in g["history"].items()},
            metrics=metrics, violations=[str(v) for v in ga["violations"]],
            gains=g["gains"][()] if "gains" in g else None, name=name,
            hold=str(g["u"].attrs.get("hold", "zoh"))))
        if "goal_multipliers" in g:
            runs[-1].goal_lam = g["goal_multipliers"][()]
            runs[-1].goal_rho = float(g["goal_multipliers"].attrs["rho"])
        if "clearance_parts" in g:
            ds = g["clearance_parts"]
            runs[-1].clearance_parts = PartClearance(
                g["clearance_parts_t"][()], ds[()],
                tuple(str(v) for v in ds.attrs["parts"]),
                tuple(str(v) for v in ds.attrs["obstacles"]))
    return Result(
        scenario_name=str(a["scenario_name"]), scenario_yaml=str(a["scenario_yaml"]),
        runs=runs,
        obstacles={k: v[()] for k, v in f["obstacles"].items()},
        limits={k: v[()] for k, v in f["limits"].items()},
        obstacle_names=[str(v) for v in a["obstacle_names"]],
        created=str(a["created"]),
        versions={k: str(a[k]) for k in a if k.endswith("_version") and k != "format_version"},
    )


def _write_simulation_group(g: h5py.Group, sim: Simulation) -> None:
    sims = g.require_group("simulations")
    if sim.name in sims:
        del sims[sim.name]
    _write_motion(sims.create_group(sim.name), sim, sim.attrs(),
                  [str(n) for n in g.file.attrs.get("obstacle_names", [])])


def _write_motion(s: h5py.Group, sim: Simulation, attrs: dict[str, object],
                  clearance_names: list[str]) -> None:
    """An executed motion's attributes and datasets (t, x, u, payload, clearance)."""
    a = Attrs(s, new=True)
    a.update(attrs)
    a["feasible"] = sim.feasible
    a["violations"] = np.array(sim.violations, dtype=h5py.string_dtype())
    a.update({f"metric_{k}": v for k, v in sim.metrics.items()})
    dataset(s, "t", sim.t, units="s")
    dataset(s, "x", sim.x, names=np.array(sym.X_NAMES, dtype=h5py.string_dtype()),
             units=np.array(sym.X_UNITS, dtype=h5py.string_dtype()))
    dataset(s, "u", sim.u, names=np.array(sym.U_NAMES, dtype=h5py.string_dtype()),
             units=np.array(sym.U_UNITS, dtype=h5py.string_dtype()), hold=sim.hold)
    dataset(s, "payload", sim.payload, units="m", names=strings(XYZ))
    dataset(s, "clearance", sim.clearance, units="m", names=strings(clearance_names))
    cpv = getattr(sim, "clearance_parts", None)
    if cpv is not None:
        _write_part_clearance(s, cpv, "the executed motion (the plant's geometry: a scaled "
                              "cable is the longer capsule) sampled every 10 ms")


def write_mpc(path: str | Path, result: Result, mpc: MPCRun) -> Path:
    """A result file with the offline plan's run and the closed-loop run under
    ``<run>/mpc/<name>``: the executed motion as a simulation's datasets, and per cycle
    ``cycle_t``, ``plan_t0``, ``solve_time_s``, ``iterations``, ``status``, ``overrun``,
    ``cost``, ``x_measured``, ``x_start`` and the planned horizon ``plan_x`` (cycles, N+1, 20)
    and ``plan_u`` (cycles, N, 4), NaN past a shrinking horizon's end and for overruns."""
    dst = write_result(result, path)
    with h5py.File(dst, "a") as f:
        g = f[mpc.offline.name].require_group("mpc")
        if mpc.name in g:
            del g[mpc.name]
        s = g.create_group(mpc.name)
        _write_motion(s, mpc.sim, mpc.attrs(), mpc.obstacle_names)
        cy = mpc.cycles

        dataset(s, "cycle_t", np.array([c.t for c in cy]), units="s")
        dataset(s, "plan_t0", np.array([c.t_plan for c in cy]), units="s")
        dataset(s, "solve_time_s", np.array([c.solve_time_s for c in cy]), units="s")
        dataset(s, "iterations", np.array([c.iterations for c in cy], dtype=np.int64),
                 units="1")
        dataset(s, "status", strings(c.status for c in cy), units="1")
        dataset(s, "overrun", np.array([c.overrun for c in cy]), units="1")
        dataset(s, "cost", np.array([c.cost for c in cy]), units="1")
        dataset(s, "x_measured", np.array([c.x_measured for c in cy]), units="SI",
                 names=strings(sym.X_NAMES))
        dataset(s, "x_start", np.array([c.x_start for c in cy]), units="SI",
                 names=strings(sym.X_NAMES))
        ds = s.create_dataset("plan_x", data=np.array([c.plan_x for c in cy]),
                              compression="gzip")
        ds.attrs["names"] = strings(sym.X_NAMES)
        ds.attrs["units"] = strings(sym.X_UNITS)
        ds = s.create_dataset("plan_u", data=np.array([c.plan_u for c in cy]),
                              compression="gzip")
        ds.attrs["names"] = strings(sym.U_NAMES)
        ds.attrs["units"] = strings(sym.U_UNITS)
    return dst


def write_simulations(path: str | Path, sims: list[Simulation],
                      out: str | Path | None = None) -> Path:
    """Add simulations (groups ``<run>/simulations/<name>``, replacing one of the same name) to
    the result file ``path``, or to a copy of it at ``out``; atomically (a copy, then a rename)."""
    src = Path(path)
    dst = Path(out) if out is not None else src
    check_writable(dst)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "a") as f:
            for sim in sims:
                if sim.run_name not in f:
                    raise KbplanError(f"{src}: no run {sim.run_name!r}")
                _write_simulation_group(f[sim.run_name], sim)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dst


def read_simulations(path: str | Path, run: str) -> dict[str, dict]:
    """The simulations stored with run ``run``: name -> {attrs, metrics, t, x, u, payload,
    clearance, and clearance_parts (a ``PartClearance``) when verified}."""
    out: dict[str, dict] = {}
    with h5py.File(path, "r") as f:
        if run not in f or "simulations" not in f[run]:
            return out
        for name, g in f[run]["simulations"].items():
            a = dict(g.attrs)
            out[name] = {
                "attrs": {k: v for k, v in a.items() if not k.startswith("metric_")},
                "metrics": {k[7:]: float(v) for k, v in a.items() if k.startswith("metric_")},
                **{k: g[k][()] for k in ("t", "x", "u", "payload", "clearance")},
            }
            if "clearance_parts" in g:
                ds = g["clearance_parts"]
                out[name]["clearance_parts"] = PartClearance(
                    g["clearance_parts_t"][()], ds[()],
                    tuple(str(v) for v in ds.attrs["parts"]),
                    tuple(str(v) for v in ds.attrs["obstacles"]))
    return out
