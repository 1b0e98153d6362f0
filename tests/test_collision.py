"""Collision geometry and obstacles: every signed distance against coal and hand-computed
cases, moving obstacles at their own time, and the status logic for each kind of violation."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import coal
import numpy as np
import pytest

from kbplan.crane.collision import crane_parts
from kbplan.crane.model import POINT_NAMES
from kbplan.ocp.constraints import CA, Box, HalfSpace, Motion, Sphere, VerticalCylinder
from kbplan.ocp.evaluate import hard_violations, verify_run
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import load_scenario
from kbplan.ocp.verify import _coal_obstacle, _coal_part

STATIC = "scenarios/paper_static_obstacles.yaml"


def coal_distance(shape, a, b, radius, t=0.0):
    from kbplan.crane.collision import Part

    pg, pt = _coal_part(Part("p", "a", None if b is None else "b", radius), a, b)
    og, ot = _coal_obstacle(shape, t)
    return coal.distance(pg, pt, og, ot, coal.DistanceRequest(), coal.DistanceResult())


def random_shapes(rng):
    c = rng.uniform(-1, 1, 3)
    return [Sphere(c, rng.uniform(0.3, 1.5)),
            Box(c, rng.uniform(0.4, 2.5, 3), rng.uniform(-math.pi, math.pi)),
            VerticalCylinder(c, rng.uniform(0.3, 1.2), rng.uniform(0.5, 3.0)),
            HalfSpace(c, rng.normal(size=3))]


@pytest.mark.parametrize("seed", range(6))
def test_ball_distances_equal_coal(seed):
    rng = np.random.default_rng(seed)
    for shape in random_shapes(rng):
        for _ in range(30):
            p = rng.uniform(-4, 4, 3)
            r = rng.uniform(0, 0.3)
            want = coal_distance(shape, p, None, r)
            if want < 0 and not isinstance(shape, HalfSpace | Sphere):
                continue  # inside a box or cylinder: only the outside needs to be exact
            assert shape.clearance(p, r) == pytest.approx(want, abs=1e-5), shape.describe()


@pytest.mark.parametrize("seed", range(6))
def test_capsule_rows_against_coal(seed):
    """Spheres and planes: exact. Boxes and cylinders: a lower bound, at most s/2 below."""
    rng = np.random.default_rng(100 + seed)
    for shape in random_shapes(rng):
        for _ in range(20):
            a, b = rng.uniform(-4, 4, 3), rng.uniform(-4, 4, 3)
            r = rng.uniform(0.02, 0.3)
            want = coal_distance(shape, a, b, r)
            if want < 0:
                continue
            m = 8
            got = float(shape.capsule_clearance(a[None], b[None], r, 0.0, m)[0])
            if shape.sampled:
                s = np.linalg.norm(b - a) / m
                assert want - s / 2 - 1e-5 <= got <= want + 1e-5, shape.describe()
            else:
                assert got == pytest.approx(want, abs=1e-5), shape.describe()


def test_hand_computed_cases():
    # capsule-sphere: segment (0,0,0)-(2,0,0), r 0.1; sphere r 1 at (1,3,0): 3 - 1 - 0.1
    sph = Sphere((1.0, 3.0, 0.0), 1.0)
    a, b = np.array([[0.0, 0, 0]]), np.array([[2.0, 0, 0]])
    assert sph.capsule_clearance(a, b, 0.1)[0] == pytest.approx(1.9, abs=1e-5)
    # beyond an end point: the end point counts, (3,0,0) vs a sphere at (5,0,0) r 1: 1
    assert Sphere((5.0, 0, 0), 1.0).capsule_clearance(a, b + [[1, 0, 0]], 0.0)[0] == \
        pytest.approx(1.0, abs=1e-5)
    # capsule-box corner: the 2 m cube at the origin, a segment pointing away from the corner
    box = Box((0.0, 0, 0), (2.0, 2.0, 2.0))
    ca_, cb = np.array([[2.0, 2, 2]]), np.array([[3.0, 3, 3]])
    assert box.capsule_clearance(ca_, cb, 0.0, m=4)[0] == pytest.approx(math.sqrt(3), abs=1e-5)
    # capsule-box face: parallel to the top face 0.5 m above it, radius 0.1: exact 0.4; the
    # planner's bound is 0.4 - s/2 with s = 1 m / m
    fa, fb = np.array([[-0.5, 0, 1.5]]), np.array([[0.5, 0, 1.5]])
    assert box.capsule_clearance(fa, fb, 0.1, m=4)[0] == pytest.approx(0.4 - 0.125, abs=1e-5)
    assert coal_distance(box, fa[0], fb[0], 0.1) == pytest.approx(0.4, abs=1e-6)
    # the box turned by 45 deg: the corner of its square is sqrt(2) from the centre
    turned = Box((0.0, 0, 0), (2.0, 2.0, 2.0), math.pi / 4)
    assert turned.clearance(np.array([3.0, 0, 0])) == pytest.approx(3 - math.sqrt(2), abs=1e-5)
    # capsule-plane: the ground, segment (0,0,1)-(1,0,3), r 0.2: 1 - 0.2
    ground = HalfSpace((0.0, 0, 0), (0.0, 0, 1.0))
    assert ground.capsule_clearance(np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 3]]),
                                    0.2)[0] == pytest.approx(0.8)
    # a capsule through a plane: negative, its deeper end point
    assert ground.capsule_clearance(np.array([[0.0, 0, -0.5]]), np.array([[0.0, 0, 3]]),
                                    0.2)[0] == pytest.approx(-0.7)
    # vertical cylinder r 1, h 2 at the origin: a ball 3 m out radially, 0.5 above mid-height
    cyl = VerticalCylinder((0.0, 0, 0), 1.0, 2.0)
    assert cyl.clearance(np.array([3.0, 0, 0.5]), 0.1) == pytest.approx(1.9, abs=1e-5)
    assert cyl.clearance(np.array([3.0, 0, 2.0]), 0.0) == pytest.approx(math.hypot(2, 1),
                                                                        abs=1e-5)


def test_planner_rows_equal_the_numpy_clearance():
    """The same function builds the SX rows and the numpy reports."""
    rng = np.random.default_rng(7)
    for shape in random_shapes(rng):
        shape.motion = Motion(velocity=(0.3, -0.2, 0.1))
        a, b, t = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("t")
        prm = ca.SX.sym("p", shape.params().size)
        f = ca.Function("f", [a, b, t, prm],
                        [ca.vertcat(*shape.capsule_rows(CA, prm, t, a, b, 0.1, 5))])
        for _ in range(10):
            pa, pb, tt = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3), rng.uniform(0, 5)
            sx = float(np.min(np.asarray(f(pa, pb, tt, shape.params()))))
            npv = float(shape.capsule_clearance(pa[None], pb[None], 0.1, np.array([tt]), 5)[0])
            assert sx == pytest.approx(npv, abs=1e-12)


def test_moving_obstacle_clearance_at_its_own_time():
    # constant velocity: the centre at (2, 0, 0) at t = 2
    sph = Sphere((0.0, 0, 0), 1.0, Motion(velocity=(1.0, 0, 0)))
    p = np.array([[2.0, 3.0, 0.0], [2.0, 3.0, 0.0]])
    np.testing.assert_allclose(sph.clearance(p, 0.0, np.array([2.0, 0.0])),
                               [2.0, math.hypot(2, 3) - 1], atol=1e-12)
    # a path: held before its first time, linear between, held after its last
    path = Motion(path=[(1.0, (0.0, 0, 0)), (3.0, (4.0, 0, 0)), (4.0, (4.0, 4.0, 0))])
    sp = Sphere((9.0, 9, 9), 0.5, path)  # the anchor given is replaced by the path
    for t, c in ((0.0, (0, 0, 0)), (2.0, (2, 0, 0)), (3.5, (4, 2, 0)), (9.0, (4, 4, 0))):
        assert sp.clearance(np.array([0.0, 0, 10]), 0.0, t) == pytest.approx(
            np.linalg.norm(np.array([0.0, 0, 10]) - c) - 0.5, abs=1e-12), t
    # coal, handed the obstacle at that time, agrees
    assert coal_distance(sp, np.array([0.0, 0, 10]), None, 0.0, 3.5) == pytest.approx(
        sp.clearance(np.array([0.0, 0, 10]), 0.0, 3.5), abs=1e-6)


# -- the status logic: one test per kind of violation ------------------------------------------
@pytest.fixture(scope="module")
def rest():
    """The paper's problem and a trajectory that stays at rest in the start pose."""
    prob = build_problem(load_scenario(STATIC))
    X = np.tile(prob.x0, (prob.N + 1, 1))
    U = np.tile(prob.u_hold, (prob.N, 1))
    return prob, X, U


def _violations(prob, X, U):
    t = prob.stage_times()
    P = prob.model.crane_points_many(X[:, :10])
    clr = prob.clearance(P[:, POINT_NAMES.index("payload")], t)
    return hard_violations(prob, X, U, clr, t, verify_run(prob, t, X))


def test_status_goal_tolerance(rest):
    prob, X, U = rest
    v = _violations(prob, X, U)  # stays at the start: 9.46 m from the goal
    assert [s for s in v if s.startswith("goal missed")] and len(v) == 1, v
    Xg = np.tile(prob.xg, (prob.N + 1, 1))
    assert _violations(prob, Xg, U) == []


def test_status_final_sway(rest):
    prob, _, U = rest
    X = np.tile(prob.xg, (prob.N + 1, 1))
    X[-1, 8] = math.radians(1.5)  # task.final_sway_deg = 1
    v = _violations(prob, X, U)
    assert any(s.startswith("final sway 1.5000 deg > task.final_sway_deg") for s in v), v


def test_status_part_in_obstacle(rest):
    prob, _, U = rest
    X = np.tile(prob.xg, (prob.N + 1, 1))
    knuckle = prob.model.crane_points(prob.xg[:10])["knuckle"]
    o = prob.obstacles[0]
    saved = o.shape
    try:
        o.shape = Sphere(knuckle, 0.5)
        o.kept = list(crane_parts(prob.scenario.crane_params))  # the whole crane
        v = _violations(prob, X, U)
    finally:
        o.shape, o.kept = saved, ["payload"]
    assert any("inner_boom clearance" in s and "(inside it)" in s for s in v), v
    assert any("outer_boom clearance" in s for s in v), v


def test_status_below_ground(rest):
    prob, _, U = rest
    X = np.tile(prob.xg, (prob.N + 1, 1))
    g = [o for o in prob.obstacles if o.is_ground][0]
    saved = g.shape
    try:
        g.shape = HalfSpace((0.0, 0.0, 3.5), (0.0, 0.0, 1.0), name="ground")
        v = _violations(prob, X, U)
    finally:
        g.shape = saved
    assert any(s.startswith("payload below the ground") for s in v), v
    assert any(s.startswith("cable below the ground") for s in v), v
    assert not any(s.startswith("column") for s in v), v  # it stands on the ground


# -- the runs issue 10 quotes, through the command line ----------------------------------------
def _solve(tmp_path, *sets: str):
    from typer.testing import CliRunner

    from kbplan.cli import app

    args = ["solve", STATIC, "--quiet", "--no-plots", "--out", str(tmp_path / "r.h5")]
    for s in sets:
        args += ["--set", s]
    return CliRunner().invoke(app, args)


@pytest.mark.parametrize("override", ["bounds.phi_max_deg=2", "task.horizon=2"])
def test_missing_the_goal_exits_3_and_names_it(tmp_path, override):
    res = _solve(tmp_path, override)
    assert res.exit_code == 3, res.output
    assert "goal missed: terminal payload error" in res.output
    assert "task.goal_tolerance 0.2 m" in res.output  # the shipped scenario's


@pytest.mark.slow
@pytest.mark.parametrize("whole_crane", [False, True])
def test_big_sphere_on_the_path_is_avoided_or_exits_3(tmp_path, whole_crane):
    """The issue's radius-3 sphere at (0, 9.46, 3): the plan keeps every avoided part clear
    (verified) or exits 3 naming what failed; never exit 0 with an avoided part inside."""
    from kbplan.io.result import read_result

    sets = ["obstacles.spheres=[{center: [0, 9.46, 3], radius: 3}]"]
    if whole_crane:
        sets.append("obstacles.parts=null")
    res = _solve(tmp_path, *sets)
    assert res.exit_code in (0, 3), res.output
    run = read_result(tmp_path / "r.h5").runs[0]
    cp = run.clearance_parts
    kept = list(cp.parts) if whole_crane else ["payload"]
    worst = min(cp.min_per_pair()[cp.parts.index(p)].min() for p in kept)
    if res.exit_code == 0:
        assert worst >= 0.1
    else:
        assert run.violations and "VIOLATED" in res.output
        assert any(w in res.output for w in ("clearance", "goal missed", "ground"))


#: how close verify's clearances must be to coal asked afresh, m. The two compute the same
#: frames by different floating-point paths (numpy's batched kernels against one sample at a
#: time), whose last bits depend on the CPU's vector units; GJK and EPA may then stop at a
#: slightly different iterate. A micrometre is far below any clearance that matters and far
#: above those last bits.
CLEARANCE_ATOL = 1e-6


def assert_same_clearance(actual: np.ndarray, ref: np.ndarray) -> None:
    """The same clearances to CLEARANCE_ATOL, NaN (not checked) at the same places."""
    assert actual.shape == ref.shape
    np.testing.assert_array_equal(np.isnan(actual), np.isnan(ref))
    np.testing.assert_allclose(actual, ref, rtol=0, atol=CLEARANCE_ATOL)


def test_batched_verification_equals_coal_one_sample_at_a_time():
    """verify builds every part's frames for all samples at once; the values are those of
    coal called one sample, part and obstacle at a time with ``_coal_part`` (to CLEARANCE_ATOL),
    on a motion that passes through obstacles, with a moving one, the ground (the column's
    foot not checked) and samples that are not finite."""
    prob = build_problem(load_scenario("scenarios/moving_obstacle.yaml"))
    obs = prob.obstacles
    assert any(o.shape.motion.moves for o in obs) and any(o.is_ground for o in obs)
    ref = verified_against_coal(prob, seed=5, noise=0.2, nan_row=7)
    assert np.isnan(ref).any() and (ref < 0).any()  # unchecked pairs and penetrations


def static_with(tmp_path: Path, name: str, obstacles: str):
    """The problem of the Sec. 4.2 scenario with its obstacles block replaced by
    ``obstacles`` (the YAML lines under ``obstacles:``), written as ``<name>.yaml``."""
    text = Path(STATIC).read_text()
    path = tmp_path / f"{name}.yaml"
    path.write_text(text.split("obstacles:")[0] + "obstacles:" + obstacles + "bounds:"
                    + text.split("\nbounds:")[1])
    return build_problem(load_scenario(path))


def verified_against_coal(prob, seed: int, noise: float, nan_row: int) -> np.ndarray:
    """``verify`` on a random motion from the start to the goal (``noise`` rad or m on each
    coordinate, the nodes of row ``nan_row`` not finite) equals coal called one sample, part
    and obstacle at a time (to CLEARANCE_ATOL); returns that reference array."""
    from kbplan.ocp.verify import part_points, resample, verify

    obs = prob.obstacles
    rng = np.random.default_rng(seed)
    t = prob.stage_times()
    s = np.linspace(0, 1, len(t))[:, None]
    Q = (prob.x0 + s * (prob.xg - prob.x0))[:, :10] + noise * rng.normal(size=(len(t), 10))
    Q[nan_row, :] = np.nan
    cp = verify(obs[0].parts, obs, prob.model, t, Q)
    ts, Qs = resample(t, Q)
    ref = coal_one_at_a_time(obs[0].parts, obs, part_points(prob.model, Qs), ts, cp.parts)
    assert_same_clearance(cp.values, ref)
    return ref


def coal_one_at_a_time(parts, obs, pts, ts, names):
    """The clearance array as ``coal.distance`` gives it called afresh for every sample, part
    and obstacle, on new coal objects (``_coal_part``, ``_coal_obstacle`` at the sample's
    time); NaN where a point is not finite and for the column's foot on the ground."""
    ref = np.full((len(ts), len(names), len(obs)), np.nan)
    for k, time in enumerate(ts):
        for j, n in enumerate(names):
            part = parts[n]
            a, b = pts[part.a][k], None if part.b is None else pts[part.b][k]
            if not np.isfinite(a).all() or (b is not None and not np.isfinite(b).all()):
                continue
            pg, pt = _coal_part(part, a, b)
            for i, o in enumerate(obs):
                if o.is_ground and n == "column" and n not in o.kept:
                    continue
                og, ot = _coal_obstacle(o.shape, float(time))
                ref[k, j, i] = coal.distance(pg, pt, og, ot, coal.DistanceRequest(),
                                             coal.DistanceResult())
    return ref


def test_verification_equals_coal_one_at_a_time_for_every_shape_and_motion(tmp_path):
    """verify asks coal through one ``ComputeDistance`` per part and obstacle, changing only
    the transforms and a capsule's half length from sample to sample; the values are those of
    fresh coal objects and ``coal.distance`` per sample (to CLEARANCE_ATOL) for every shape, static
    and moving (a moving half-space takes coal.distance on its plane of the sample), with the
    crane passing through them (GJK and EPA) and samples that are not finite."""
    prob = static_with(tmp_path, "every_shape", """
  d_safe: 0.1
  ground: {z: 0.0}
  spheres:
    - {center: [0.0, 10.0, 3.0], radius: 0.9}
    - {center: [-3.0, 6.0, 2.0], radius: 0.6, velocity: [0.2, 0.5, 0.1]}
  boxes:
    - {center: [-2.0, 8.5, 3.0], size: [1.0, 0.8, 2.5], yaw_deg: 20.0}
    - {center: [3.0, 7.0, 4.0], size: [0.6, 3.0, 0.7], yaw_deg: -35.0,
       path: [{t: 0.0, at: [3.0, 7.0, 4.0]}, {t: 5.0, at: [-1.0, 9.0, 5.0]}]}
  cylinders:
    - {center: [2.0, 9.3, 4.0], radius: 0.7, height: 3.0}
    - {center: [0.0, 5.0, 1.0], radius: 0.4, height: 1.5, velocity: [0.0, 0.8, 0.6]}
  half_spaces:
    - {point: [0.0, 12.0, 0.0], normal: [0.0, -1.0, 0.1]}
    - {point: [-9.0, 0.0, 0.0], normal: [1.0, 0.0, 0.0], velocity: [0.6, 0.0, 0.0]}
""")
    obs = prob.obstacles
    assert {type(o.shape) for o in obs} == {Sphere, Box, VerticalCylinder, HalfSpace}
    assert sum(o.shape.motion.moves for o in obs) == 4
    ref = verified_against_coal(prob, seed=11, noise=0.3, nan_row=12)
    assert (ref < 0).any() and (ref > 0).any() and np.isnan(ref).any()


@pytest.mark.parametrize("scenario", ["paper_static_obstacles_whole_crane", "moving_obstacle"])
def test_verification_of_parts_that_stand_still_equals_coal_one_at_a_time(scenario):
    """Where a part's frame repeats the previous sample's bit for bit (the column always, the
    whole crane while it holds still) and no obstacle moves, verify takes the previous
    values instead of asking coal again: they equal coal asked afresh, also after a sample
    that is not finite inside the still part and when the crane moves again; with a moving
    obstacle every sample is asked anew."""
    from kbplan.ocp.verify import part_points, resample, verify

    prob = build_problem(load_scenario(f"scenarios/{scenario}.yaml"))
    obs = prob.obstacles
    t = prob.stage_times()
    s = np.clip(np.linspace(-0.4, 1.2, len(t)), 0, 1)[:, None]  # still, moving, still
    Q = (prob.x0 + s * (prob.xg - prob.x0))[:, :10]
    Q[3, :] = np.nan
    cp = verify(obs[0].parts, obs, prob.model, t, Q)
    ts, Qs = resample(t, Q)
    pts = part_points(prob.model, Qs)
    ref = coal_one_at_a_time(obs[0].parts, obs, pts, ts, cp.parts)
    still = np.all(pts["payload"][1:] == pts["payload"][:-1], axis=1)
    assert still.sum() > 100 and (~still).sum() > 100 and np.isnan(ref).any()
    assert_same_clearance(cp.values, ref)


def test_verification_of_a_capsule_that_shrinks_to_a_ball_and_back():
    """A capsule whose two points meet at some samples is a ball there (coal.Sphere, no
    rotation) and a capsule again after: the values equal fresh coal objects per sample."""
    from kbplan.ocp.verify import RESAMPLE_DT, verify

    rng = np.random.default_rng(4)
    n = 40
    P = rng.normal(size=(n, len(POINT_NAMES), 3)) * 3.0 + [0.0, 8.0, 3.0]
    tip, pay = POINT_NAMES.index("tip"), POINT_NAMES.index("payload")
    for k in (3, 4, 5, 9, n - 1):  # the cable a ball at these samples
        P[k, pay] = P[k, tip]

    class GivenPoints:  # verify asks its model for the crane points and nothing else
        def crane_points_many(self, Q, p=None):
            return P

    prob = build_problem(load_scenario(STATIC))
    obs = prob.obstacles
    parts = crane_parts(prob.scenario.crane_params)
    cp = verify(parts, obs, GivenPoints(), np.arange(n) * RESAMPLE_DT, np.zeros((n, 10)))
    assert len(cp.t) == n and "cable" in cp.parts
    ref = coal_one_at_a_time(parts, obs, {m: P[:, i] for i, m in enumerate(POINT_NAMES)},
                             cp.t, cp.parts)
    assert (ref < 0).any()
    assert_same_clearance(cp.values, ref)


def test_batched_part_frames_equal_those_made_one_at_a_time():
    """The capsules' lengths, rotations and centres for many samples at once, against
    ``_coal_part`` per sample (to CLEARANCE_ATOL): random directions, the z axis and its opposite,
    and a capsule shrunk to a point (a ball)."""
    from kbplan.crane.collision import Part
    from kbplan.ocp.verify import _part_frames

    rng = np.random.default_rng(8)
    a = rng.normal(size=(40, 3))
    d = rng.normal(size=(40, 3))
    d[0], d[1], d[2], d[3] = [0, 0, 2.0], [0, 0, -3.0], [0, 0, 0], [1e-14, 0, 1.0]
    b = a + d
    part = Part("p", "a", "b", 0.3)
    L, R, centre = _part_frames(part, a, b)
    for k in range(len(a)):
        pg, pt = _coal_part(part, a[k], b[k])
        if isinstance(pg, coal.Capsule):
            assert pg.halfLength == pytest.approx(L[k] / 2, rel=1e-12) and L[k] > 0
        else:
            assert L[k] == 0
        np.testing.assert_allclose(R[k], pt.getRotation(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(centre[k], pt.getTranslation(), rtol=0, atol=1e-12)
    assert L[2] == 0 and (L > 0).sum() == len(a) - 1


def test_compiled_coal_loop_equals_coal_from_python_for_every_still_shape(tmp_path,
                                                                           monkeypatch):
    """With every obstacle still, verify asks coal for all samples of a part in one compiled
    call (``kbplan.ocp.coal_batch``: coal's C++ API, the same objects and queries): the values
    equal those of the Python loop and of fresh coal objects per sample (to CLEARANCE_ATOL) for a
    sphere, box, cylinder and half-space and the ground, with the crane passing through them
    (GJK and EPA, distances <= 0) and samples that are not finite."""
    from kbplan import codegen
    from kbplan.ocp import coal_batch
    from kbplan.ocp import verify as V

    # built (or loaded) here and waited for: an earlier test of this process may have left it
    # to a background compile, and then this process would use the Python loop
    monkeypatch.setattr(coal_batch, "_lib", [])
    with codegen.background(False):
        if not coal_batch.available():
            pytest.skip("no C++ compiler or coal headers: verify asks coal from Python")
    prob = static_with(tmp_path, "still_shapes", """
  d_safe: 0.1
  ground: {z: 0.0}
  spheres:
    - {center: [0.0, 10.0, 3.0], radius: 0.9}
  boxes:
    - {center: [-2.0, 8.5, 3.0], size: [1.0, 0.8, 2.5], yaw_deg: 20.0}
  cylinders:
    - {center: [2.0, 9.3, 4.0], radius: 0.7, height: 3.0}
  half_spaces:
    - {point: [0.0, 12.0, 0.0], normal: [0.0, -1.0, 0.1]}
""")
    obs = prob.obstacles
    assert {type(o.shape) for o in obs} == {Sphere, Box, VerticalCylinder, HalfSpace}
    assert not any(o.shape.motion.moves for o in obs)
    calls = []
    batch = coal_batch.part_distances
    monkeypatch.setattr(coal_batch, "part_distances",
                        lambda *a: calls.append(len(a[0])) or batch(*a))
    ref = verified_against_coal(prob, seed=3, noise=0.3, nan_row=9)
    assert calls and (ref < 0).any() and (ref > 0).any() and np.isnan(ref).any()
    t = prob.stage_times()
    rng = np.random.default_rng(3)
    s = np.linspace(0, 1, len(t))[:, None]
    Q = (prob.x0 + s * (prob.xg - prob.x0))[:, :10] + 0.3 * rng.normal(size=(len(t), 10))
    Q[9, :] = np.nan
    fast = V.verify(obs[0].parts, obs, prob.model, t, Q).values
    monkeypatch.setattr(coal_batch, "available", lambda: False)
    n = len(calls)
    slow = V.verify(obs[0].parts, obs, prob.model, t, Q).values
    assert len(calls) == n  # the Python loop this time
    assert_same_clearance(fast, slow)
    assert_same_clearance(slow, ref)


def test_resampling_keeps_both_ends_of_the_motion():
    """The verification resamples every 10 ms from the first sample and always includes the
    last one (a motion whose length is no multiple of 10 ms, and one that is), with q linear
    between the samples."""
    from kbplan.ocp.verify import resample

    Q = np.array([[0.0, 1.0], [2.1, -1.0]])
    for t1, n in ((0.105, 12), (0.1, 11)):
        ts, Qs = resample(np.array([0.0, t1]), Q)
        assert len(ts) == n and ts[0] == 0.0 and ts[-1] == t1
        np.testing.assert_allclose(np.diff(ts[:11]), 0.01, rtol=1e-9)
        np.testing.assert_allclose(Qs[-1], Q[-1], rtol=0, atol=1e-15)
        np.testing.assert_allclose(Qs[:, 0], 2.1 * ts / t1, rtol=1e-12, atol=1e-15)


def test_outer_boom_part_reaches_the_tip_through_the_extension():
    """The outer boom's capsule runs from the knuckle to the boom tip (the extension is part
    of it): a sphere around the middle of the extension, clear of every other part, is inside
    the outer boom, and the start check says so, naming the part."""
    from kbplan.errors import ScenarioError
    from kbplan.ocp.scenario import scenario_from_data

    here = [4.7321, 8.1962, 3.0]
    base = {"name": "boom", "task": {"start": {"payload": here}, "goal": {"payload": here},
                                     "horizon": 0.3, "dt": 0.1}}
    pr = build_problem(scenario_from_data(base, "<test>"))
    P = pr.model.crane_points_many(pr.x0[None, :10])[0]
    ext, tip = P[POINT_NAMES.index("ext_base")], P[POINT_NAMES.index("tip")]
    assert np.linalg.norm(tip - ext) > 1.0  # the extension is out: d4 = 3 m
    mid = ((ext + tip) / 2).tolist()
    data = {**base, "obstacles": {"spheres": [{"name": "on_ext", "center": mid, "radius": 0.2}]}}
    with pytest.raises(ScenarioError) as err:
        scenario_from_data(data, "<test>")
    assert "outer_boom" in str(err.value) and "task.start" in str(err.value)
    parts = crane_parts(pr.scenario.crane_params)
    assert (parts["outer_boom"].a, parts["outer_boom"].b) == ("knuckle", "tip")
