"""The relaxed log barrier of paper eqs. (16)-(17) and its derivatives, on CasADi SX rows:
the terms every backend's stage and terminal functions add for the inequalities g >= 0."""

from __future__ import annotations

import casadi as ca


def relaxed_log_barrier(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """Relaxed log barrier (16)-(17): -omega ln g for g >= delta, a C1 quadratic below."""
    quad = omega / 2 * (((g - 2 * delta) / delta) ** 2 - 1) - omega * ca.log(delta)
    return ca.if_else(g >= delta, -omega * ca.log(ca.fmax(g, delta)), quad)


def barrier_slope(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """b'(g): -omega / g above delta, omega (g - 2 delta) / delta^2 below (always negative
    below 2 delta): minus the dual estimate of the row."""
    return ca.if_else(g >= delta, -omega / ca.fmax(g, delta), omega * (g - 2 * delta) / delta**2)


def barrier_curvature(g: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """b''(g): omega / g^2 above delta, omega / delta^2 below (always positive)."""
    return ca.if_else(g >= delta, omega / ca.fmax(g, delta) ** 2, omega / delta**2)


def barrier_terms(rows: list[ca.SX], sat: list[bool], omega: ca.SX, delta: ca.SX
                  ) -> tuple[ca.SX, ca.SX]:
    """The sum of the barriers of the rows, and the rows with the saturated ones saturated
    (those are what the Gauss-Newton Hessian differentiates)."""
    total = 0
    gs = []
    for gj, s in zip(rows, sat, strict=True):
        if s:
            gj = gj / ca.sqrt(1 + gj**2)
        total += relaxed_log_barrier(gj, omega, delta)
        gs.append(gj)
    return total, ca.vertcat(*gs)


def barrier_duals(rows: list[ca.SX], sat: list[bool], omega: ca.SX, delta: ca.SX) -> ca.SX:
    """The barrier's dual estimate of each (unsaturated) row: -b'(s(g)) s'(g), s the
    saturation g / sqrt(1 + g^2) of a saturated row (the identity otherwise)."""
    lam = []
    for gj, s in zip(rows, sat, strict=True):
        gs_j = gj / ca.sqrt(1 + gj**2) if s else gj
        ds = (1 + gj**2) ** -1.5 if s else 1
        lam.append(-barrier_slope(gs_j, omega, delta) * ds)
    return ca.vertcat(*lam)


def gauss_newton_curvature(gs: ca.SX, vars_: ca.SX, omega: ca.SX, delta: ca.SX) -> ca.SX:
    """The barriers' Gauss-Newton Hessian sum_j b''(g_j) grad g_j grad g_j^T."""
    Jg = ca.jacobian(gs, vars_)
    curv = ca.vertcat(*[barrier_curvature(gs[j], omega, delta) for j in range(gs.shape[0])])
    return Jg.T @ (curv * Jg)
