"""The layout of a problem's runtime parameter vector w: its named slots, and w filled from a
scenario. Every number the compiled code reads at run time sits in one slot; the setters of
``kbplan.ocp.parameters`` edit them by these names."""

from __future__ import annotations

from typing import Protocol

import casadi as ca
import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.crane.model import CraneModel
from kbplan.ocp.constraints import Constraint
from kbplan.ocp.scenario import Scenario

#: the goal rows of ``task.goal_constraint``: the payload's position error (3), the sway
#: angles (2) and the rates of the independent coordinates (6), m, rad, rad/s and m/s
GOAL_ROWS = 3 + 2 + len(sym.Q_INDEPENDENT)

#: the slots every problem has, in order (name, size)
BASE_SLOTS = (("p", sym.NP), ("xd", sym.NX), ("Q", sym.NX), ("Qf", sym.NX), ("R", sym.NU),
              ("u_scale", sym.NU), ("omega", 1), ("delta", 1), ("d_safe", 1), ("clr_scale", 1),
              ("dt", 1), ("d_plan", 1))
#: the slots of the smooth preset and of the rates (absent: the paper's code)
EXTENDED_SLOTS = (("R_rate", sym.NU), ("v_ref", sym.NU), ("cost_dt", 1), ("Qf_u", 1),
                  ("u_goal", sym.NU))


class Layout:
    """Named slots of the runtime parameter vector w."""

    def __init__(self) -> None:
        self.slots: dict[str, slice] = {}
        self.n = 0

    def add(self, name: str, size: int) -> None:
        self.slots[name] = slice(self.n, self.n + size)
        self.n += size

    def sym(self, w: ca.SX, name: str) -> ca.SX:
        return w[self.slots[name]]


class CodeSource(Protocol):
    """What the builders of the generated code (``kbplan.ocp.build``,
    ``kbplan.ocp.obstacle_code``) read of a problem (``kbplan.ocp.problem.Problem``)."""

    layout: Layout
    constraints: list[Constraint]
    hold: str
    coordinates: str

    @property
    def nx(self) -> int: ...

    @property
    def foh(self) -> bool: ...

    @property
    def reduced(self) -> bool: ...

    @property
    def v_scale(self) -> np.ndarray: ...

    @property
    def base_layout(self) -> Layout: ...

    def full_state_sx(self, z: ca.SX, p: ca.SX) -> ca.SX: ...

    def shared_sym(self, w: ca.MX) -> ca.MX: ...


def extended(scenario: Scenario) -> bool:
    """Does w hold the slots of the smooth preset and of the rates (``EXTENDED_SLOTS``)?"""
    return scenario.task.hold == "foh" or scenario.weights.preset != "paper"


def problem_layout(scenario: Scenario, constraints: list[Constraint]) -> Layout:
    """The slots of w of a scenario's problem: the base, the extended ones, the goal rows'
    multipliers, then one per constraint (the obstacles are the last constraints)."""
    L = Layout()
    for name, size in BASE_SLOTS:
        L.add(name, size)
    if extended(scenario):
        for name, size in EXTENDED_SLOTS:
            L.add(name, size)
    if scenario.task.goal_constraint:  # the augmented Lagrangian of the goal rows
        L.add("goal_lam", GOAL_ROWS)
        L.add("goal_rho", 1)
    for i, c in enumerate(constraints):
        L.add(f"c{i}", c.params().size)
    return L


def fill_w(L: Layout, scenario: Scenario, model: CraneModel, xg: np.ndarray,
           u_scale: np.ndarray, constraints: list[Constraint]) -> np.ndarray:
    """w of layout ``L`` with the scenario's numbers (the goal rows' multipliers zero)."""
    w = np.zeros(L.n)

    def put(name: str, val: object) -> None:
        w[L.slots[name]] = np.broadcast_to(np.asarray(val, dtype=float), (L.slots[name].stop
                                                                          - L.slots[name].start,))

    put("p", model.p)
    put("xd", xg)
    put("Q", scenario.weights.Q)
    put("Qf", scenario.weights.Qf)
    put("R", scenario.weights.R)
    put("u_scale", u_scale)
    put("omega", scenario.barrier.omega)
    put("delta", scenario.barrier.delta)
    put("d_safe", scenario.obstacles.d_safe + scenario.margins.clearance_m)  # planned rows
    put("clr_scale", scenario.barrier.clearance_scale)
    put("dt", scenario.task.dt)
    put("d_plan", scenario.obstacles.d_safe + scenario.obstacles.plan_margin
        + scenario.margins.clearance_m)
    if extended(scenario):
        smooth = scenario.weights.preset == "smooth"
        put("R_rate", scenario.weights.R_rate)
        # smooth: effort is the force above what holds the payload at the goal
        put("v_ref", model.holding_controls(xg) / u_scale if smooth else 0.0)
        put("cost_dt", scenario.task.dt if smooth else 1.0)
        put("Qf_u", scenario.weights.Qf_u if scenario.task.hold == "foh" else 0.0)
        put("u_goal", model.holding_controls(xg) / u_scale)
    for i, c in enumerate(constraints):
        put(f"c{i}", c.params())
    return w
