"""The interactive 3D scene of ``kbplan report``: the crane, cable, payload and every obstacle
shape of a result file as plotly traces, with a time slider over the plan's samples and the
executed payload paths beside it (``scene_figure``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from kbplan.crane import symbolic as sym

if TYPE_CHECKING:
    from kbplan.io.result import Result, Run


class Executed(Protocol):
    """What the scene draws of an executed motion (``kbplan.io.report.StoredSimulation``)."""

    name: str
    payload: np.ndarray

#: frames of the 3D scene's slider at most (evenly spaced plan samples, the last included)
MAX_FRAMES = 120
#: point indices in Run.crane_points (POINT_NAMES order)
_BASE, _PIVOT, _KNUCKLE, _EXT, _TIP, _PAYLOAD, _ICB, _ICE, _OCB, _OCE = range(len(sym.POINT_NAMES))
#: the crane's drawn polylines: (name, chains, colour, width)
_CRANE = (("column and booms", ([_BASE, _PIVOT], [_PIVOT, _KNUCKLE, _EXT, _TIP]), "#1f4e79", 9),
          ("cylinders", ([_ICB, _ICE], [_OCB, _OCE]), "#5b9bd5", 5),
          ("cable", ([_TIP, _PAYLOAD],), "#333333", 2))
_OBSTACLE_COLOURS = ("#fc8d62", "#66c2a5", "#8da0cb", "#e78ac3", "#a6d854", "#ffd92f")
RUN_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def nums(a: Any) -> Any:
    """Lists of floats for JSON, non-finite values as null (plotly leaves a gap)."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0:
        v = float(arr)
        return round(v, 6) if math.isfinite(v) else None
    return [nums(v) for v in arr]


def _polyline(P: np.ndarray, chains) -> tuple[list, list, list]:
    """x, y, z of chains of points, separated by gaps (None)."""
    xs: list = []
    ys: list = []
    zs: list = []
    for ch in chains:
        for i in ch:
            xs.append(round(float(P[i, 0]), 5))
            ys.append(round(float(P[i, 1]), 5))
            zs.append(round(float(P[i, 2]), 5))
        xs.append(None)
        ys.append(None)
        zs.append(None)
    return xs, ys, zs


def frame_indices(n: int, most: int = MAX_FRAMES) -> list[int]:
    """At most ``most`` sample indices of ``n``, evenly spread, the first and last included."""
    if n <= most:
        return list(range(n))
    return sorted({int(round(v)) for v in np.linspace(0, n - 1, most)})


# -- the 3D scene ------------------------------------------------------------------------------
def _obstacle_traces(result: Result, t: float, extent) -> list[tuple[dict, bool]]:
    """(surface trace, moves) per drawn surface of every obstacle at time t."""
    from kbplan.io.drawing import drawn_obstacles
    from kbplan.ocp.constraints.shapes import surfaces

    out = []
    for j, (name, shape, avoided) in enumerate(drawn_obstacles(result)):
        col = _OBSTACLE_COLOURS[j % len(_OBSTACLE_COLOURS)] if avoided else "#9e9e9e"
        opacity = 0.45 if avoided else 0.2
        if name == "ground":  # a plane under everything: earth-coloured, faint
            col, opacity = "#b5a27f", 0.25 if avoided else 0.12
        label = name if avoided else f"{name} (reported)"
        for n, (X, Y, Z) in enumerate(surfaces(shape, t, extent)):
            out.append(({"type": "surface", "x": nums(X), "y": nums(Y), "z": nums(Z),
                         "name": label, "legendgroup": f"obstacle {j}",
                         "showlegend": n == 0, "showscale": False, "hoverinfo": "name",
                         "opacity": opacity,
                         "colorscale": [[0, col], [1, col]], "surfacecolor": nums(0 * X)},
                        bool(shape.motion.moves)))
    return out


def _extent(result: Result, sims: list[Executed]) -> tuple[np.ndarray, np.ndarray]:
    from kbplan.io.drawing import drawn_obstacles
    from kbplan.ocp.constraints.shapes import bounding_points

    pts = [np.asarray(r.crane_points, float).reshape(-1, 3) for r in result.runs]
    pts += [np.asarray(s.payload, float).reshape(-1, 3) for s in sims]
    t_end = float(result.runs[0].t[-1]) if result.runs else 0.0
    for _n, shape, _a in drawn_obstacles(result):
        for tt in (0.0, t_end):
            pts.append(bounding_points(shape, tt).reshape(-1, 3))
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        return np.full(3, -1.0), np.ones(3)
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.05 * max(float((hi - lo).max()), 1.0)
    return lo - pad, hi + pad


def scene_figure(result: Result, run: Run, sims: list[Executed]) -> dict:
    """The plotly figure (data, layout, frames) of ``run``'s motion in 3D: the crane (column,
    booms, cylinders), cable and payload moving with a time slider and a play button; the
    planned payload path, every executed one, start and goal; every obstacle (moving ones
    move)."""
    P = np.asarray(run.crane_points, dtype=float)
    t = np.asarray(run.t, dtype=float)
    lo, hi = _extent(result, sims)
    data, moving = _scene_traces(result, run, sims, P)
    first_obstacle = len(data)
    for k, (tr, moves) in enumerate(_obstacle_traces(result, float(t[0]), (lo, hi))):
        data.append(tr)
        if moves:
            moving.append(first_obstacle + k)
    frames, steps = _scene_frames(result, P, t, moving, first_obstacle, (lo, hi))
    return {"data": data, "layout": _scene_layout(result, run, t, lo, hi, len(frames), steps),
            "frames": frames}


def _scene_traces(result: Result, run: Run, sims: list[Executed],
                  P: np.ndarray) -> tuple[list[dict], list[int]]:
    """The crane, cable and payload at the start (traces 0-3, moved by the frames), the
    planned and executed payload paths, start and goal: (the traces, the moved ones)."""
    data: list[dict] = []
    for name, chains, col, w in _CRANE:  # traces 0-2: the crane, moved by the frames
        x, y, z = _polyline(P[0], chains)
        data.append({"type": "scatter3d", "mode": "lines", "x": x, "y": y, "z": z,
                     "name": name, "line": {"color": col, "width": w}, "hoverinfo": "name"})
    data.append({"type": "scatter3d", "mode": "markers", "name": "payload",  # trace 3
                 "x": [float(P[0, _PAYLOAD, 0])], "y": [float(P[0, _PAYLOAD, 1])],
                 "z": [float(P[0, _PAYLOAD, 2])],
                 "marker": {"size": 6, "color": "#d62728"}})
    moving: list[int] = list(range(4))
    pay = np.asarray(run.payload, dtype=float)
    data.append({"type": "scatter3d", "mode": "lines", "name": f"planned payload path ({run.name})",
                 "x": nums(pay[:, 0]), "y": nums(pay[:, 1]), "z": nums(pay[:, 2]),
                 "line": {"color": "#555555", "width": 3, "dash": "dash"}})
    for i, s in enumerate(sims):
        p = np.asarray(s.payload, dtype=float)[::max(1, len(s.payload) // 400)]
        data.append({"type": "scatter3d", "mode": "lines", "name": f"executed: {s.name}",
                     "x": nums(p[:, 0]), "y": nums(p[:, 1]), "z": nums(p[:, 2]),
                     "line": {"color": RUN_COLOURS[(i + 1) % len(RUN_COLOURS)], "width": 2}})
    lim = result.limits or {}
    for key, sym_, col in (("start", "circle", "#2ca02c"), ("goal", "diamond", "#d62728")):
        if key in lim:
            q = np.asarray(lim[key], dtype=float).reshape(3)
            data.append({"type": "scatter3d", "mode": "markers", "name": key,
                         "x": [float(q[0])], "y": [float(q[1])], "z": [float(q[2])],
                         "marker": {"size": 5, "symbol": sym_, "color": col}})
    return data, moving


def _scene_frames(result: Result, P: np.ndarray, t: np.ndarray, moving: list[int],
                  first_obstacle: int, extent: tuple) -> tuple[list[dict], list[dict]]:
    """The animation's frames (the crane, the payload, the moving obstacles) and the
    slider's steps."""
    frames, steps = [], []
    for k in frame_indices(len(t)):
        fd: list[dict] = []
        for _name, chains, _c, _w in _CRANE:
            x, y, z = _polyline(P[k], chains)
            fd.append({"x": x, "y": y, "z": z})
        fd.append({"x": [float(P[k, _PAYLOAD, 0])], "y": [float(P[k, _PAYLOAD, 1])],
                   "z": [float(P[k, _PAYLOAD, 2])]})
        if len(moving) > 4:
            at = _obstacle_traces(result, float(t[k]), extent)
            fd += [{"x": at[i - first_obstacle][0]["x"], "y": at[i - first_obstacle][0]["y"],
                    "z": at[i - first_obstacle][0]["z"]} for i in moving[4:]]
        name = f"{t[k]:.2f}"
        frames.append({"name": name, "data": fd, "traces": moving})
        steps.append({"label": f"{t[k]:.1f}", "method": "animate",
                      "args": [[name], {"mode": "immediate", "frame": {"duration": 0,
                                                                      "redraw": True},
                                        "transition": {"duration": 0}}]})
    return frames, steps


def _scene_layout(result: Result, run: Run, t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  n_frames: int, steps: list[dict]) -> dict:
    """The scene's axes (equal scales), camera, play / pause buttons and time slider."""
    span = np.maximum(hi - lo, 1e-3)
    aspect = span / span.max()
    frame_ms = max(20, int(1000 * float(t[-1] - t[0]) / max(n_frames - 1, 1)))
    return {
        "title": {"text": f"{result.scenario_name}: {run.name}, t = 0 to {t[-1]:.2f} s"},
        "height": 640, "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
        "legend": {"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        "scene": {"xaxis": {"title": {"text": "x [m]"}, "range": nums([lo[0], hi[0]])},
                  "yaxis": {"title": {"text": "y [m]"}, "range": nums([lo[1], hi[1]])},
                  "zaxis": {"title": {"text": "z [m]"}, "range": nums([lo[2], hi[2]])},
                  "aspectmode": "manual",
                  "aspectratio": {"x": float(aspect[0]), "y": float(aspect[1]),
                                  "z": float(aspect[2])},
                  "camera": {"eye": {"x": -1.3, "y": -1.5, "z": 0.9}}},
        "updatemenus": [{"type": "buttons", "showactive": False, "x": 0.02, "y": 0.02,
                         "xanchor": "left", "yanchor": "bottom", "direction": "left",
                         "buttons": [
                             {"label": "play", "method": "animate",
                              "args": [None, {"frame": {"duration": frame_ms, "redraw": True},
                                              "transition": {"duration": 0},
                                              "fromcurrent": True, "mode": "immediate"}]},
                             {"label": "pause", "method": "animate",
                              "args": [[None], {"frame": {"duration": 0, "redraw": False},
                                                "mode": "immediate"}]}]}],
        "sliders": [{"active": 0, "x": 0.15, "len": 0.83, "y": 0.02, "yanchor": "bottom",
                     "currentvalue": {"prefix": "t [s] = "}, "steps": steps}],
    }
