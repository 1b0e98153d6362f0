"""What the figures, the animation and the report draw alike: colours and line styles per
run, the obstacles as drawn, the crane's poses (which snapshots, in which colours), the side
views, and saving figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from kbplan.crane import symbolic as sym
from kbplan.io.result import Result, Run
from kbplan.ocp.constraints import obstacle_shapes
from kbplan.ocp.scenario import Obstacles

FORMATS = ("png", "pdf", "svg")
FIGURE_NAMES = ("path3d", "sway", "cost", "controls", "violation", "strokes", "clearance")
#: the crane is drawn at these shares of its travel (distinct poses, coloured by time)
SNAPSHOT_SHARES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: a drawn pose differs from every other drawn pose by at least this (largest point distance)
MIN_POSE_DISTANCE = 0.3  # m
SNAPSHOT_CMAP = "viridis"
LOG_FLOOR = 1e-16  # ||Phi|| is clipped here on the log axis
BOUND_RANGE_FACTOR = 5.0  # draw a control bound only if the axis then spans <= 5x the data
DPI = 120

# point indices in Run.crane_points (result.POINT_NAMES order)
(PT_BASE, PT_PIVOT, PT_KNUCKLE, PT_EXT, PT_TIP, PT_PAYLOAD, PT_ICB, PT_ICE, PT_OCB,
 PT_OCE) = range(len(sym.POINT_NAMES))

#: sphere colours (ColorBrewer Set2), apart from the run colours C0..C9
OBSTACLE_COLOURS = ("#fc8d62", "#66c2a5", "#8da0cb", "#e78ac3", "#a6d854", "#ffd92f")


def colour(i: int) -> str:
    return f"C{i % 10}"


#: per run in a comparison: line style and marker (run 0 solid with circles)
LINESTYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


#: about this many markers per curve
MARKERS_PER_CURVE = 12


def curve_style(i: int, n_runs: int, n_points: int) -> dict:
    """Keyword arguments of ``Axes.plot`` for run ``i`` of ``n_runs``: colour, line style,
    width and hollow markers at staggered samples (so that identical curves stay visible).
    A lone run is a plain solid line."""
    if n_runs <= 1:
        return {"color": colour(i), "ls": "-", "lw": 1.6}
    every = max(1, n_points // MARKERS_PER_CURVE)
    return {"color": colour(i), "ls": LINESTYLES[i % len(LINESTYLES)],
            "lw": max(2.4 - 0.4 * i, 1.2), "marker": MARKERS[i % len(MARKERS)], "ms": 5.5,
            "mfc": "none", "mew": 1.2, "markevery": ((i * every) // n_runs, every)}


def path_style(i: int, n_runs: int, n_points: int) -> dict:
    """curve_style for payload paths: a lone path 2.0 wide."""
    return {**curve_style(i, n_runs, n_points), **({"lw": 2.0} if n_runs <= 1 else {})}


def legend_handle(i: int, n_runs: int, label: str) -> Line2D:
    st = curve_style(i, n_runs, MARKERS_PER_CURVE)
    st.pop("markevery", None)
    return Line2D([], [], label=label, **st)


def unit_scale(base: str, values: np.ndarray) -> tuple[float, str]:
    """(factor, unit) for forces (``N``) and torques (``N m``): MN above 1e6, kN above 1e3."""
    v = np.abs(values[np.isfinite(values)]) if len(values) else np.zeros(0)
    peak = float(v.max()) if len(v) else 0.0
    for f, prefix in ((1e-6, "M"), (1e-3, "k")):
        if peak >= 1.0 / f:
            return f, prefix + base
    return 1.0, base


def run_label(run: Run) -> str:
    return run.name or run.backend


def scalar(a, default: float = float("nan")) -> float:
    try:
        return float(np.asarray(a).reshape(-1)[0])
    except (IndexError, TypeError, ValueError):
        return default


def drawn_obstacles(result: Result) -> list[tuple[str, Any, bool]]:
    """(name, shape, avoided) of every obstacle, rebuilt from the stored scenario."""
    try:
        data = yaml.safe_load(result.scenario_yaml) or {}
        obs = Obstacles.model_validate(data.get("obstacles") or {})
    except Exception:  # noqa: BLE001  (a foreign or old file: draw no obstacles)
        return []
    avoid = np.atleast_1d(np.asarray((result.obstacles or {}).get("avoid", True), dtype=bool))
    out = []
    for j, (name, shape, _spec, _field) in enumerate(obstacle_shapes(obs)):
        out.append((name, shape, bool(avoid[j] if j < avoid.size else avoid[-1])))
    return out


def snapshot_indices(t: np.ndarray, crane_points: np.ndarray | None = None) -> list[int]:
    """The nodes at which the crane is drawn: at SNAPSHOT_SHARES of the crane's travel (the
    summed largest point displacement per step), so that the poses spread over the motion
    rather than the clock, and only poses at least MIN_POSE_DISTANCE (largest point distance)
    from every pose already chosen. Without crane points: the nodes nearest to the same
    shares of the horizon, without repeats."""
    if len(t) == 0:
        return []
    cp = None if crane_points is None else np.asarray(crane_points, dtype=float)
    if cp is None or cp.ndim != 3 or len(cp) != len(t) or not np.isfinite(cp).all():
        t0, t1 = float(t[0]), float(t[-1])
        out: list[int] = []
        for f in SNAPSHOT_SHARES:
            k = int(np.argmin(np.abs(t - (t0 + f * (t1 - t0)))))
            if k not in out:
                out.append(k)
        return out
    travel = np.r_[0.0, np.cumsum(np.abs(np.diff(cp, axis=0)).max(axis=(1, 2)))]
    out = []
    for f in SNAPSHOT_SHARES:
        k = int(np.argmin(np.abs(travel - f * travel[-1])))
        if all(np.abs(cp[k] - cp[j]).max() >= MIN_POSE_DISTANCE for j in out):
            out.append(k)
    return sorted(out)


def snapshot_colours(t: np.ndarray, idx: list[int]) -> list[tuple]:
    """One colour per drawn instant, by its time on SNAPSHOT_CMAP (early dark, late light)."""
    cmap = colormaps[SNAPSHOT_CMAP]
    t0, t1 = (float(t[0]), float(t[-1])) if len(t) else (0.0, 1.0)
    span = t1 - t0 if t1 > t0 else 1.0
    return [tuple(cmap(0.05 + 0.8 * (float(t[k]) - t0) / span)) for k in idx]


# -- 1. 3D path --------------------------------------------------------------------------------
def draw_crane(ax, P: np.ndarray, colour, alpha: float) -> None:
    """One crane configuration from its 10 points (result.POINT_NAMES order)."""

    def seg(idx, lw, **kw):
        ax.plot(P[idx, 0], P[idx, 1], P[idx, 2], color=colour, lw=lw, alpha=alpha,
                solid_capstyle="round", **kw)

    seg([PT_BASE, PT_PIVOT], 3.0)  # column
    seg([PT_PIVOT, PT_KNUCKLE, PT_EXT, PT_TIP], 3.0)  # inner boom, outer boom, extension
    seg([PT_ICB, PT_ICE], 1.6)  # inner cylinder
    seg([PT_OCB, PT_OCE], 1.6)  # outer cylinder
    seg([PT_TIP, PT_PAYLOAD], 0.8)  # cable
    ax.scatter(*P[PT_PAYLOAD], color=colour, s=22, alpha=alpha, depthshade=False)


def side_direction(result: Result) -> np.ndarray:
    """The horizontal unit vector of the side view's axis: from the payload's start to its
    goal, so the motion spreads across the view whatever its bearing (an x-z view collapsed a
    motion from +x to +y into a line); the x axis when start and goal are one above the other."""
    lim = result.limits or {}
    if "start" in lim and "goal" in lim:
        d = (np.asarray(lim["goal"], float).reshape(3) - np.asarray(lim["start"], float)
             .reshape(3))[:2]
        n = float(np.hypot(*d))
        if n > 1e-6:
            return np.array([d[0] / n, d[1] / n])
    return np.array([1.0, 0.0])


def projections(e: np.ndarray) -> list:
    """(top view, side view) maps of points (..., 3) to their 2D coordinates."""
    return [lambda A: (A[..., 0], A[..., 1]),
            lambda A: (A[..., 0] * e[0] + A[..., 1] * e[1], A[..., 2])]


def side_views(fig: Figure, e: np.ndarray) -> list:
    """The top view (x, y) and the side view (along start -> goal, ``e``; z) beside the 3D
    axis."""
    top = fig.add_axes((0.70, 0.53, 0.28, 0.40))
    side = fig.add_axes((0.70, 0.07, 0.28, 0.36))
    along = "x" if np.allclose(e, [1, 0]) else f"along start → goal ({e[0]:+.2f} x {e[1]:+.2f} y)"
    for vax, (a, b), title in ((top, ("x", "y"), "top view"), (side, (along, "z"),
                                                                "side view")):
        vax.set_aspect("equal", adjustable="datalim")
        vax.set_xlabel(f"{a} [m]")
        vax.set_ylabel(f"{b} [m]")
        vax.set_title(title, fontsize="medium")
        vax.grid(alpha=0.3)
    return [top, side]


def draw_crane_2d(ax, P: np.ndarray, colour, proj) -> None:
    for idx, lw in (([PT_BASE, PT_PIVOT], 2.0), ([PT_PIVOT, PT_KNUCKLE, PT_EXT, PT_TIP], 2.0),
                    ([PT_ICB, PT_ICE], 1.0), ([PT_OCB, PT_OCE], 1.0), ([PT_TIP, PT_PAYLOAD], 0.6)):
        ax.plot(*proj(P[idx]), color=colour, lw=lw)


def save_figures(figs: dict[str, Figure], out_dir: Path, fmt: str) -> list[Path]:
    """Write each figure as ``<out_dir>/<name>.<fmt>`` (the folder made when missing) and
    clear it, even when writing fails; return the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figs.items():
        path = out_dir / f"{name}.{fmt}"
        try:
            fig.savefig(path, format=fmt)
        finally:
            fig.clear()
        paths.append(path)
    return paths

