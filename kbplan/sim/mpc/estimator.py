"""What the controller knows of the plant: its measured state (with seeded noise), that state
predicted one control delay ahead by the controller's own model, and the payload mass (and
cable length) fitted to the measured motion."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kbplan.codegen import accumulated, mapped, remembered
from kbplan.crane import symbolic as sym
from kbplan.crane.params import PARAM_INDEX
from kbplan.ocp.problem import Problem
from kbplan.sim.mpc.settings import ESTIMATE_GAIN, MPCSettings
from kbplan.sim.plant import plant_step
from kbplan.solvers.buffered import Buffered

PREDICT_STEP = 0.01  # s, the RK4 step of the delay prediction
CABLE_STEP = 0.02  # the cable estimate moves at most this fraction of the nominal per cycle


class Estimator:
    """The state and crane estimates of the controller on ``problem`` (its own model copy:
    ``problem.model.p`` is the estimate, changed through the controller's setters
    ``set_mass`` and ``set_cable``)."""

    def __init__(self, problem: Problem, settings: MPCSettings, h: float,
                 set_mass: Callable[[float], object],
                 set_cable: Callable[[float], object]) -> None:
        s = self.s = settings
        self.h = h
        self.rng = np.random.default_rng(s.seed)
        self.p = problem.model.p  # the controller's model: nominal, then its estimates
        self.xi = problem.model.xi
        self.foh = problem.foh
        self.step = plant_step()
        self.i_mass = PARAM_INDEX["payload.mass"]
        self.mass_nom = float(self.p[self.i_mass])
        self.i_cable = PARAM_INDEX["payload.cable_length"]
        self.cable_nom = float(self.p[self.i_cable])
        # what is estimated from the measured motion: (parameter, its nominal value, fitted
        # to the sway rates alone, the most it moves per cycle as a fraction of the nominal,
        # the controller's setter). The cable at most CABLE_STEP: a force on the payload the
        # model does not know (a gust) looks like a change of length for a while
        self.estimates = [e for on, e in (
            (s.estimate_mass, (self.i_mass, self.mass_nom, False, None, set_mass)),
            (s.estimate_cable, (self.i_cable, self.cable_nom, True, CABLE_STEP, set_cable)))
            if on]
        self.x_prev: np.ndarray | None = None

    @property
    def mass(self) -> float:
        """The payload mass the controller plans with, kg."""
        return float(self.p[self.i_mass])

    @property
    def cable(self) -> float:
        """The cable length the controller plans with, m."""
        return float(self.p[self.i_cable])

    def measure(self, x: np.ndarray) -> np.ndarray:
        """The measured state: ``x`` with the seeded Gaussian noise of the settings."""
        s = self.s
        xm = x.copy()
        if s.noise_q or s.noise_qd:
            xm[sym.Q_PART] += self.rng.normal(0.0, s.noise_q, sym.NQ) if s.noise_q else 0.0
            xm[sym.QD_PART] += self.rng.normal(0.0, s.noise_qd, sym.NX - sym.NQ) \
                if s.noise_qd else 0.0
        return xm

    def update(self, xm: np.ndarray, cmds: np.ndarray) -> None:
        """The parameter estimates after the measurement ``xm``, one period after the last,
        under the commands ``cmds`` applied in between: each moves ESTIMATE_GAIN of the way
        to its fit, at most its limit of the nominal per cycle, within 0.5 .. 2x it."""
        if self.x_prev is not None and np.all(np.isfinite(xm)):
            p = self.p
            for i, nom, sway_only, most, set_value in self.estimates:
                fit = fit_param(self.x_prev, xm, cmds, self.h, self.step, p, self.xi,
                                self.foh, i, sway_only=sway_only)
                if fit is not None:
                    step = ESTIMATE_GAIN * (fit - p[i])
                    if most is not None:
                        step = float(np.clip(step, -most * nom, most * nom))
                    set_value(float(np.clip(p[i] + step, 0.5 * nom, 2.0 * nom)))
        self.x_prev = xm

    def ahead(self, xm: np.ndarray, cmds: np.ndarray) -> np.ndarray:
        """The state one delay after the measurement ``xm`` under the commands already sent
        (``cmds``, one per plant step and the one at its end), by the controller's model."""
        return predict(xm, cmds, self.h, self.step, self.p, self.xi, self.foh)


def fit_param(x0: np.ndarray, x1: np.ndarray, cmds: np.ndarray, h: float, step,  # noqa: ANN001
               p: np.ndarray, xi: np.ndarray, foh: bool, index: int,
               rel: float = 0.01, sway_only: bool = False) -> float | None:
    """The value of crane parameter ``index`` of ``p`` (the payload mass; with ``sway_only``
    fitted to the sway rates alone: the cable length) that best explains the measured
    velocities x1[QD_PART] one period after x0 under the commands applied in between (one
    Gauss-Newton step from ``p``'s value on the controller's model, the derivative by a 1 %
    difference); None when the motion does not tell (the derivative zero, or with
    ``sway_only`` below 1e-4 per unit: no sway to measure it by)."""
    m = float(p[index])
    q = p.copy()
    q[index] = m * (1 + rel)
    both = predict_many(x0, cmds, h, step, [p, q], xi, foh)  # one call for the two values
    rows = sym.SWAY_RATES if sway_only else sym.QD_PART
    base = both[0][rows]
    J = (both[1][rows] - base) / (m * rel)
    jj = float(J @ J)
    if not (np.isfinite(jj) and jj > (1e-8 if sway_only else 1e-18)):
        return None
    return m + float(J @ (x1[rows] - base)) / jj


def predict(x: np.ndarray, cmds: np.ndarray, h: float, step, p: np.ndarray,
             xi: np.ndarray, foh: bool = False) -> np.ndarray:
    """The state after the commands ``cmds`` (one per plant step h, and the force at the end
    for foh) by the controller's model: the nominal crane, RK4 steps of at most
    ``PREDICT_STEP``; zoh: over each run of equal commands; foh: the force linear over each
    step between the commands at its ends. The steps are chained in one call of the compiled
    step (``mapaccum``: the same arithmetic as step by step, without a Python call per step)."""
    return predict_many(x, cmds, h, step, [p], xi, foh)[0]


def predict_many(x: np.ndarray, cmds: np.ndarray, h: float, step, ps: list[np.ndarray],
                  xi: np.ndarray, foh: bool = False) -> list[np.ndarray]:
    """``predict`` for each crane parameter vector of ``ps``, in one call (the chain mapped
    over them: each is the same arithmetic as its own call)."""
    ua, ub, hs = [], [], []
    if foh:
        n = len(cmds) - 1
        m = max(1, int(round(PREDICT_STEP / h)))
        j = 0
        while j < n:
            k = min(n, j + m)
            ua.append(cmds[j])
            ub.append(cmds[k])
            hs.append((k - j) * h)
            j = k
    else:
        cmds = cmds[:-1]
        # the runs of equal commands: where a command differs from the one before it
        starts = [*np.flatnonzero(np.any(cmds[1:] != cmds[:-1], axis=1)) + 1,
                  len(cmds)] if len(cmds) else []
        j = 0
        for k in starts:
            n = max(1, math.ceil((k - j) * h / PREDICT_STEP - 1e-9))
            ua += [cmds[j]] * n
            hs += [(k - j) * h / n] * n
            j = k
        ub = ua
    if not hs:
        return [x for _ in ps]
    n = len(hs)
    # zero-copy buffers take each matrix transposed (column-major): one row per step
    c = np.empty((n, 1 + len(xi)))
    c[:, 0] = hs
    c[:, 1:] = np.asarray(xi, dtype=float)[None, :]
    # the chain maps p over its n steps too: each vector repeated n times, then the next
    P = np.repeat(np.asarray(ps, dtype=float), n, axis=0)
    f = chain(step, n, len(ps))
    k = len(ps)  # every input for each vector (a generic call repeats them itself)
    f(np.tile(np.asarray(x, dtype=float), (k, 1)), np.tile(np.asarray(ua, dtype=float),
          (k, 1)), np.tile(np.asarray(ub, dtype=float), (k, 1)), P, np.tile(c, (k, 1)))
    Xs = f.out[0]  # (n k, nx): row j the state after step j (of its vector's chain)
    return [Xs[(i + 1) * n - 1].copy() for i in range(len(ps))]


def chain(step, n: int, k: int) -> Buffered:  # noqa: ANN001  (a CasADi Function)
    """``step`` chained n times and mapped over k parameter vectors, in zero-copy buffers
    (a generic CasADi call converts every argument on every call),
    built once per step function, n and k in this process (the entry holds the step, so its
    id is not reused while it lives)."""
    return remembered("mpc_chain", (id(step), n, k),
                      lambda: (step, Buffered(mapped(accumulated(step, n), k))))[1]
