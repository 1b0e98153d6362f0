"""Figures of executed motions: a closed loop against its offline plan (``kbplan mpc``) and a
plan against its executed verify cases (``kbplan solve``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from kbplan.crane import symbolic as sym
from kbplan.io.drawing import DPI, colour, save_figures
from kbplan.io.result import Run


# -- closed loop (kbplan mpc) ------------------------------------------------------------------
def mpc_figures(offline: Run, t: np.ndarray, payload: np.ndarray, x: np.ndarray,
                cycle_t: np.ndarray, solve_time_s: np.ndarray, overrun: np.ndarray,
                period: float, label: str = "mpc") -> dict[str, Figure]:
    """The closed loop's figures: the executed payload path and sway against the offline plan,
    and the solve time of every cycle against the period."""
    fig = Figure(figsize=(11, 7), layout="constrained")
    axs = fig.subplots(2, 2)
    ax = axs[0, 0]
    ax.plot(offline.payload[:, 0], offline.payload[:, 1], "o-", ms=3, color=colour(0),
            label="offline plan (nodes)")
    ax.plot(payload[:, 0], payload[:, 1], "-", color=colour(1), label=f"executed ({label})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("payload path, top view")
    ax.legend(fontsize=8)
    for j, name in enumerate("xyz"):
        a = axs.flat[1 + j] if j < 2 else axs[1, 1]
        if j == 2:
            a.plot(offline.t, offline.payload[:, 2], "o", ms=3, color=colour(0),
                   label="plan z")
            a.plot(t, payload[:, 2], "-", color=colour(1), label="executed z")
            a.set_ylabel("payload z [m]")
        else:
            a.plot(offline.t, offline.payload[:, j], "o", ms=3, color=colour(0),
                   label=f"plan {name}")
            a.plot(t, payload[:, j], "-", color=colour(1), label=f"executed {name}")
            a.set_ylabel(f"payload {name} [m]")
        a.set_xlabel("t [s]")
        a.legend(fontsize=8)
    fig.suptitle("closed loop against the offline plan")
    fs = Figure(figsize=(11, 4), layout="constrained")
    ax = fs.subplots()
    ms = 1e3 * np.asarray(solve_time_s)
    ax.bar(cycle_t, ms, width=0.8 * (cycle_t[1] - cycle_t[0]) if len(cycle_t) > 1 else 0.05,
           color=colour(1), label="solve time per cycle")
    ov = np.asarray(overrun, dtype=bool)
    if ov.any():
        ax.bar(cycle_t[ov], ms[ov], width=0.8 * period, color="red", label="overrun")
    ax.axhline(1e3 * period, color="k", ls="--", label=f"period {1e3 * period:g} ms")
    ax.axhline(float(np.median(ms)), color=colour(2), ls=":",
               label=f"median {np.median(ms):.2f} ms")
    ax.set_xlabel("cycle time t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title(f"replanning time per cycle ({int(ov.sum())} overruns of {len(ms)} cycles)")
    sw = Figure(figsize=(11, 4), layout="constrained")
    ax = sw.subplots()
    for k, name in ((8, "phi1"), (9, "phi2")):
        ax.plot(offline.t, np.degrees(offline.x[:, k]), "o", ms=3, label=f"plan {name}")
        ax.plot(t, np.degrees(x[:, k]), "-", label=f"executed {name}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("sway [deg]")
    ax.legend(fontsize=8)
    return {"mpc_executed": fig, "mpc_solve_time": fs, "mpc_sway": sw}


def plot_mpc(out_dir: Path, fmt: str = "png", **kw: object) -> list[Path]:
    """Write ``mpc_figures(**kw)`` into ``out_dir``; return the paths."""
    return save_figures(mpc_figures(**kw), out_dir, fmt)  # type: ignore[arg-type]


# -- executed on the continuous crane (verify cases) -------------------------------------------
def executed_figure(run: Run, sims: list, phi_max_deg: float | None = None) -> Figure:
    """Planned against executed: the payload path (top view and height over time) and the
    sway of the plan and of every verify case (``kbplan.sim.Simulation``)."""
    fig = Figure(figsize=(12, 7.5), dpi=DPI, layout="constrained")
    gs = fig.add_gridspec(2, 2)
    top, height, sway = fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1]), \
        fig.add_subplot(gs[1, 1])
    top.plot(run.payload[:, 0], run.payload[:, 1], "o", ms=3, color="k", label="plan (nodes)")
    height.plot(run.t, run.payload[:, 2], "o", ms=3, color="k", label="plan")
    sway.plot(run.t, np.degrees(np.abs(run.x[:, sym.SWAY_ANGLES]).max(axis=1)), "o", ms=3,
              color="k", label="plan")
    for i, s in enumerate(sims):
        c = colour(i)
        top.plot(s.payload[:, 0], s.payload[:, 1], "-", lw=1.2, color=c, label=s.name)
        height.plot(s.t, s.payload[:, 2], "-", lw=1.2, color=c, label=s.name)
        sway.plot(s.t, np.degrees(np.abs(s.x[:, sym.SWAY_ANGLES]).max(axis=1)), "-", lw=1.2,
                  color=c, label=s.name)
    if phi_max_deg is not None:
        sway.axhline(phi_max_deg, color="k", ls="--", lw=1.0, label=f"φ_max = {phi_max_deg:g}°")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.set_title("payload path, top view")
    top.legend(fontsize="small")
    height.set_ylabel("payload z [m]")
    sway.set_ylabel("max(|φ1|, |φ2|) [deg]")
    sway.set_xlabel("t [s]")
    for ax in (top, height, sway):
        ax.grid(alpha=0.3)
    sway.legend(fontsize="small")
    fig.suptitle(f"{run.name}: planned against executed on the continuous crane")
    return fig


def plot_executed(run: Run, sims: list, out_dir: Path, fmt: str = "png",
                  phi_max_deg: float | None = None) -> Path:
    """Write ``executed_figure`` as ``<out_dir>/executed_<run>.<fmt>``."""
    return save_figures({f"executed_{run.name}": executed_figure(run, sims, phi_max_deg)},
                 out_dir, fmt)[0]

