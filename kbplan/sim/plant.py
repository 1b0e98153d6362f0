"""The continuous crane as a plant: RK4 steps of the Baumgarte ODE (eq. 6) with the crane
parameters as inputs of one compiled step, so payload mass and cable length scales are
parameter changes; the control linear over each step (zoh: constant). ``Plant`` is the crane
one execution runs on (``kbplan.sim.execute.simulate``, the closed loop of
``kbplan.sim.mpc``): its parameters, its step, and the saturation of its controls."""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from kbplan.codegen import accumulated, compiled_once, mapped
from kbplan.crane import symbolic as sym
from kbplan.crane.model import basic_functions, dynamics
from kbplan.crane.params import PARAM_INDEX
from kbplan.ocp.problem import Problem


def _rk4_step(ode: ca.Function, name: str, extra: list[ca.SX],
              extra_names: list[str]) -> ca.Function:
    """One RK4 step ``name(x, ua, ub, p, c, *extra) -> x+`` of ``ode(x, u, p, xi, *extra)``
    with the control linear over the step from ua to ub; c = (h, xi1, xi2)."""
    xs, ps, c = ca.SX.sym("x", sym.NX), ca.SX.sym("p", sym.NP), ca.SX.sym("c", 3)
    ua, ub = ca.SX.sym("ua", sym.NU), ca.SX.sym("ub", sym.NU)
    h, xi = c[0], c[1:]
    um = (ua + ub) / 2
    k1 = ode(xs, ua, ps, xi, *extra)
    k2 = ode(xs + h / 2 * k1, um, ps, xi, *extra)
    k3 = ode(xs + h / 2 * k2, um, ps, xi, *extra)
    k4 = ode(xs + h * k3, ub, ps, xi, *extra)
    xn = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [xs, ua, ub, ps, c, *extra], [xn],
                       ["x", "ua", "ub", "p", "c", *extra_names], ["xnext"])


@cache
def plant_step() -> ca.Function:
    """Compiled RK4 step ``plant_step(x, ua, ub, p, c) -> x+`` of the Baumgarte ODE with the
    control linear over the step from ua to ub; c = (h, xi1, xi2)."""
    def build() -> list[ca.Function]:
        d = dynamics()
        x = ca.vertcat(d.q, d.qd)
        ode = ca.Function("ode", [x, d.u, d.p, d.xi], [ca.vertcat(d.qd, d.qdd)])
        return [_rk4_step(ode, "plant_step", [], [])]

    return compiled_once("kbplan_plant", (), build)["plant_step"]


@cache
def plant_step_forced() -> ca.Function:
    """``plant_step`` with an external force f (3, N, world frame) on the payload:
    ``plant_step_forced(x, ua, ub, p, c, f) -> x+``. The force enters as the generalized force
    J_p^T f (J_p the payload position's Jacobian in q) beside B u in the same Baumgarte KKT
    system; by linearity its acceleration is added to that of the controls."""
    def build() -> list[ca.Function]:
        d = dynamics()
        x = ca.vertcat(d.q, d.qd)
        f = ca.SX.sym("f", 3)
        Jp = ca.jacobian(d.kin.payload, d.q)
        acc_f, _ = sym.KKTSolver(d.M, d.phi_q).solve(Jp.T @ f, ca.SX.zeros(sym.NC))
        ode = ca.Function("ode_f", [x, d.u, d.p, d.xi, f], [ca.vertcat(d.qd, d.qdd + acc_f)])
        return [_rk4_step(ode, "plant_step_forced", [f], ["f"])]

    return compiled_once("kbplan_plant_forced", (), build)["plant_step_forced"]


def plant_run(x: np.ndarray, Ua: np.ndarray, Ub: np.ndarray, p: np.ndarray,
              c: np.ndarray) -> np.ndarray:
    """The states (m, 20) after each of m = len(Ua) plant steps from x, step i with the
    control linear from Ua[i] to Ub[i] (m, 4): bit for bit the states of m calls of
    ``plant_step``."""
    run = accumulated(plant_step(), len(Ua))
    out = run(x, np.asarray(Ua, dtype=float).T, np.asarray(Ub, dtype=float).T, p, c)
    return np.asarray(out).T


def plant_intervals(X0: np.ndarray, Ua: np.ndarray, Ub: np.ndarray, p: np.ndarray,
                    c: np.ndarray) -> np.ndarray:
    """From each start X0[k] (K, 20), the states after each of the m plant steps of its
    interval, step i with the control linear from Ua[k, i] to Ub[k, i] (K, m, 4): (K, m, 20),
    bit for bit those of ``plant_step`` called step by step."""
    K, m = Ua.shape[:2]
    f = mapped(accumulated(plant_step(), m), K)  # K runs of m chained steps
    out = f(np.asarray(X0, dtype=float).T, np.asarray(Ua, dtype=float).reshape(K * m, -1).T,
            np.asarray(Ub, dtype=float).reshape(K * m, -1).T, p, c)
    return np.asarray(out).T.reshape(K, m, -1)


def plant_parameters(problem: Problem, mass_scale: float = 1.0,
                     cable_scale: float = 1.0) -> np.ndarray:
    """The crane parameter vector of the perturbed plant."""
    p = problem.model.p.copy()
    p[PARAM_INDEX["payload.mass"]] *= mass_scale
    p[PARAM_INDEX["payload.cable_length"]] *= cable_scale
    return p


def points(name: str, Q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The crane's point (or residual) ``name`` of ``kbplan.crane.model.basic_functions`` at
    each row of Q (m, 10) with parameters p."""
    return np.asarray(mapped(basic_functions()[name], len(Q))(Q.T, p)).T


class Plant:
    """The crane of ``problem`` with its payload mass and cable length scaled, stepped with
    RK4 at ``dt``; ``saturate``: the applied controls clipped to the scenario's bounds."""

    def __init__(self, problem: Problem, dt: float, mass_scale: float = 1.0,
                 cable_scale: float = 1.0, saturate: bool = True) -> None:
        self.p = plant_parameters(problem, mass_scale, cable_scale)
        self.c = np.array([dt, *problem.model.xi])  # (h, xi1, xi2)
        self.lo = np.asarray(problem.bounds.u_min, dtype=float)
        self.hi = np.asarray(problem.bounds.u_max, dtype=float)
        self.saturate = saturate

    def clip(self, u: np.ndarray) -> np.ndarray:
        """Controls within the bounds (unchanged without ``saturate``)."""
        return np.clip(u, self.lo, self.hi) if self.saturate else u

    def run(self, x: np.ndarray, Ua: np.ndarray, Ub: np.ndarray) -> np.ndarray:
        """The states after each of len(Ua) steps from x (``plant_run``)."""
        return plant_run(x, Ua, Ub, self.p, self.c)

    def step(self, x: np.ndarray, ua: np.ndarray, ub: np.ndarray,
             f: np.ndarray) -> np.ndarray:
        """One step from x, the control linear from ua to ub, with the force f (3, N, world
        frame) on the payload (``plant_step_forced``)."""
        return np.asarray(plant_step_forced()(x, ua, ub, self.p, self.c, f)).ravel()
