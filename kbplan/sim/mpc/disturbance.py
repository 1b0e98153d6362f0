"""What the closed loop's planner does not know: force gusts on the payload and spheres that
move differently from what was planned or appear at a given time; their command-line specs;
and the scenarios the controller plans with and the executed motion is judged against."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kbplan.errors import KbplanError
from kbplan.ocp.scenario import Scenario, Sphere


@dataclass
class Gust:
    """A force ``force`` (N, world x, y, z) on the payload from ``t`` for ``duration`` s."""

    t: float
    duration: float
    force: tuple[float, float, float]

    def at(self, t: float) -> np.ndarray:
        on = self.t <= t + 1e-12 and t < self.t + self.duration - 1e-12
        return np.asarray(self.force, dtype=float) if on else np.zeros(3)


@dataclass
class MovingSphere:
    """A sphere whose true centre moves with ``velocity`` (m/s) from ``moves_at`` to
    ``stops_at`` (s), starting at ``center``. The planner knows it only from ``appears_at``
    on (then it sees where it is and how fast it moves); before, a scenario obstacle it
    ``replaces`` (name) is planned where the scenario puts it, a new one not at all."""

    center: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moves_at: float = 0.0
    stops_at: float = math.inf
    appears_at: float = 0.0
    name: str = ""
    replaces: str | None = None

    def center_at(self, t: np.ndarray | float) -> np.ndarray:
        """The true centre at time(s) t, (3,) or (n, 3)."""
        tt = np.clip(np.asarray(t, dtype=float) - self.moves_at, 0.0,
                     self.stops_at - self.moves_at)
        return np.asarray(self.center) + tt[..., None] * np.asarray(self.velocity)

    def speed_at(self, t: float) -> float:
        return float(np.linalg.norm(self.velocity)) if self.moves_at <= t < self.stops_at \
            else 0.0



# --- parsing of the command line's specs -------------------------------------------------

def _kv(spec: str, what: str) -> dict[str, str]:
    out = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        if "=" not in part:
            raise KbplanError(f"{what} {spec!r}: {part!r} is not key=value")
        k, v = part.split("=", 1)
        out[k.strip().lower()] = v.strip()
    return out


def _num(d: dict[str, str], key: str, what: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise KbplanError(f"{what}: {key}= missing")
        return default
    try:
        v = float(d.pop(key))
    except ValueError:
        raise KbplanError(f"{what}: {key} must be a number") from None
    if math.isnan(v):
        raise KbplanError(f"{what}: {key} must be a number")
    return v


def _vec(d: dict[str, str], key: str, what: str, default: tuple | None = None) -> tuple:
    if key not in d:
        if default is None:
            raise KbplanError(f"{what}: {key}=X/Y/Z missing")
        return default
    raw = d.pop(key)
    try:
        v = tuple(float(a) for a in raw.split("/"))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(a) for a in v):
        raise KbplanError(f"{what}: {key}={raw!r} must be three numbers X/Y/Z")
    return v


def parse_disturbance(spec: str) -> Gust | MovingSphere:
    """``gust:t=1.5,duration=0.5,force=2000/0/0`` or
    ``sphere:center=X/Y/Z,radius=R[,velocity=VX/VY/VZ][,moves_at=S][,stops_at=S]
    [,appears_at=S][,name=N][,replaces=NAME]``."""
    kind, _, rest = spec.partition(":")
    kind = kind.strip().lower()
    what = f"--disturbance {spec!r}"
    d = _kv(rest, "--disturbance")
    if kind == "gust":
        g = Gust(_num(d, "t", what), _num(d, "duration", what), _vec(d, "force", what))
    elif kind == "sphere":
        name, replaces = d.pop("name", ""), d.pop("replaces", None)
        g = MovingSphere(_vec(d, "center", what), _num(d, "radius", what),
                         _vec(d, "velocity", what, (0.0, 0.0, 0.0)),
                         _num(d, "moves_at", what, 0.0), _num(d, "stops_at", what, math.inf),
                         _num(d, "appears_at", what, 0.0), name, replaces)
    else:
        raise KbplanError(f"{what}: kind {kind!r}: allowed gust, sphere")
    if d:
        raise KbplanError(f"{what}: unknown key(s) {', '.join(sorted(d))}")
    return g


def parse_noise(spec: str) -> tuple[float, float]:
    """``q=STD,qd=STD`` -> (std on q, std on q')."""
    d = _kv(spec, "--noise")
    q, qd = _num(d, "q", f"--noise {spec!r}", 0.0), _num(d, "qd", f"--noise {spec!r}", 0.0)
    if d:
        raise KbplanError(f"--noise {spec!r}: unknown key(s) {', '.join(sorted(d))}; "
                          "allowed q, qd")
    return q, qd


def _sphere(sc: Scenario, **fields: object) -> Sphere:
    return Sphere.model_validate(fields)


def _still(c: tuple[float, ...]) -> list[dict[str, object]]:
    """A two-waypoint path standing at c (the planner's slot for a seen sphere's prediction:
    the waypoints are numbers of w)."""
    return [{"t": 0.0, "at": list(map(float, c))}, {"t": 1.0, "at": list(map(float, c))}]


def mpc_scenario(sc: Scenario, spheres: list[MovingSphere]) -> Scenario:
    """The scenario the controller plans with: the spheres that are not in it appended (each
    one obstacle slot of w; parked far away while unknown), and every disturbance sphere (new
    or replaced) with a two-waypoint path, so the planner can predict it along the velocity
    it observes (the waypoints are numbers of w: the code is compiled once)."""
    names = [s.name for s in sc.obstacles.spheres]
    own = list(sc.obstacles.spheres)
    new = []
    for i, s in enumerate(spheres):
        if s.replaces is not None:
            if s.replaces not in names:
                raise KbplanError(f"sphere replaces={s.replaces!r}: no such obstacle; "
                                  f"obstacles: {', '.join(map(str, names)) or 'none'}")
            j = names.index(s.replaces)
            r = own[j].radius
            if abs(r - s.radius) > 1e-12:
                raise KbplanError(f"sphere replaces={s.replaces!r}: radius={s.radius:g} must "
                                  f"be the obstacle's own, {r:g} m (it moves, it keeps its size)")
            if own[j].path is not None:
                raise KbplanError(f"sphere replaces={s.replaces!r}: the obstacle has a path; "
                                  "only a standing or constant-velocity one can be replaced")
            if own[j].velocity is not None:
                raise KbplanError(f"sphere replaces={s.replaces!r}: the obstacle moves; only "
                                  "a standing one can be replaced")
            own[j] = _sphere(sc, **{**own[j].model_dump(exclude_none=True),
                                    "path": _still(own[j].center)})
            continue
        new.append(_sphere(sc, name=s.name or f"moving {i + 1}", center=list(s.center),
                           radius=s.radius, path=_still(s.center)))
    if not spheres:
        return sc
    obs = sc.obstacles.model_copy(update={"spheres": [*own, *new]})
    return sc.model_copy(update={"obstacles": obs})


def truth_scenario(sc: Scenario, spheres: list[MovingSphere], horizon: float) -> Scenario:
    """The scenario with the disturbance spheres where they truly are (a piecewise-linear path
    from ``moves_at`` to ``stops_at``): the executed motion is judged against it."""
    if not spheres:
        return sc
    names = [s.name for s in sc.obstacles.spheres]
    own = list(sc.obstacles.spheres)
    new = []
    for i, s in enumerate(spheres):
        t1 = s.stops_at if math.isfinite(s.stops_at) else max(horizon, s.moves_at) + 1.0
        t0 = s.moves_at if t1 > s.moves_at else t1 - 1.0
        path = [{"t": t0, "at": list(map(float, s.center_at(t0)))},
                {"t": t1, "at": list(map(float, s.center_at(t1)))}]
        if s.replaces is not None:
            j = names.index(s.replaces)
            own[j] = own[j].model_copy(update={"velocity": None, "path": None})
            own[j] = _sphere(sc, **{**own[j].model_dump(exclude_none=True), "path": path})
        else:
            new.append(_sphere(sc, name=s.name or f"moving {i + 1}", center=list(s.center),
                               radius=s.radius, path=path))
    obs = sc.obstacles.model_copy(update={"spheres": [*own, *new]})
    return sc.model_copy(update={"obstacles": obs})
