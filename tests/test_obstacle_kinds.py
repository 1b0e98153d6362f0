"""Obstacles are not compiled into a task's code: each kind of obstacle (shape, motion, kept
parts) has one compiled function, called with the obstacle's numbers from w, so another number
or order of known kinds compiles nothing; the assembled functions are the one-graph ones."""

from __future__ import annotations

import numpy as np
import pytest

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


#: per kind of obstacle, one and then three of it (other places, sizes, order): same library
KINDS = {
    "box": ("obstacles.boxes=[{center: [4.0, 6.0, 1.0], size: [1.0, 2.0, 1.5], yaw_deg: 20}]",
            "obstacles.boxes=[{center: [-4.0, 6.0, 1.0], size: [0.5, 0.5, 3.0]}, "
            "{center: [3.0, 9.0, 0.5], size: [2.0, 1.0, 1.0], yaw_deg: -40}, "
            "{center: [0.0, 12.0, 2.0], size: [1.0, 1.0, 1.0]}]"),
    "cylinder": ("obstacles.cylinders=[{center: [4.0, 6.0, 1.0], radius: 0.5, height: 2.0}]",
                 "obstacles.cylinders=[{center: [-4.0, 6.0, 1.0], radius: 0.3, height: 1.0}, "
                 "{center: [3.0, 9.0, 0.5], radius: 1.0, height: 3.0}, "
                 "{center: [0.0, 12.0, 2.0], radius: 0.2, height: 0.5}]"),
    "half-space": ("obstacles.half_spaces=[{point: [0.0, 14.0, 0.0], normal: [0.0, -1.0, 0.0]}]",
                   "obstacles.half_spaces=[{point: [0.0, 13.0, 0.0], normal: [0.1, -1.0, 0.0]}, "
                   "{point: [-9.0, 0.0, 0.0], normal: [1.0, 0.0, 0.2]}, "
                   "{point: [9.0, 0.0, 0.0], normal: [-1.0, 0.0, 0.0]}]"),
    "sphere on a path": (
        "obstacles.spheres=[{center: [0.0, 10.0, 3.0], radius: 0.5, "
        "path: [{t: 0.0, at: [0.0, 10.0, 3.0]}, {t: 4.0, at: [1.0, 10.0, 3.0]}]}]",
        "obstacles.spheres=[{center: [1.0, 9.0, 3.0], radius: 0.8, "
        "path: [{t: 1.0, at: [1.0, 9.0, 3.0]}, {t: 2.0, at: [1.0, 8.0, 3.0]}]}, "
        "{center: [-2.0, 8.0, 2.0], radius: 0.3, "
        "path: [{t: 0.0, at: [-2.0, 8.0, 2.0]}, {t: 5.0, at: [-1.0, 8.0, 2.5]}]}]"),
}


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_shape_is_compiled_once_and_equals_its_graph(kind: str) -> None:
    one, three = KINDS[kind]
    a = build_problem(load_scenario(STATIC, [one]))
    a.compiled  # noqa: B018  (the cost and every obstacle kind: compiled, or loaded)
    b = build_problem(load_scenario(STATIC, [three]))
    assert b.library_key == a.library_key and len(b.obstacles) > len(a.obstacles)
    codegen.forget()
    compiled = codegen.stats["compiled"]
    c, s = b.compiled, b.symbolic
    assert codegen.stats["compiled"] == compiled
    rng = np.random.default_rng(5)
    x = b.x0 + rng.normal(size=b.nx) * 0.05
    v = rng.normal(size=4) * 0.1
    for got, want in zip(c["stage_derivs"](x, v, b.w, 1.3), s["stage_derivs"](x, v, b.w, 1.3),
                         strict=True):
        got, want = np.asarray(got), np.asarray(want)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * max(1, abs(want).max()))
