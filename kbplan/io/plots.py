"""Figures of a planner result (the paper's Figs. 2-6).

``plot_result`` writes one file per figure into a folder and returns the paths; ``make_figures``
returns the matplotlib ``Figure`` objects without writing anything (for inspection and tests).
Figures are built with ``matplotlib.figure.Figure`` directly, never through pyplot, so nothing
touches pyplot's global state or needs a display.

File names (stable): ``path3d``, ``sway``, ``cost``, ``controls``, ``violation``, ``strokes``
and, when the scenario has obstacles, ``clearance``; each with the extension of ``fmt``.

Several runs in one figure (``kbplan compare``) differ by colour, line style and marker (hollow
markers at staggered samples), so identical curves stay visible on top of each other. Controls
are drawn in kN / MN (kN m / MN m), the unit on the axis label, never as an axis multiplier.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import LogFormatterSciNotation
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from kbplan.crane import symbolic as sym
from kbplan.io.drawing import (
    BOUND_RANGE_FACTOR,
    DPI,
    FIGURE_NAMES,
    FORMATS,
    LOG_FLOOR,
    MIN_POSE_DISTANCE,
    OBSTACLE_COLOURS,
    PT_TIP,
    curve_style,
    draw_crane,
    draw_crane_2d,
    drawn_obstacles,
    legend_handle,
    path_style,
    projections,
    run_label,
    save_figures,
    scalar,
    side_direction,
    side_views,
    snapshot_colours,
    snapshot_indices,
    unit_scale,
)
from kbplan.io.loop_plots import executed_figure, mpc_figures, plot_executed, plot_mpc
from kbplan.io.result import Result, Run, kept_pairs
from kbplan.ocp.constraints.shapes import bounding_points, surfaces


def _fig_path3d(result: Result) -> Figure:
    fig = Figure(figsize=(15, 7), dpi=DPI)
    ax = fig.add_axes((0.0, 0.02, 0.45, 0.93), projection="3d")
    handles: list = []
    pts: list = []  # everything drawn, for the axis ranges
    runs = result.runs
    idx, cols = _path3d_runs(ax, runs, handles, pts)
    _path3d_marks(ax, result.limits or {}, handles, pts)
    times = [float(runs[0].t[k]) for k in idx] if runs else [0.0]
    shapes = drawn_obstacles(result)
    _obstacle_handles(shapes, times, handles, pts)
    scene = [np.asarray(p).reshape(-1, 3) for p in pts]
    allp = np.concatenate(scene) if scene else np.zeros((0, 3))
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    extent = (allp.min(0), allp.max(0)) if len(allp) else (np.full(3, -1.0), np.ones(3))
    e = side_direction(result)
    views = side_views(fig, e)
    projs = projections(e)
    _draw_obstacles(ax, list(zip(views, projs, strict=True)), shapes, times, extent)
    _side_views(views, projs, runs, idx, cols, allp)
    if len(allp):
        lo, hi = allp.min(0), allp.max(0)
        span = np.maximum(hi - lo, 1e-3)
        pad = 0.04 * span.max()
        lo, hi = lo - pad, hi + pad
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(hi - lo))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=30, azim=-130)
    ax.set_title(f"{result.scenario_name}: payload path and crane")
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0),
                  fontsize="small", frameon=False)
    return fig


def _path3d_runs(ax: Any, runs: list[Run], handles: list,  # noqa: ANN401
                 pts: list) -> tuple[list[int], list]:
    """Every run's payload path, and the first run's crane at its snapshots: (the snapshots'
    node indices, their colours)."""
    for i, run in enumerate(runs):
        p = np.asarray(run.payload, dtype=float)
        (h,) = ax.plot(p[:, 0], p[:, 1], p[:, 2], label=f"payload path: {run_label(run)}",
                       **path_style(i, len(runs), len(p)))
        handles.append(h)
        pts.append(p)
    if not runs:
        return [], []
    run = runs[0]
    cp = np.asarray(run.crane_points, dtype=float)
    idx = snapshot_indices(np.asarray(run.t), cp)
    cols = snapshot_colours(np.asarray(run.t), idx)
    whose = f" ({run_label(run)})" if len(runs) > 1 else ""
    for k, col in zip(idx, cols, strict=True):
        draw_crane(ax, cp[k], col, 0.95)
        ax.text(*cp[k][PT_TIP], f" {run.t[k]:.1f} s", color=col, fontsize="small",
                fontweight="bold", gid="snapshot_time")
        handles.append(Line2D([], [], color=col, lw=3,
                              label=f"crane{whose} at t = {run.t[k]:.1f} s"))
        pts.append(cp[k])
    return idx, cols


def _path3d_marks(ax: Any, lim: dict, handles: list, pts: list) -> None:  # noqa: ANN401
    """The start and the goal."""
    for key, marker, col, label in (("start", "o", "tab:green", "start"),
                                    ("goal", "*", "tab:red", "goal")):
        if key in lim:
            q = np.asarray(lim[key], dtype=float).reshape(3)
            handles.append(ax.scatter(*q, marker=marker, s=110, color=col, edgecolor="k",
                                      depthshade=False, zorder=5, label=label))
            pts.append(q[None])


def _obstacle_handles(shapes: list, times: list[float], handles: list, pts: list) -> None:
    """Each obstacle's legend entry and its extent (at every snapshot if it moves)."""
    for j, (name, shape, avoided) in enumerate(shapes):
        col = OBSTACLE_COLOURS[j % len(OBSTACLE_COLOURS)]
        for tt in (times if shape.motion.moves else [0.0]):
            pts.append(bounding_points(shape, tt))
        label = name if avoided else f"{name} (not avoided)"
        if shape.motion.moves:
            label += f" (moving; at t = {', '.join(f'{tt:.1f}' for tt in times)} s)"
        handles.append(Patch(facecolor=col if avoided else "none", alpha=0.5,
                             edgecolor="0.45", hatch=None if avoided else "////", label=label))


def _draw_obstacles(ax: Any, views: list, shapes: list, times: list[float],  # noqa: ANN401
                    extent: tuple) -> None:
    """Each obstacle's surfaces in 3D and its outline in the side views ((axes, projection)
    pairs); a moving one at every snapshot, fading in."""
    for j, (_name, shape, avoided) in enumerate(shapes):
        col = OBSTACLE_COLOURS[j % len(OBSTACLE_COLOURS)]
        inst = times if shape.motion.moves else [0.0]
        for n_t, tt in enumerate(inst):
            fade = 1.0 if len(inst) == 1 else 0.35 + 0.65 * n_t / (len(inst) - 1)
            for X, Y, Z in surfaces(shape, tt, extent):
                if avoided:
                    ax.plot_surface(X, Y, Z, color=col, alpha=0.3 * fade, linewidth=0,
                                    shade=True)
                else:
                    ax.plot_wireframe(X, Y, Z, color="0.45", linewidth=0.5, alpha=0.6 * fade)
                for vax, proj in views:
                    H, V = proj(np.stack([X, Y, Z], axis=-1))
                    vax.plot(H.T, V.T, color=col if avoided else "0.45",
                             lw=0.6, alpha=0.5 * fade)
                    vax.plot(H, V, color=col if avoided else "0.45", lw=0.6,
                             alpha=0.5 * fade)


def _side_views(views: list, projs: list, runs: list[Run], idx: list[int], cols: list,
                allp: np.ndarray) -> None:
    """The payload paths and crane snapshots in the side views, their ranges equal-scaled."""
    for i, run in enumerate(runs):
        p = np.asarray(run.payload, dtype=float)
        for vax, proj in zip(views, projs, strict=True):
            vax.plot(*proj(p), **path_style(i, len(runs), len(p)))
    if runs:
        cp = np.asarray(runs[0].crane_points, dtype=float)
        for k, col in zip(idx, cols, strict=True):
            for vax, proj in zip(views, projs, strict=True):
                draw_crane_2d(vax, cp[k], col, proj)
    if len(allp):
        for vax, proj in zip(views, projs, strict=True):
            H, V = proj(allp)
            lo2, hi2 = np.array([H.min(), V.min()]), np.array([H.max(), V.max()])
            pad = 0.04 * max(float((hi2 - lo2).max()), 1e-3)
            # both limits fixed: equal scales by shrinking the box (with "datalim" matplotlib
            # would drop one limit and warn)
            vax.set_aspect("equal", adjustable="box")
            vax.set_xlim(lo2[0] - pad, hi2[0] + pad)
            vax.set_ylim(lo2[1] - pad, hi2[1] + pad)


# -- 2. sway -----------------------------------------------------------------------------------
def _fig_sway(result: Result) -> Figure:
    fig = Figure(figsize=(8, 5.5), dpi=DPI, layout="constrained")
    axs = fig.subplots(2, 1, sharex=True)
    phi_max = math.degrees(scalar((result.limits or {}).get("phi_max_rad")))
    for j, ax in enumerate(axs):
        n = len(result.runs)
        for i, run in enumerate(result.runs):
            ax.plot(run.t, np.degrees(run.x[:, sym.SWAY[j]]), label=run_label(run),
                    **curve_style(i, n, len(run.t)))
        if math.isfinite(phi_max):
            for s in (1, -1):
                ax.axhline(s * phi_max, color="k", ls="--", lw=1.0,
                           label=f"±φ_max = ±{phi_max:g}°" if s > 0 else "_nolegend_",
                           gid="phi_max" if s > 0 else "-phi_max")
            peak = max((np.nanmax(np.abs(np.degrees(r.x[:, sym.SWAY[j]]))) for r in result.runs
                        if len(r.x)), default=0.0)
            top = max(1.15 * phi_max, 1.05 * peak) if math.isfinite(peak) else 1.15 * phi_max
            ax.set_ylim(-top, top)
        ax.set_ylabel(f"φ{j + 1} [deg]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    fig.legend(handles=axs[0].get_legend_handles_labels()[0], loc="outside right center",
               fontsize="small")
    fig.suptitle(f"{result.scenario_name}: payload sway")
    return fig


# -- 3. cost -----------------------------------------------------------------------------------
def stage_changes(history: dict) -> list[tuple[int, float]]:
    """(iteration, new omega) wherever the barrier weight ``history["omega"]`` changes: the
    first iteration of each new barrier stage (none for a fixed barrier or no omega)."""
    om = np.asarray(history.get("omega", []), dtype=float).reshape(-1)
    return [(k, float(om[k])) for k in range(1, len(om)) if om[k] != om[k - 1]]


def _fig_cost(result: Result, reference: Result | None) -> Figure:
    """history["cost"] (with barrier terms, solid; runs differ by colour, width and marker) and,
    where present, history["cost_no_barrier"] (dashed), per iteration; a dotted vertical line
    (run colour) where the barrier stage changes, half an iteration before the first iteration
    of the new stage, labelled with the new omega."""
    fig = Figure(figsize=(8, 4.5), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    groups = [(result, reference is not None)]
    if reference is not None:
        groups.append((reference, True))
    n_runs = sum(len(res.runs) for res, _ in groups)
    vals, dashed, staged, marks = _cost_curves(ax, groups, n_runs)
    v = np.concatenate(vals) if vals else np.zeros(0)
    v = v[np.isfinite(v)]
    if len(v) and v.min() > 0:
        ax.set_yscale("log")
        ax.yaxis.set_minor_formatter(LogFormatterSciNotation(labelOnlyBase=False,
                                                             minor_thresholds=(2, 0.5)))
    for x, om, col in marks:
        ax.annotate(f"ω = {om:.3g}", (x, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -3), textcoords="offset points", ha="left", va="top",
                    fontsize="x-small", color=col)
    if not vals:
        ax.text(0.5, 0.5, "no cost history in this result", transform=ax.transAxes,
                ha="center", va="center")
    else:
        handles = ax.get_legend_handles_labels()[0]
        if dashed:
            handles += [Line2D([], [], color="0.3", lw=1.6, label="with barrier terms"),
                        Line2D([], [], color="0.3", lw=1.0, ls="--",
                               label="without barrier terms")]
        if staged:
            handles.append(Line2D([], [], color="0.3", lw=1.2, ls=":",
                                  label="barrier stage change (new ω)"))
        ax.legend(handles=handles, fontsize="small")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost")
    ax.grid(alpha=0.3, which="both")
    title = result.scenario_name if reference is None else \
        f"{result.scenario_name} vs {reference.scenario_name}"
    ax.set_title(f"{title}: cost over iterations")
    return fig


def _cost_curves(ax: Any, groups: list[tuple[Result, bool]],  # noqa: ANN401
                 n_runs: int) -> tuple[list, bool, bool, list[tuple[float, float, str]]]:
    """Each run's cost history (and without barrier terms, dashed) and its barrier stage
    changes: (the curves' values, any dashed, any stage change, the changes' marks)."""
    vals = []
    k = 0
    dashed = staged = False
    marks: list[tuple[float, float, str]] = []
    for res, prefix in groups:
        for run in res.runs:
            i = k
            k += 1
            label = f"{res.scenario_name}: {run_label(run)}" if prefix else run_label(run)
            c = np.asarray(run.history.get("cost", []), dtype=float).reshape(-1)
            if len(c) == 0:
                continue
            # runs differ by colour, width and marker; dashed means "without barrier" here
            st = {**curve_style(i, n_runs, len(c)), "ls": "-"}
            if n_runs <= 1 and len(c) < 60:
                st.update(marker=".", ms=4)
            ax.plot(np.arange(len(c)), c, label=label, **st)
            vals.append(c)
            nb = np.asarray(run.history.get("cost_no_barrier", []), dtype=float).reshape(-1)
            if len(nb) and not np.allclose(nb, c, rtol=1e-9, atol=0, equal_nan=True):
                ax.plot(np.arange(len(nb)), nb, color=st["color"], lw=1.0, ls="--", alpha=0.8,
                        label="_nolegend_")
                vals.append(nb)
                dashed = True
            for it, om in stage_changes(run.history):
                ax.axvline(it - 0.5, color=st["color"], ls=":", lw=1.2, alpha=0.9,
                           label="_nolegend_", gid="stage")
                marks.append((it - 0.5, om, st["color"]))
                staged = True
    return vals, dashed, staged, marks


# -- 4. controls -------------------------------------------------------------------------------
def _split_bounds(d: np.ndarray, bounds: tuple[float, float]) -> tuple[list, list]:
    """The finite bounds drawn (within BOUND_RANGE_FACTOR times the data's span of it) and
    those only named, off scale."""
    lo, hi = (d.min(), d.max()) if len(d) else (0.0, 0.0)
    span = max(hi - lo, 1e-9 * max(abs(lo), abs(hi), 1.0))
    drawn, off_scale = [], []
    for b in bounds:
        if not math.isfinite(b):
            continue
        if max(hi, b) - min(lo, b) <= BOUND_RANGE_FACTOR * span:
            drawn.append(b)
        else:
            off_scale.append(b)
    return drawn, off_scale


def _plot_control(ax, runs: list, j: int, k: float) -> None:
    """Control j of every run, scaled by k: linear between the nodes (foh) or held over each
    step (zoh, markers at the middle of the steps)."""
    for i, run in enumerate(runs):
        u = k * np.asarray(run.u, dtype=float)[:, j]
        t = np.asarray(run.t, dtype=float)
        st = curve_style(i, len(runs), len(u))
        if getattr(run, "hold", "zoh") == "foh":  # linear between the nodes
            ax.plot(t[: len(u)], u, label=run_label(run), **st)
            continue
        marker = {m: st.pop(m) for m in ("marker", "ms", "mfc", "mew", "markevery")
                  if m in st}
        ax.stairs(u, t[: len(u) + 1], baseline=None, label=run_label(run),
                  **{kk: v for kk, v in st.items() if kk != "marker"})
        if marker:  # held values: markers at the middle of the steps
            mid = 0.5 * (t[: len(u)] + t[1: len(u) + 1])
            ax.plot(mid, u, ls="none", color=st["color"], label="_nolegend_",
                    gid="markers", **marker)


def _control_title(j: int, name: str, off_scale: list) -> str:
    """The panel's title: the control, and its bounds when they are off scale."""
    title = f"u{j + 1}: {name}"
    if off_scale:
        ko, uo = unit_scale(sym.U_UNITS[j], np.asarray(off_scale))
        if len(off_scale) == 2 and off_scale[0] == -off_scale[1]:
            txt = f"±{abs(ko * off_scale[1]):g}"
        else:
            txt = ", ".join(f"{ko * b:g}" for b in off_scale)
        return title + f"\n(bound {txt} {uo} off scale)"
    return title + "\n(dashed: bounds)"


def _fig_controls(result: Result) -> Figure:
    fig = Figure(figsize=(11, 6.5), dpi=DPI, layout="constrained")
    axs = fig.subplots(2, 2, sharex=True).ravel()
    lim = result.limits or {}
    u_min = np.asarray(lim.get("u_min", np.full(sym.NU, np.nan)), dtype=float).reshape(-1)
    u_max = np.asarray(lim.get("u_max", np.full(sym.NU, np.nan)), dtype=float).reshape(-1)
    runs = [r for r in result.runs if np.asarray(r.u).shape[0]]
    for j, ax in enumerate(axs):
        name = sym.U_NAMES[j].replace("_", " ")
        d = np.concatenate([np.asarray(r.u, dtype=float)[:, j] for r in runs]) if runs \
            else np.zeros(0)
        d = d[np.isfinite(d)]
        drawn, off_scale = _split_bounds(d, (u_min[j] if j < len(u_min) else np.nan,
                                             u_max[j] if j < len(u_max) else np.nan))
        k, unit = unit_scale(sym.U_UNITS[j], np.r_[d, drawn])
        _plot_control(ax, runs, j, k)
        for b in drawn:
            ax.axhline(k * b, color="k", ls="--", lw=1.0, label="_bound", gid="bound")
        ax.set_title(_control_title(j, name, off_scale), fontsize="medium")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.ticklabel_format(axis="y", style="plain", useOffset=False)
        ax.grid(alpha=0.3)
        if j >= 2:
            ax.set_xlabel("t [s]")
    if len(runs) > 1:
        axs[0].legend(handles=[legend_handle(i, len(runs), run_label(r))
                               for i, r in enumerate(runs)], fontsize="small")
    fig.suptitle(f"{result.scenario_name}: controls")
    return fig


# -- 5. constraint violation -------------------------------------------------------------------
def _fig_violation(result: Result) -> Figure:
    fig = Figure(figsize=(8, 4.5), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    n = len(result.runs)
    for i, run in enumerate(result.runs):
        phi = np.maximum(np.asarray(run.constraint_violation, dtype=float), LOG_FLOOR)
        ax.plot(run.t, phi, label=run_label(run), **curve_style(i, n, len(run.t)))
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖Φ(q)‖ [m]")
    ax.grid(alpha=0.3, which="both")
    if result.runs:
        ax.legend(fontsize="small")
    ax.set_title(f"{result.scenario_name}: constraint violation (clipped at {LOG_FLOOR:g})")
    return fig


# -- 5b. strokes ------------------------------------------------------------------------------
#: (coordinate index in q, name, what it is)
STROKES = ((3, "d4", "extension"), (5, "d6", "inner cylinder stroke"),
           (7, "d8", "outer cylinder stroke"))


def _fig_strokes(result: Result) -> Figure:
    """d4, d6, d8 over time against their bounds (``limits/strokes``: rows d4, d6, d8, columns
    min, max; dashed black lines), the least margin to a bound in each title."""
    fig = Figure(figsize=(8, 6.5), dpi=DPI, layout="constrained")
    axs = fig.subplots(3, 1, sharex=True)
    bounds = np.asarray((result.limits or {}).get("strokes", np.full((3, 2), np.nan)),
                        dtype=float).reshape(-1, 2)
    n = len(result.runs)
    for row, (ax, (qi, name, what)) in enumerate(zip(axs, STROKES, strict=True)):
        lo, hi = bounds[row] if row < len(bounds) else (np.nan, np.nan)
        margins = []
        for i, run in enumerate(result.runs):
            x = np.asarray(run.x, dtype=float)
            if x.ndim != 2 or x.shape[0] == 0:
                continue
            d = x[:, qi]
            ax.plot(run.t, d, label=run_label(run), **curve_style(i, n, len(d)))
            gap = np.nanmin(np.r_[d - lo if math.isfinite(lo) else [],
                                  hi - d if math.isfinite(hi) else [], np.inf])
            if math.isfinite(gap):
                margins.append(f"{run_label(run)} {gap:.3g} m" if n > 1 else f"{gap:.3g} m")
        for b, which in ((lo, "min"), (hi, "max")):
            if math.isfinite(b):
                ax.axhline(b, color="k", ls="--", lw=1.0, gid=f"bound_{which}",
                           label="bounds" if which == "min" else "_nolegend_")
        title = f"{name}: {what}"
        if math.isfinite(lo) and math.isfinite(hi):
            title += f" (bounds {lo:g} .. {hi:g} m)"
            pad = 0.06 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
        if margins:
            title += "; least margin to a bound: " + ", ".join(margins)
        ax.set_title(title, fontsize="medium")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    handles = axs[0].get_legend_handles_labels()[0]
    if handles:
        fig.legend(handles=handles, loc="outside right center", fontsize="small")
    fig.suptitle(f"{result.scenario_name}: strokes against their bounds")
    return fig


# -- 6. clearance ------------------------------------------------------------------------------
def _fig_clearance(result: Result) -> Figure | None:
    """Per crane part, the verified clearance from the closest obstacle over time (coal, every
    10 ms), one panel per run; the least value is marked and named. Obstacles a part is only
    reported against (not kept clear of) get their own dashed curve, labelled "(reported)"."""
    runs = [r for r in result.runs if r.clearance_parts is not None]
    if not runs:
        return None
    d_safe = scalar((result.limits or {}).get("d_safe"))
    fig = Figure(figsize=(9, 3.2 * len(runs) + 0.8), dpi=DPI, layout="constrained")
    axs = np.atleast_1d(fig.subplots(len(runs), 1, sharex=True, squeeze=False).ravel())
    kept = kept_pairs(result)
    for ax, run in zip(axs, runs, strict=True):
        cp = run.clearance_parts
        for j, part in enumerate(cp.parts):
            v = cp.values[:, j, :]
            if v.shape[1] == 0:
                continue
            # the obstacles the part is kept clear of (solid), and those it is only reported
            # against (dashed, grey-ish, "(reported)"); all kept when the file does not say
            held = np.array([not kept or part in kept.get(o, set()) for o in cp.obstacles])
            colour = None
            for sel, reported in ((held, False), (~held, True)):
                if not sel.any():
                    continue
                w = v[:, sel]
                if not np.isfinite(w).any():
                    continue
                closest = np.nanmin(w, axis=1)
                style = {"lw": 1.0, "ls": "--", "alpha": 0.75} if reported else {"lw": 1.4}
                (h,) = ax.plot(cp.t, closest, color=colour, **style)
                colour = h.get_color()
                k = int(np.nanargmin(closest))
                o = np.asarray(cp.obstacles)[sel][int(np.nanargmin(w[k]))]
                ax.plot(cp.t[k], closest[k], "o", color=colour, ms=4,
                        mfc="none" if reported else colour)
                h.set_label(f"{part}{' (reported)' if reported else ''}: {closest[k]:.3g} m "
                            f"({o})")
        ax.axhline(0.0, color="0.5", lw=0.8)
        if math.isfinite(d_safe):
            ax.axhline(d_safe, color="k", ls="--", lw=1.0, label=f"d_safe = {d_safe:g} m")
        ax.set_ylabel("clearance [m]")
        ax.set_title(f"{run_label(run)}: least clearance of each part (closest obstacle)",
                     fontsize="medium")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(f"{result.scenario_name}: verified clearance per part (coal, 10 ms)")
    return fig


# -- public ------------------------------------------------------------------------------------
def make_figures(result: Result, reference: Result | None = None) -> dict[str, Figure]:
    """The figures of ``result`` by file stem, in FIGURE_NAMES order; nothing is written."""
    figs: dict[str, Figure] = {
        "path3d": _fig_path3d(result),
        "sway": _fig_sway(result),
        "cost": _fig_cost(result, reference),
        "controls": _fig_controls(result),
        "violation": _fig_violation(result),
        "strokes": _fig_strokes(result),
    }
    clr = _fig_clearance(result)
    if clr is not None:
        figs["clearance"] = clr
    return figs


def plot_result(result: Result, out_dir: Path, fmt: str = "png",
                reference: Result | None = None) -> list[Path]:
    """Write the figures of ``result`` into ``out_dir`` as ``<name>.<fmt>``; return the paths.

    ``reference`` (e.g. the no-obstacle run of the same task) adds its cost histories to the
    cost figure. ``fmt`` is png, pdf or svg.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown figure format {fmt!r}; use one of {', '.join(FORMATS)}")
    return save_figures(make_figures(result, reference), out_dir, fmt)


__all__ = ["FIGURE_NAMES", "FORMATS", "MIN_POSE_DISTANCE", "executed_figure", "make_figures",
           "mpc_figures", "plot_executed", "plot_mpc", "plot_result", "side_direction",
           "stage_changes"]
