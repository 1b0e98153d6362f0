"""Obstacles are not compiled into a task's code: each kind of obstacle (shape, motion, kept
parts) has one compiled function, called with the obstacle's numbers from w, so another number
or order of known kinds compiles nothing; the assembled functions are the one-graph ones."""

from __future__ import annotations

import numpy as np

from kbplan import codegen
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.solvers.ddp import DDPSolver
from kbplan.sweep.case import structure_key

STATIC = "scenarios/paper_static_obstacles.yaml"
#: five spheres instead of three, in another order, other places and sizes; one moves
MORE = ["obstacles.spheres=[{center: [1.0, 9.0, 2.0], radius: 0.4}, "
        "{center: [-3.0, 7.0, 4.0], radius: 1.2}, {center: [0.0, 11.0, 1.0], radius: 0.3}, "
        "{center: [3.0, 8.0, 3.5], radius: 0.6}, {center: [-1.0, 9.5, 5.0], radius: 0.5}]"]
MOVING = ["obstacles.spheres[1].velocity=[0.1, 0.0, 0.0]"]


def test_another_number_of_known_obstacles_compiles_nothing() -> None:
    a = build_problem(load_scenario(STATIC))
    DDPSolver(a)  # everything a solve needs, compiled into the cache (or loaded)
    b = build_problem(load_scenario(STATIC, MORE))
    assert len(b.obstacles) == len(a.obstacles) + 2 and b.code_key != a.code_key
    assert b.library_key == a.library_key
    assert structure_key(a.scenario.to_yaml(), "ddp") == structure_key(b.scenario.to_yaml(),
                                                                       "ddp")
    codegen.forget()  # as a fresh process: only the on-disk cache
    compiled = codegen.stats["compiled"]
    DDPSolver(b)
    assert codegen.stats["compiled"] == compiled
    # a new kind (a moving sphere) is a new library, and a new key
    c = build_problem(load_scenario(STATIC, MOVING))
    assert c.library_key != a.library_key


def test_assembled_functions_equal_the_one_graph_functions() -> None:
    p = build_problem(load_scenario(STATIC, MORE + MOVING))
    rng = np.random.default_rng(3)
    c, s = p.compiled, p.symbolic
    for _ in range(3):
        x = p.x0 + rng.normal(size=p.nx) * 0.05
        v = rng.normal(size=4) * 0.1
        for name, args in (("stage_derivs", (x, v, p.w, 0.7)), ("stage", (x, v, p.w, 0.7)),
                           ("g", (x, v, p.w, 0.7)), ("terminal_derivs", (x, p.w, 5.0))):
            got, want = c[name](*args), s[name](*args)
            got, want = (got, want) if isinstance(got, (list, tuple)) else ([got], [want])
            for g, w in zip(got, want, strict=True):
                g, w = np.asarray(g), np.asarray(w)
                assert g.shape == w.shape
                np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9 * max(1, abs(w).max()))
