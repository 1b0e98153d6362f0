"""A plan resampled at a controller's rate, as CSV or JSON (``kbplan export``).

Columns: time; every coordinate of q (the slew, boom and cylinder joints, the strokes d4, d6,
d8, the sway angles) with its velocity and acceleration; the payload position; the controls
(forces and the slew torque). Between the plan's samples t_k = k dt the curve follows the plan's
own integrator, so the exported motion keeps the plan's direction wherever the plan is monotone:

- RK4 plans: q and q' follow the cubic Hermite curve through (q_k, q'_k) and (q_{k+1},
  q'_{k+1}): exact at every sample, q' its derivative;
- Euler plans (q_{k+1} = q_k + dt q'_k: the velocity is constant over a step): q is linear
  between the samples and q' is the step's velocity (q_{k+1} - q_k) / dt, held over the step
  (for one Euler step per interval that is the stored q'_k). A Hermite curve through Euler
  samples is not monotone where the plan is (the stored q'_{k+1} already holds the step's
  acceleration): at the start of a slew it ran backwards;
- with ``hold = zoh`` (and for every Euler plan) q'' is the plan's mean acceleration over the
  step, (q'_{k+1} - q'_k) / dt, held over the step like the controls; with ``hold = foh`` (the
  controls linear between the samples) an RK4 plan's q'' is the Hermite curve's second
  derivative, linear over the step: the derivative of the exported q', whose integral over
  each step is q'_{k+1} - q'_k (its mean over the step is the mean acceleration);
- the payload is the crane's forward kinematics at the resampled q.

So at the plan's own rate (1 / dt) the export returns the stored samples exactly (an Euler plan
of several substeps per interval: q exactly, q' as the step's mean velocity).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.errors import KbplanError, UsageError
from kbplan.ocp.evaluate import Run

FORMATS = ("csv", "json")
#: the export's interpolation between the plan's samples, as its metadata says
INTERPOLATION = {
    "rk4": "q, q': cubic Hermite through the plan's samples; zoh: q'' the step's mean "
           "acceleration and the controls held per step; foh: q'' the Hermite curve's second "
           "derivative and the controls linear",
    "euler": "q linear between the plan's samples, q' the step's velocity held (Euler's own "
             "step), q'' the step's mean acceleration held; controls held (zoh) or linear (foh)",
}


@dataclass
class Table:
    names: list[str]
    units: list[str]
    data: np.ndarray  # (n_samples, n_columns)
    meta: dict[str, object]


def _ddot_unit(u: str) -> str:
    return f"{u}/s^2"


def columns() -> tuple[list[str], list[str]]:
    """Names and units of the exported columns, in order."""
    names, units = ["t"], ["s"]
    for n, u in zip(sym.Q_NAMES, sym.Q_UNITS, strict=True):
        names += [n, f"{n}_dot", f"{n}_ddot"]
        units += [u, f"{u}/s", _ddot_unit(u)]
    names += ["payload_x", "payload_y", "payload_z"]
    units += ["m", "m", "m"]
    names += list(sym.U_NAMES)
    units += list(sym.U_UNITS)
    return names, units


def _sample_steps(t: np.ndarray, N: int, rate_hz: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sample times at ``rate_hz`` over the plan, each one's position in steps, the step
    it falls in and its fraction of that step."""
    dt = float(t[1] - t[0])
    T = float(t[-1] - t[0])
    n_out = int(math.floor(T * rate_hz + 1e-9)) + 1
    if n_out > 10_000_000:
        raise UsageError(f"--rate {rate_hz:g} Hz gives {n_out} samples; at most 10 million")
    ts = t[0] + np.arange(n_out) / rate_hz
    s = (ts - t[0]) / dt
    k = np.clip(np.floor(s + 1e-9).astype(int), 0, N - 1)  # the step each sample falls in
    tau = np.clip(s - k, 0.0, 1.0)
    return ts, s, k, tau


def _euler_samples(X: np.ndarray, U: np.ndarray, s: np.ndarray, k: np.ndarray,
                   tt: np.ndarray, dt: float, hold: str) -> dict[str, np.ndarray]:
    """q piecewise linear, each step's velocity and mean acceleration held (Euler's own)."""
    N = len(X) - 1
    q0, q1 = X[k, sym.Q_PART], X[k + 1, sym.Q_PART]
    vel = (X[1:, sym.Q_PART] - X[:-1, sym.Q_PART]) / dt  # (N, 10): each step's velocity
    q = q0 + tt * (q1 - q0)
    qd = vel[k]
    if N >= 1:  # the final sample: the stored end velocity (the plan comes to rest there)
        end = s >= N - 1e-9
        qd[end] = X[N, sym.QD_PART][None, :]
    acc = (X[1:, sym.QD_PART] - X[:-1, sym.QD_PART]) / dt
    if hold == "foh":
        Uf = U if len(U) == N + 1 else np.vstack([U[:N], U[N - 1]])
        u = (1 - tt) * Uf[k] + tt * Uf[k + 1]
    else:
        u = U[k]
    return {"q": q, "qd": qd, "qdd": acc[k], "u": u}


def _hermite_samples(X: np.ndarray, U: np.ndarray, k: np.ndarray, tt: np.ndarray, dt: float,
                     hold: str) -> dict[str, np.ndarray]:
    """q cubic Hermite between the samples' q and qd; with foh the controls linear and qdd
    the Hermite's, else both held over the step (qdd its mean acceleration)."""
    N = len(X) - 1
    q0, q1 = X[k, sym.Q_PART], X[k + 1, sym.Q_PART]
    v0, v1 = X[k, sym.QD_PART], X[k + 1, sym.QD_PART]
    h00, h10 = 2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt
    h01, h11 = -2 * tt**3 + 3 * tt**2, tt**3 - tt**2
    q = h00 * q0 + h10 * dt * v0 + h01 * q1 + h11 * dt * v1
    d00, d10 = (6 * tt**2 - 6 * tt) / dt, 3 * tt**2 - 4 * tt + 1
    d01, d11 = (-6 * tt**2 + 6 * tt) / dt, 3 * tt**2 - 2 * tt
    qd = d00 * q0 + d10 * v0 + d01 * q1 + d11 * v1
    if hold == "foh":
        Uf = U if len(U) == N + 1 else np.vstack([U[:N], U[N - 1]])
        u = (1 - tt) * Uf[k] + tt * Uf[k + 1]
        e00, e10 = (12 * tt - 6) / dt**2, (6 * tt - 4) / dt
        e01, e11 = (6 - 12 * tt) / dt**2, (6 * tt - 2) / dt
        qdd = e00 * q0 + e10 * v0 + e01 * q1 + e11 * v1
    else:
        acc = (X[1:, sym.QD_PART] - X[:-1, sym.QD_PART]) / dt  # (N, 10): each step's mean
        u, qdd = U[k], acc[k]
    # at the final sample the zoh value is the last step's (held), and the states are x_N
    return {"q": q, "qd": qd, "qdd": qdd, "u": u}


def resample(run: Run, rate_hz: float, payload_fn=None, integrator: str = "rk4"
             ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(times, {"q", "qd", "qdd", "u", "payload"}) of ``run`` at ``rate_hz``; ``integrator``
    the plan's ("euler": piecewise linear q, the step's velocity held; else cubic Hermite)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise UsageError(f"--rate {rate_hz}: a rate in Hz, > 0")
    t = np.asarray(run.t, dtype=float)
    X = np.asarray(run.x, dtype=float)
    U = np.asarray(run.u, dtype=float)
    N = len(t) - 1
    if N < 1 or len(U) < N:
        raise KbplanError("the run has no trajectory to export")
    dt = float(t[1] - t[0])
    ts, s, k, tau = _sample_steps(t, N, rate_hz)
    tt = tau[:, None]
    hold = getattr(run, "hold", "zoh") or "zoh"
    if integrator == "euler":
        out = _euler_samples(X[:N + 1], U, s, k, tt, dt, hold)
    else:
        out = _hermite_samples(X[:N + 1], U, k, tt, dt, hold)
    if payload_fn is not None:
        out["payload"] = np.array([payload_fn(qi) for qi in out["q"]]).reshape(-1, 3)
    return ts, out


def export_table(result, run: Run, rate_hz: float) -> Table:
    """The export of one run of a Result (kinematics from the result's own scenario)."""
    from kbplan.io.result import FRAME
    from kbplan.ocp.scenario import crane_model, loads_scenario

    sc = loads_scenario(result.scenario_yaml, f"{result.scenario_name} (scenario_yaml)")
    model = crane_model(sc)
    ts, r = resample(run, rate_hz, model.payload_position, sc.task.integrator)
    parts = [ts[:, None]]
    for j in range(sym.NQ):
        parts += [r["q"][:, j:j + 1], r["qd"][:, j:j + 1], r["qdd"][:, j:j + 1]]
    parts += [r["payload"], r["u"]]
    names, units = columns()
    meta = {"scenario": result.scenario_name, "run": run.name, "rate_hz": rate_hz,
            "plan_dt_s": float(run.t[1] - run.t[0]), "hold": getattr(run, "hold", "zoh"),
            "frame": FRAME, "integrator": sc.task.integrator,
            "interpolation": INTERPOLATION["euler" if sc.task.integrator == "euler" else "rk4"]}
    return Table(names, units, np.hstack(parts), meta)


def write_table(table: Table, path: Path, fmt: str) -> Path:
    """Write CSV (comment lines with the metadata, then a header 'name [unit]') or JSON."""
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}: allowed {', '.join(FORMATS)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            if fmt == "csv":
                for k, v in table.meta.items():
                    f.write(f"# {k}: {v}\n")
                w = csv.writer(f)
                w.writerow([f"{n} [{u}]" for n, u in zip(table.names, table.units, strict=True)])
                for row in table.data:
                    w.writerow([repr(float(v)) for v in row])
            else:
                json.dump({"meta": table.meta,
                           "columns": [{"name": n, "unit": u} for n, u in
                                       zip(table.names, table.units, strict=True)],
                           "data": {n: table.data[:, i].tolist()
                                    for i, n in enumerate(table.names)}}, f)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_table(path: Path) -> Table:
    """Read a CSV or JSON export back (for checks and round trips)."""
    path = Path(path)
    if path.suffix == ".json":
        d = json.loads(path.read_text())
        names = [c["name"] for c in d["columns"]]
        return Table(names, [c["unit"] for c in d["columns"]],
                     np.column_stack([d["data"][n] for n in names]), d["meta"])
    meta: dict[str, object] = {}
    with open(path, newline="") as f:
        lines = f.read().splitlines()
    body = []
    for ln in lines:
        if ln.startswith("# "):
            k, _, v = ln[2:].partition(": ")
            meta[k] = v
        else:
            body.append(ln)
    rows = list(csv.reader(body))
    header = rows[0]
    names = [h.rsplit(" [", 1)[0] for h in header]
    units = [h.rsplit(" [", 1)[1].rstrip("]") for h in header]
    return Table(names, units, np.array(rows[1:], dtype=float), meta)
