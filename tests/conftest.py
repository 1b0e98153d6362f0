"""Shared fixtures: one crane model per session and random consistent configurations."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

# Make `import kbplan` work from a plain checkout (the venv has no editable install).
_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from kbplan.crane.model import CraneModel  # noqa: E402


@pytest.fixture(scope="session")
def model() -> CraneModel:
    return CraneModel()


@pytest.fixture
def uncompiled(monkeypatch: pytest.MonkeyPatch):
    """CasADi's virtual machine instead of compiled C for one test (``KBPLAN_NO_COMPILE``):
    for a test whose premise does not depend on compiled code and whose problem structure no
    other fast test compiles, where gcc takes longer (up to 80 s on an empty cache) than the
    test's evaluations take uncompiled (the same numbers, slower). What the test builds is
    remembered apart from the compiled functions (the compile memo and the planner step key
    on the compiler); the plant steps and the coal library, remembered once per process,
    are forgotten again when this test was their first user, so later tests get them
    compiled."""
    import kbplan.sim.execute  # noqa: F401 - the plant steps' module, wherever they are named
    from kbplan.ocp import coal_batch

    once = {id(f): f for name, mod in list(sys.modules.items()) if name.startswith("kbplan.")
            for attr in ("plant_step", "plant_step_forced")
            if hasattr(f := getattr(mod, attr, None), "cache_info")}
    fresh = [f for f in once.values() if f.cache_info().currsize == 0]
    coal = list(coal_batch._lib)
    monkeypatch.setenv("KBPLAN_NO_COMPILE", "1")
    yield
    for f in fresh:
        f.cache_clear()
    coal_batch._lib[:] = coal


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20250607)


def random_q(model: CraneModel, rng: np.random.Generator) -> np.ndarray:
    """A random configuration that closes both hydraulic loops (Phi = 0), with payload sway."""
    th1 = rng.uniform(-np.pi, np.pi)
    th2 = rng.uniform(-0.2, 1.2)
    th3 = rng.uniform(-2.0, 0.2)
    d4 = rng.uniform(0.0, 5.0)
    th5, d6, th7, d8 = model.cylinder_coordinates(th2, th3)
    ph1, ph2 = rng.uniform(-0.3, 0.3, size=2)
    return np.array([th1, th2, th3, d4, th5, d6, th7, d8, ph1, ph2])


def random_payload_position(rng: np.random.Generator) -> np.ndarray:
    """A payload position in the working annulus (radius 6..11 m, z 0..5 m); may be unreachable."""
    r = rng.uniform(6.0, 11.0)
    a = rng.uniform(-np.pi, np.pi)
    z = rng.uniform(0.0, 5.0)
    return np.array([r * np.cos(a), r * np.sin(a), z])


@pytest.fixture
def make_q(model: CraneModel) -> Callable[[np.random.Generator], np.ndarray]:
    """``make_q(rng)``: a random configuration with Phi = 0 (see ``random_q``)."""
    return lambda rng: random_q(model, rng)


@pytest.fixture
def make_payload_position() -> Callable[[np.random.Generator], np.ndarray]:
    """``make_payload_position(rng)``: see ``random_payload_position``."""
    return random_payload_position


def holding_run(problem):
    """A plan that holds the crane at rest at its start for the whole horizon (a Run of
    ``problem``), for tests of execution and verification."""
    from kbplan.ocp.evaluate import make_run

    N = problem.N
    run = make_run(problem, "test", "hold", np.tile(problem.x0, (N + 1, 1)),
                   np.tile(problem.u_hold, (N, 1)), status="converged", message="",
                   iterations=0, solve_time_s=0.0, setup_time_s=0.0, history={})
    run.name = "hold"
    return run


def fd_jacobian(f, z: np.ndarray, eps: float) -> np.ndarray:
    """Central finite differences of f (its output raveled) at z: (outputs, len(z))."""
    cols = []
    for i in range(len(z)):
        e = np.zeros(len(z))
        e[i] = eps
        cols.append((np.asarray(f(z + e)).ravel() - np.asarray(f(z - e)).ravel()) / (2 * eps))
    return np.array(cols).T


#: the paper's Sec. 4.3 comparison, shortened (tests of Ipopt and of the KKT residual)
COMPARISON = Path(__file__).resolve().parents[1] / "scenarios" / "paper_ipopt_comparison.yaml"
RADIUS = 9.4641  # the paper's payload radius about the slewing axis, m
GOAL_DEG = 75.0  # a 15 deg slew from the paper's start at 60 deg
# a sphere just above the straight slew, so the clearance constraint is active
SPHERE = "[{name: obstacle, center: [3.81, 9.20, 3.3], radius: 0.5}]"


def small_overrides(*extra: str) -> list[str]:
    """The comparison scenario cut to a 2 s, 15 deg slew past one sphere (N = 20)."""
    a = math.radians(GOAL_DEG)
    return ["task.horizon=2.0",
            # this short problem's optimum (a quadratic terminal cost, no hard goal) ends
            # 0.2-0.7 m from the goal: not what these tests are about
            "task.goal_tolerance=1.0",
            f"task.goal.payload=[{RADIUS * math.cos(a):.4f}, {RADIUS * math.sin(a):.4f}, 3.0]",
            f"obstacles.spheres={SPHERE}", *extra]


#: one obstacle of every other shape beside a moving sphere (animation and report tests)
EVERY_SHAPE = {"spheres": [{"name": "drone", "center": [2.0, 9.0, 5.0], "radius": 0.5,
                            "velocity": [0.0, -0.5, 0.0]}],
               "boxes": [{"name": "wall", "center": [0.0, 7.0, 1.0], "size": [0.4, 6.0, 2.0]}],
               "cylinders": [{"name": "silo", "center": [-6.0, 3.0, 1.5], "radius": 0.8,
                              "height": 3.0}],
               "half_spaces": [{"name": "slope", "point": [0.0, 14.0, 0.0],
                                "normal": [0.0, -1.0, 0.2]}]}
