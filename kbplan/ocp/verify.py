"""Independent check of the planner's clearances with the coal collision library.

After every solve the planned motion is resampled every ``RESAMPLE_DT`` s (the joint coordinates
q interpolated linearly between the nodes: exactly the position path of explicit Euler, where
q_(k+1) = q_k + dt q'_k; a close approximation for RK4), and the signed distance of every crane
part (a capsule or a ball, ``kbplan.crane.collision``) from every obstacle at its own time is
computed by coal's GJK/EPA (negative: penetration depth). The planner's own distance functions
(``kbplan.ocp.constraints.shapes``) are thus checked by someone else's code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kbplan.crane.collision import GROUND_EXEMPT, PART_NAMES, Part
from kbplan.ocp import coal_batch
from kbplan.ocp.constraints.obstacles import Obstacle
from kbplan.ocp.constraints.shapes import Box, HalfSpace, Shape, Sphere, VerticalCylinder

RESAMPLE_DT = 0.01  # s
_EYE = np.eye(3)


@dataclass
class PartClearance:
    """Verified clearance ``values`` (samples, parts, obstacles), m, at times ``t`` (samples,);
    NaN for a pair not checked (the column's foot on the ground)."""

    t: np.ndarray
    values: np.ndarray
    parts: tuple[str, ...]
    obstacles: tuple[str, ...]

    def least_per_part(self) -> dict[str, float]:
        """Each part's least clearance from any obstacle (the parts checked at all), m: the
        ``min_clearance_<part>_m`` metric of plans and executed motions."""
        least = self.min_per_pair()
        out = {n: float(least[j].min()) for j, n in enumerate(self.parts)}
        return {n: v for n, v in out.items() if np.isfinite(v)}

    def min_per_pair(self) -> np.ndarray:
        """(parts, obstacles): the least clearance over the samples."""
        if self.values.size == 0:
            return np.full(self.values.shape[1:], np.inf)
        with np.errstate(invalid="ignore"):
            v = np.where(np.isnan(self.values), np.inf, self.values)
        return v.min(axis=0)


def resample(t: np.ndarray, Q: np.ndarray, dt: float = RESAMPLE_DT) -> tuple[np.ndarray, ...]:
    """Times every ``dt`` over [t_0, t_N] (the end included) and q linearly interpolated."""
    n = int(np.floor((t[-1] - t[0]) / dt + 1e-9))
    ts = t[0] + dt * np.arange(n + 1)
    if ts[-1] < t[-1] - 1e-12:
        ts = np.append(ts, t[-1])
    Qs = np.column_stack([np.interp(ts, t, Q[:, j]) for j in range(Q.shape[1])])
    return ts, Qs


def _coal_obstacle(shape: Shape, time: float):
    """The coal geometry and transform of an obstacle's shape at ``time``, made from
    ``_obstacle_record`` (the numbers the compiled loop builds the same objects from)."""
    import coal

    kind, a, R, c = _obstacle_record(shape, time)
    cb = coal_batch
    if kind == cb.HALFSPACE:
        return coal.Halfspace(np.array(a[:3]), a[3]), coal.Transform3s()
    geometry = {cb.SPHERE: lambda: coal.Sphere(a[0]), cb.BOX: lambda: coal.Box(*a[:3]),
                cb.CYLINDER: lambda: coal.Cylinder(a[0], a[1])}[kind]()
    return geometry, coal.Transform3s(R, c)


def _obstacle_record(shape: Shape, time: float) -> tuple[int, list[float], np.ndarray,
                                                       np.ndarray]:
    """What ``_coal_obstacle`` makes, for the compiled loop (``kbplan.ocp.coal_batch``): the
    shape's kind, its constructor's numbers, its transform's rotation and translation."""
    cb = coal_batch
    c = np.asarray(shape.motion.anchor_np(shape.anchor, time), dtype=float)
    if isinstance(shape, Sphere):
        return cb.SPHERE, [shape.radius, 0.0, 0.0, 0.0], np.eye(3), c
    if isinstance(shape, Box):
        cy, sy = np.cos(shape.yaw), np.sin(shape.yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        return cb.BOX, [*map(float, shape.size), 0.0], R, c
    if isinstance(shape, VerticalCylinder):
        return cb.CYLINDER, [shape.radius, shape.height, 0.0, 0.0], np.eye(3), c
    if isinstance(shape, HalfSpace):
        n = np.asarray(shape.normal, dtype=float)
        return cb.HALFSPACE, [*n.tolist(), float(n @ c)], np.eye(3), np.zeros(3)
    raise TypeError(type(shape).__name__)


def _align_z(d: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis to the unit vector d."""
    return _align_z_many(np.asarray(d, dtype=float)[None])[0]


def _align_z_many(D: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) taking the z axis to the unit vectors D (n, 3): R = I + s K +
    (1 - c) K^2, K the cross-product matrix of z x d / s, s = |z x d|, c = z . d (a half
    turn about x where d is (anti)parallel to z); row by row the same operations as one
    vector at a time, so the same bits."""
    z = np.array([0.0, 0.0, 1.0])
    V = np.cross(z, D)
    S = np.sqrt(V[:, 0] * V[:, 0] + V[:, 1] * V[:, 1] + V[:, 2] * V[:, 2])
    C = D @ z
    K = np.zeros((len(D), 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -V[:, 2], V[:, 1]
    K[:, 1, 0], K[:, 1, 2] = V[:, 2], -V[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -V[:, 1], V[:, 0]
    small = S < 1e-12
    Ss = np.where(small, 1.0, S)[:, None, None]
    K = K / Ss
    R = np.eye(3)[None] + Ss * K + (1 - C)[:, None, None] * (K @ K)
    R[small] = np.where((C[small] > 0)[:, None, None], np.eye(3), np.diag([1.0, -1.0, -1.0]))
    return R


def _part_frames(part: Part, a: np.ndarray, b: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every sample of a part's points a, b (n, 3): its capsule's length (0: a ball),
    rotation (n, 3, 3) and centre (n, 3), as ``_coal_part`` makes them one at a time."""
    n = len(a)
    if b is None:
        return np.zeros(n), np.broadcast_to(np.eye(3), (n, 3, 3)), a
    d = b - a
    L = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    cap = L >= 1e-9
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    if cap.any():
        R[cap] = _align_z_many(d[cap] / L[cap, None])
    centre = np.where(cap[:, None], (a + b) / 2, a)
    return np.where(cap, L, 0.0), R, centre


def _coal_part(part: Part, a: np.ndarray, b: np.ndarray | None):
    import coal

    if b is None:
        return coal.Sphere(part.radius), coal.Transform3s(np.eye(3), a)
    d = b - a
    L = float(np.linalg.norm(d))
    if L < 1e-9:
        return coal.Sphere(part.radius), coal.Transform3s(np.eye(3), a)
    return coal.Capsule(part.radius, L), coal.Transform3s(_align_z(d / L), (a + b) / 2)


def _distance(part_geometry, obstacle_geometry):
    """``coal.distance`` of two geometries as a ``ComputeDistance`` is called: (tf1, tf2,
    request, result); for a geometry that is new at every sample (a moving half-space)."""
    import coal

    def f(tf1, tf2, req, res):
        return coal.distance(part_geometry, tf1, obstacle_geometry, tf2, req, res)

    return f


def part_points(model, Q: np.ndarray, p: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Crane points (samples, 3) by name for joint coordinates Q (samples, 10), with the crane
    parameters ``p`` (default the model's)."""
    P = model.crane_points_many(Q, p)
    from kbplan.crane.model import POINT_NAMES

    return {n: P[:, i] for i, n in enumerate(POINT_NAMES)}


#: a part's frames at every sample: (radius, finite samples, capsule length (0: a ball),
#: rotation (n, 3, 3), centre (n, 3))
Frames = tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _frames(parts: dict[str, Part], names: tuple[str, ...], pts: dict[str, np.ndarray]
            ) -> list[Frames]:
    """Every part's capsule frames at every sample in one go (numpy: the capsules' points
    stacked, row by row the same operations)."""
    oks, ends = [], []
    for n in names:
        part = parts[n]
        a = pts[part.a]
        b = None if part.b is None else pts[part.b]
        ok = np.all(np.isfinite(a), axis=1)
        if b is not None:
            ok &= np.all(np.isfinite(b), axis=1)
        oks.append(ok)
        ends.append((np.where(ok[:, None], a, 0.0), None if b is None else
                     np.where(ok[:, None], b, 0.0)))
    capsules = [j for j, (_a, b) in enumerate(ends) if b is not None]
    stacked = {}
    if capsules:
        nt = len(oks[0])
        L, R, centre = _part_frames(parts[names[capsules[0]]],
                                    np.concatenate([ends[j][0] for j in capsules]),
                                    np.concatenate([ends[j][1] for j in capsules]))
        stacked = {j: (L[m * nt:(m + 1) * nt], R[m * nt:(m + 1) * nt],
                       centre[m * nt:(m + 1) * nt]) for m, j in enumerate(capsules)}
    frames = []
    for j, n in enumerate(names):
        L, R, centre = stacked[j] if j in stacked else _part_frames(parts[n], ends[j][0], None)
        frames.append((parts[n].radius, oks[j], L, R, centre))
    return frames


def _asked(frames: list[Frames], moving: bool) -> list[np.ndarray]:
    """Per part, the samples coal is asked at: a part whose frame is the previous sample's,
    bit for bit (the column, which slews about its own axis), with every obstacle still,
    takes the previous sample's values, as coal would compute them again from the same
    inputs."""
    asked = []
    for _r, ok, L, R, centre in frames:
        nt = len(ok)
        same = np.zeros(nt, dtype=bool)
        if not moving and nt > 1:
            bits = np.column_stack([L.view(np.uint64), R.reshape(nt, 9).view(np.uint64),
                                    np.ascontiguousarray(centre).view(np.uint64)])
            same[1:] = np.all(bits[1:] == bits[:-1], axis=1) & ok[1:] & ok[:-1]
        asked.append(ok & ~same)
    return asked


def _coal_columns(frames: list[Frames], fixed: list) -> list[tuple]:
    """Per part: its capsule and ball, each one's distance function with every obstacle of a
    fixed geometry (``fixed``; None where new per sample), and its transform."""
    import coal

    cols = []
    for radius, _ok, _L, _R, _c in frames:
        cap, ball = coal.Capsule(radius, 1.0), coal.Sphere(radius)
        calc = [[coal.ComputeDistance(g, f[0]) if f is not None else None for f in fixed]
                for g in (cap, ball)]
        cols.append((cap, ball, calc, coal.Transform3s()))
    return cols


def _coal_rows(col: tuple, frame: Frames, todo: np.ndarray, cj: list[int], static: list,
               geos: list | None, req, res) -> np.ndarray:
    """coal from Python: one part's distances (len(todo), len(cj)) at the samples ``todo``
    from the obstacles ``cj``; per sample only the part's transform and a capsule's half
    length (its length / 2, as coal's constructor sets it) change, and ``res`` is cleared
    only where it matters (see ``verify``)."""
    cap, ball, calc, pt = col
    _r, _ok, L, R, centre = frame
    clear = res.clear
    if geos is None:
        pc = [(calc[0][i], static[i][1]) for i in cj]
        pb = [(calc[1][i], static[i][1]) for i in cj]
    rows = []
    for h, Rm, c, s in zip((L[todo] / 2).tolist(), list(R[todo]), list(centre[todo]),
                           todo.tolist(), strict=True):
        if h:
            cap.halfLength = h
            pt.setTransform(Rm, c)
        else:
            pt.setTransform(_EYE, c)
        if geos is not None:
            k, pg, g = (0, cap, geos[s]) if h else (1, ball, geos[s])
            pairs = [(calc[k][i] if calc[k][i] is not None
                      else _distance(pg, g[i][0]), g[i][1]) for i in cj]
        else:
            pairs = pc if h else pb
        row = [f(pt, ot, req, res) for f, ot in pairs]
        if not min(row) > 0:
            row = [(clear(), f(pt, ot, req, res))[1] for f, ot in pairs]
            clear()
        rows.append(row)
    return np.array(rows)


def verify(parts: dict[str, Part], obstacles: list[Obstacle], model, t: np.ndarray,
           Q: np.ndarray, dt: float = RESAMPLE_DT, p: np.ndarray | None = None) -> PartClearance:
    """coal's signed distance of every part from every obstacle on the resampled motion; the
    part positions from the crane parameters ``p`` (default the model's: a simulated plant
    passes its own, whose cable length may be scaled; the radii are the crane file's).

    One coal geometry per obstacle and per part, each pair's distance function looked up
    once (coal.ComputeDistance: the same function and solver settings as coal.distance); per
    sample only the transforms (and a capsule's half length) change. A moving half-space's
    geometry is its plane: new per sample. Each ComputeDistance is asked the same in the same
    order as sample by sample. The DistanceResult is cleared only where it matters: one that
    holds a distance <= 0 answers every further query with that distance (coal's
    DistanceRequest.isSatisfied; a positive one is never read), so a sample with any distance
    <= 0 (or NaN) is asked again with the result cleared before every query."""
    import coal

    ts, Qs = resample(t, Q, dt)
    pts = part_points(model, Qs, p)
    names = tuple(n for n in PART_NAMES if n in parts)
    out = np.full((len(ts), len(names), len(obstacles)), np.nan)
    req = coal.DistanceRequest()
    # not checked (NaN): the column's foot against the ground it stands on, unless kept
    skip = [[o.is_ground and n in GROUND_EXEMPT and n not in o.kept for n in names]
            for o in obstacles]
    static = [None if o.shape.motion.moves else _coal_obstacle(o.shape, 0.0) for o in obstacles]
    frames = _frames(parts, names, pts)
    checked = [[i for i in range(len(obstacles)) if not skip[i][j]] for j in range(len(names))]
    res = coal.DistanceResult()
    fixed = [static[i] if static[i] is not None
             else None if isinstance(o.shape, HalfSpace) else _coal_obstacle(o.shape, 0.0)
             for i, o in enumerate(obstacles)]
    cols = _coal_columns(frames, fixed)
    moving = any(g is None for g in static)
    asked = _asked(frames, moving)
    geos = None  # the obstacles' geometry at every sample, where any moves
    if moving:
        geos = [[g if g is not None else _coal_obstacle(o.shape, float(time))
                 for g, o in zip(static, obstacles, strict=True)] for time in ts]
    res.clear()
    # still obstacles: every part's samples in one compiled call (the same coal objects and
    # queries, the result cleared before each; kbplan.ocp.coal_batch), where it is built
    compiled = not moving and coal_batch.available()
    records = [_obstacle_record(o.shape, 0.0) for o in obstacles] if compiled else []
    for j, (_r, ok, L, R, centre) in enumerate(frames):
        cj = checked[j]
        todo = np.flatnonzero(asked[j])
        if not cj or not len(todo):
            continue
        vals = None
        if compiled:
            rec = [records[i] for i in cj]
            vals = coal_batch.part_distances(
                L[todo] / 2, R[todo], centre[todo], _r, np.array([r[0] for r in rec]),
                np.array([r[1] for r in rec]), np.array([r[2] for r in rec]),
                np.array([r[3] for r in rec]))
        if vals is None:  # coal from Python: moving obstacles, no compiled loop, or it threw
            vals = _coal_rows(cols[j], frames[j], todo, cj, static, geos, req, res)
        # every sample the part is checked at takes the values of the last one asked
        last = np.cumsum(asked[j]) - 1
        out[np.ix_(np.flatnonzero(ok), [j], cj)] = vals[last[ok]][:, None, :]
    return PartClearance(ts, out, names, tuple(o.name for o in obstacles))
