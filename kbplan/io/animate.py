"""An animation of a plan (``kbplan animate``): the crane, cable, payload and every obstacle
(sphere, box, cylinder, half-space, the ground; a moving one where it is at each frame's time)
in 3D beside a top view, the time in the corner; 1200 x 600 pixels. GIF through Pillow; MP4
through ffmpeg when it is installed. Frames are evenly spaced in time (``fps`` per second of
plan, the first at t = 0 and the last at the end); the crane points are interpolated linearly
between the samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter, writers
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from kbplan.crane import symbolic as sym
from kbplan.errors import KbplanError, UsageError
from kbplan.io.drawing import OBSTACLE_COLOURS, drawn_obstacles
from kbplan.io.result import Result, Run
from kbplan.ocp.constraints.shapes import bounding_points, surfaces

FORMATS = (".gif", ".mp4")
# point indices in Run.crane_points (POINT_NAMES order)
_BASE, _PIVOT, _KNUCKLE, _EXT, _TIP, _PAYLOAD, _ICB, _ICE, _OCB, _OCE = range(len(sym.POINT_NAMES))
_CHAINS = ([_BASE, _PIVOT], [_PIVOT, _KNUCKLE, _EXT, _TIP], [_ICB, _ICE], [_OCB, _OCE],
           [_TIP, _PAYLOAD])
_WIDTHS = (3.0, 3.0, 1.6, 1.6, 0.8)


def frame_times(t: np.ndarray, fps: float) -> np.ndarray:
    """Frame instants: ``fps`` per second of the plan, from its first to its last sample."""
    t0, t1 = float(t[0]), float(t[-1])
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    ts = t0 + np.arange(n) / fps
    if ts[-1] < t1 - 1e-9:
        ts = np.append(ts, t1)  # the last frame shows the end of the plan
    return ts


def _points_at(run: Run, ts: np.ndarray) -> np.ndarray:
    t = np.asarray(run.t, dtype=float)
    P = np.asarray(run.crane_points, dtype=float)
    out = np.empty((len(ts), *P.shape[1:]))
    for i in range(P.shape[1]):
        for j in range(3):
            out[:, i, j] = np.interp(ts, t, P[:, i, j])
    return out


def _draw_obstacle(ax, top, shape, avoided: bool, j: int, t: float, extent) -> list:
    """Draw one obstacle (any shape) at time t in the 3D axes and the top view; returns the
    artists (removed and redrawn per frame when the obstacle moves). An obstacle reported, not
    kept clear, is grey."""
    col = OBSTACLE_COLOURS[j % len(OBSTACLE_COLOURS)] if avoided else "0.5"
    out: list = []
    for X, Y, Z in surfaces(shape, t, extent):
        out.append(ax.plot_surface(X, Y, Z, color=col, alpha=0.3 if avoided else 0.15,
                                   linewidth=0))
        out += top.plot(X.T, Y.T, color=col, lw=0.6, alpha=0.5)
        out += top.plot(X, Y, color=col, lw=0.6, alpha=0.5)
    return out


def _check_output(out: Path, fps: float) -> None:
    """Refuse an unknown format, an fps out of range or an MP4 without ffmpeg."""
    if out.suffix.lower() not in FORMATS:
        raise UsageError(f"--out {out}: the animation is a .gif or .mp4 file")
    if not (math.isfinite(fps) and 0 < fps <= 120):
        raise UsageError(f"--fps {fps:g}: allowed 0 < fps <= 120")
    if out.suffix.lower() == ".mp4" and not writers.is_available("ffmpeg"):
        raise KbplanError(f"{out}: MP4 needs ffmpeg, which is not installed; write a .gif "
                          "instead (--out FILE.gif)")


def _scene_box(P: np.ndarray, pay: np.ndarray, shapes: list,
               ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner of the box holding the crane, the payload path and every
    obstacle (a moving one at the first and the last frame), padded by 5 %."""
    bound = [bounding_points(sh, tt).reshape(-1, 3) for _n, sh, _a in shapes
             for tt in ((ts[0], ts[-1]) if sh.motion.moves else (ts[0],))]
    allp = np.concatenate([P.reshape(-1, 3), pay, *bound])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.05 * float((hi - lo).max() or 1.0)
    return lo - pad, hi + pad


def _set_up_axes(ax, top, lo: np.ndarray, hi: np.ndarray) -> None:
    """Limits, labels and the view of the 3D axes and the top view."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1e-3)))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.zaxis.set_rotate_label(False)  # upright, read from below as the other labels
    ax.set_zlabel("z [m]", rotation=90)
    ax.view_init(elev=28, azim=-130)
    top.set_xlim(lo[0], hi[0])
    top.set_ylim(lo[1], hi[1])
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("top view")
    top.grid(alpha=0.3)


def _draw_obstacles(ax, top, shapes: list, t0: float,
                    extent) -> tuple[dict[int, list], list[tuple[int, object]]]:
    """Every obstacle at t0 with its legend entry; returns the artists of each (by index) and
    the (index, shape) of the moving ones, redrawn per frame."""
    moving: list[tuple[int, object]] = []
    drawn: dict[int, list] = {}
    for j, (name, shape, avoided) in enumerate(shapes):
        drawn[j] = _draw_obstacle(ax, top, shape, avoided, j, t0, extent)
        top.plot([], [], color=OBSTACLE_COLOURS[j % len(OBSTACLE_COLOURS)] if avoided
                 else "0.5", lw=4, alpha=0.5, label=name if avoided else f"{name} (reported)")
        if shape.motion.moves:
            moving.append((j, shape))
    return drawn, moving


def _save(anim: FuncAnimation, fig: Figure, out: Path, fps: float, dpi: int,
          progress: Callable[[int, int], None] | None) -> None:
    """Write the animation through a temporary file beside ``out`` (no half-written file
    under the final name when it fails or is interrupted)."""
    writer = PillowWriter(fps=fps) if out.suffix.lower() == ".gif" else FFMpegWriter(fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        anim.save(str(tmp), writer=writer, dpi=dpi, progress_callback=progress)
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        fig.clear()


def animate(result: Result, run: Run, out: Path, fps: float = 10.0, dpi: int = 100,
            progress: Callable[[int, int], None] | None = None) -> tuple[Path, int]:
    """Render ``run`` to ``out`` (.gif or .mp4); returns (path, number of frames)."""
    out = Path(out)
    _check_output(out, fps)
    ts = frame_times(np.asarray(run.t), fps)
    P = _points_at(run, ts)
    pay = np.asarray(run.payload, dtype=float)
    shapes = drawn_obstacles(result)

    fig = Figure(figsize=(12, 6), dpi=dpi)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    lo, hi = _scene_box(P, pay, shapes, ts)
    _set_up_axes(ax, top, lo, hi)
    drawn, moving = _draw_obstacles(ax, top, shapes, float(ts[0]), (lo, hi))
    ax.plot(pay[:, 0], pay[:, 1], pay[:, 2], color="0.6", lw=1.0, ls="--")
    top.plot(pay[:, 0], pay[:, 1], color="0.6", lw=1.0, ls="--", label="payload path")
    lines3 = [ax.plot([], [], [], color="C0", lw=w, solid_capstyle="round")[0] for w in _WIDTHS]
    lines2 = [top.plot([], [], color="C0", lw=w)[0] for w in _WIDTHS]
    (dot3,) = ax.plot([], [], [], "o", color="C3", ms=6)
    (dot2,) = top.plot([], [], "o", color="C3", ms=6, label="payload")
    top.legend(loc="upper right", fontsize="small")
    clock = fig.text(0.01, 0.97, "", fontsize="large", family="monospace", va="top")
    fig.suptitle(f"{result.scenario_name}: {run.name}")
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.1, top=0.88, wspace=0.15)

    def draw(i: int):
        p = P[i]
        for ln3, ln2, ch in zip(lines3, lines2, _CHAINS, strict=True):
            ln3.set_data_3d(p[ch, 0], p[ch, 1], p[ch, 2])
            ln2.set_data(p[ch, 0], p[ch, 1])
        dot3.set_data_3d([p[_PAYLOAD, 0]], [p[_PAYLOAD, 1]], [p[_PAYLOAD, 2]])
        dot2.set_data([p[_PAYLOAD, 0]], [p[_PAYLOAD, 1]])
        clock.set_text(f"t = {ts[i]:5.2f} s")
        for j, shape in moving:  # a moving obstacle where it is at this frame's time
            for artist in drawn[j]:
                artist.remove()
            drawn[j] = _draw_obstacle(ax, top, shape, shapes[j][2], j, float(ts[i]), (lo, hi))
        return [*lines3, *lines2, dot3, dot2, clock]

    anim = FuncAnimation(fig, draw, frames=len(ts), blit=False)
    _save(anim, fig, out, fps, dpi, progress)
    return out, len(ts)
