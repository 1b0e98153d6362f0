"""Receding-horizon DDP in the loop (kbplan.sim.mpc), against independent computations.

The shift warm start reproduces the shifted plan exactly from the plan's own state; the
overrun rule sends the previous plan's next control (an injected clock makes one cycle slow);
seeded noisy runs are identical across processes; a zero-disturbance closed loop reproduces the
offline plan's executed motion; the gust enters as J_p^T f (checked against a numpy KKT solve);
the CLI writes the documented group.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.crane import symbolic as sym
from kbplan.crane.params import PARAM_INDEX
from kbplan.errors import KbplanError
from kbplan.ocp.problem import build_problem
from kbplan.ocp.scenario import scenario_from_data
from kbplan.sim import SimSettings, simulate
from kbplan.sim.execute import plant_step, plant_step_forced
from kbplan.sim.mpc import (
    Controller,
    Gust,
    MovingSphere,
    MPCSettings,
    controller_w,
    parse_disturbance,
    parse_noise,
    shift_plan,
)
from kbplan.sim.mpc import run_mpc as _run_mpc
from kbplan.solvers import ddp

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()

SCENARIO = {
    "name": "mpc_test", "profile": "paper",
    "crane": {"preset": "light"},  # the 1 t payload: a 1.5 s motion is within its forces
    "task": {"start": {"payload": [4.7321, 8.1962, 3.0]},
             "goal": {"payload": [3.5, 8.9, 3.2]},
             "horizon": 1.5, "dt": 0.1, "integrator": "rk4",
             # the paper's cost over 1.5 s ends 0.29 m short of the goal (measured): these
             # tests judge tracking, timing and clearance, so the goal check is widened here
             "goal_tolerance": 0.5},
    "obstacles": {"spheres": [{"name": "far", "center": [-4.0, 8.0, 3.0], "radius": 0.5}]},
}


#: the closed loops of these tests plan on the scenario's own model: the finer model of the
#: short horizons (default on) is tested once, on first-order hold with Euler, whose finer
#: step code compiles in seconds (RK4's two-substep code takes about 100 s on an empty
#: cache, and the logic that picks the model does not depend on the integrator)
ZOH = {"fine_nodes": 0}


def frozen() -> float:
    """A clock that stands still: no cycle overruns and no budget cuts an iteration short,
    whatever the load of the machine (a loaded one made the wall clock's cycles overrun and
    plans differ), so a closed loop is one computation. The budget and overrun rules have
    their own tests, on a clock made slow on purpose."""
    return 0.0


def run_mpc(problem, offline, settings=None, clock=frozen, progress=None):  # noqa: ANN001, ANN201
    """kbplan.sim.mpc.run_mpc on the frozen clock unless a test passes its own."""
    return _run_mpc(problem, offline, settings, clock=clock, progress=progress)


@pytest.fixture(scope="module")
def planned():
    problem = build_problem(scenario_from_data(SCENARIO, "<test>"))
    run = ddp.solve(problem)
    run.name = "ddp"
    assert run.status == "converged"
    return problem, run


def test_shift_plan_moves_nodes_and_repeats_the_tail():
    rng = np.random.default_rng(1)
    N = 6
    X, V, K = rng.normal(size=(N + 1, 20)), rng.normal(size=(N, 4)), rng.normal(size=(N, 80))
    Xs, Vs, Ks = shift_plan(X, V, K, 2)
    np.testing.assert_array_equal(Xs[:N - 1], X[2:])
    np.testing.assert_array_equal(Vs[:N - 2], V[2:])
    np.testing.assert_array_equal(Ks[:N - 2], K[2:])
    assert (Xs[N - 1:] == X[-1]).all() and (Vs[N - 2:] == V[-1]).all()
    assert (Ks[N - 2:] == K[-1]).all()
    for a, b in zip(shift_plan(X, V, K, 0), (X, V, K), strict=True):
        np.testing.assert_array_equal(a, b)


def test_shift_warm_start_reproduces_the_shifted_plan(planned):
    """From the plan's own state at node k, the feedback rollout of the shifted plan (alpha 0)
    is the plan's tail: the warm start changes nothing where nothing changed."""
    problem, run = planned
    ctl = Controller(problem, run, MPCSettings())
    k = 3
    t_plan = k * problem.dt
    Xs, Vs, Ks = ctl.shifted(t_plan)
    assert len(Vs) == problem.N - k  # shrinking horizon: to the scenario's end
    solver = ctl.solvers[len(Vs)]
    it = solver.rollout(Xs, Vs, Ks, np.zeros((len(Vs), 4)), 0.0, ctl.w)
    np.testing.assert_allclose(it.X, run.x[k:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(it.V * problem.u_scale, run.u[k:], rtol=0, atol=1e-6)
    # and a perturbed start is pulled back toward the plan by the gains: the deviation at the
    # end is smaller than the open-loop one
    x0 = run.x[k].copy()
    x0[18] += 0.02  # sway rate
    Xs[0] = x0
    fb = solver.rollout(Xs, Vs, Ks, np.zeros((len(Vs), 4)), 0.0, ctl.w)
    ol = solver.open_loop(x0, Vs, ctl.w)
    assert np.abs(fb.X[-1] - run.x[-1]).max() < np.abs(ol.X[-1] - run.x[-1]).max()


def test_overrun_sends_the_previous_plans_next_control(planned):
    problem, run = planned
    slow = 3  # this cycle takes 0.25 s on the injected clock

    class Clock:
        def __init__(self) -> None:
            self.now, self.calls = 0.0, 0

        def __call__(self) -> float:
            self.calls += 1
            return self.now

    clock = Clock()
    s = MPCSettings(**ZOH)
    orig = Controller.cycle

    def cycle(self, *a, **kw):  # noqa: ANN001, ANN202
        out = orig(self, *a, **kw)
        clock.now += 0.25 if int(round(a[1] / 0.1)) == slow else 0.001
        return out

    Controller.cycle = cycle
    try:
        m = run_mpc(problem, run, s, clock=clock)
    finally:
        Controller.cycle = orig
    st = [c.status for c in m.cycles]
    assert st[slow] == "overrun" and m.overruns == 1
    assert all(x != "overrun" for i, x in enumerate(st) if i != slow)
    assert np.isnan(m.cycles[slow].plan_u).all()
    # the applied control of the slow period is the previous plan's next one, exactly
    prev = m.cycles[slow - 1].plan_u
    i0 = int(round(slow * s.period / s.dt))
    applied = m.sim.u[i0:i0 + int(round(s.period / s.dt))]
    np.testing.assert_array_equal(applied, np.tile(prev[1], (len(applied), 1)))
    assert m.sim.metrics["overruns"] == 1.0


def test_zero_disturbance_mpc_reproduces_the_offline_plans_execution(planned):
    """Without disturbances the closed loop executes the offline plan's motion (the plan run
    with its own DDP gains on the same plant) to within 1 cm of payload position at every
    1 ms sample, and reaches the goal as well: the controller on the plan's own model (the
    finer model of the short horizons plans a motion the offline plan does not know)."""
    problem, run = planned
    sim = simulate(run, problem, SimSettings(feedback="gains"))
    m = run_mpc(problem, run, MPCSettings(mode="converge", sway_margin_deg=0.0, **ZOH))
    gap = np.linalg.norm(m.sim.payload - sim.payload, axis=1)
    assert gap.max() < 0.01, gap.max()
    assert m.sim.feasible and m.overruns == 0
    assert m.sim.metrics["terminal_error_m"] < sim.metrics["terminal_error_m"] + 0.005
    # the closed loop is judged like every executed motion: with a goal tolerance below its
    # terminal error the same motion is not solved, and the violation says why
    from kbplan.sim.mpc import judge_whole_crane

    err = m.sim.metrics["terminal_error_m"]
    tight = build_problem(scenario_from_data(
        {**SCENARIO, "task": {**SCENARIO["task"], "goal_tolerance": err / 2}}, "<test>"))
    judge_whole_crane(tight, m.sim, m.sim.t, m.sim.x)
    assert not m.sim.feasible
    assert any(v.startswith("goal missed") for v in m.sim.violations), m.sim.violations


def test_seeded_noisy_runs_are_reproducible_across_processes(tmp_path):
    code = (
        "import sys, hashlib, numpy as np\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from kbplan.ocp.problem import build_problem\n"
        "from kbplan.ocp.scenario import scenario_from_data\n"
        "from kbplan.solvers import ddp\n"
        "from kbplan.sim.mpc import run_mpc, MPCSettings\n"
        f"p = build_problem(scenario_from_data({SCENARIO!r}, '<t>'))\n"
        "r = ddp.solve(p); r.name = 'ddp'\n"
        "m = run_mpc(p, r, MPCSettings(noise_q=1e-4, noise_qd=1e-3, seed=int(sys.argv[1]),"
        " fine_nodes=0), clock=lambda: 0.0)\n"  # the frozen clock: see frozen
        "print(hashlib.sha256(m.sim.x.tobytes()).hexdigest())\n")
    f = tmp_path / "run.py"
    f.write_text(code)

    def digest(seed: int) -> str:
        out = subprocess.run([sys.executable, str(f), str(seed)], capture_output=True,
                             text=True, check=True)
        return out.stdout.strip().splitlines()[-1]

    def here(seed: int) -> str:  # the same run in this process
        import hashlib

        p = build_problem(scenario_from_data(SCENARIO, "<t>"))
        r = ddp.solve(p)
        r.name = "ddp"
        m = run_mpc(p, r, MPCSettings(noise_q=1e-4, noise_qd=1e-3, seed=seed, fine_nodes=0))
        return hashlib.sha256(m.sim.x.tobytes()).hexdigest()

    a = digest(7)
    assert here(7) == a
    assert here(8) != a


def test_gust_is_the_generalized_force_of_the_payload(planned):
    """(x+ with f - x+ without) / h over a tiny step is the acceleration a of the KKT system
    [[M, G^T], [G, 0]] [a; l] = [J_p^T f; 0], J_p by central differences (numpy)."""
    problem, _ = planned
    m = problem.model
    x = problem.x0.copy()
    x[10:] = 0.05
    u = problem.u_hold
    f = np.array([2000.0, -500.0, 300.0])
    h = 1e-6
    c = np.array([h, *m.xi])
    a = np.asarray(plant_step_forced()(x, u, u, m.p, c, f)).ravel()
    b = np.asarray(plant_step()(x, u, u, m.p, c)).ravel()
    np.testing.assert_array_equal(np.asarray(plant_step_forced()(x, u, u, m.p, c,
                                                                 np.zeros(3))).ravel(), b)
    acc = (a - b)[10:] / h
    q = x[:10]
    J = np.empty((3, 10))
    for i in range(10):
        e = np.zeros(10)
        e[i] = 1e-6
        J[:, i] = (m.payload_position(q + e) - m.payload_position(q - e)) / 2e-6
    M, G = m.mass_matrix(q), m.constraint_jacobian(q)
    K = np.block([[M, G.T], [G, np.zeros((4, 4))]])
    ref = np.linalg.solve(K, np.concatenate([J.T @ f, np.zeros(4)]))[:10]
    np.testing.assert_allclose(acc, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())


def test_moving_sphere_and_parsing():
    s = parse_disturbance("sphere:center=1/2/3,radius=0.5,velocity=0/-1/0,moves_at=2,"
                          "stops_at=3,appears_at=2,name=ball")
    assert isinstance(s, MovingSphere) and s.name == "ball"
    np.testing.assert_allclose(s.center_at(1.0), [1, 2, 3])
    np.testing.assert_allclose(s.center_at(2.5), [1, 1.5, 3])
    np.testing.assert_allclose(s.center_at(9.0), [1, 1, 3])
    g = parse_disturbance("gust:t=1.5,duration=0.5,force=2000/0/0")
    assert isinstance(g, Gust)
    assert g.at(1.49).sum() == 0 and g.at(1.5)[0] == 2000 and g.at(2.0).sum() == 0
    assert parse_noise("q=1e-3,qd=2e-3") == (1e-3, 2e-3)

    for bad in ("gust:t=1", "wind:t=1", "sphere:center=1/2,radius=1", "gust:t=x,duration=1,"
                "force=1/2/3", "gust:t=1,duration=1,force=1/2/3,colour=red"):
        with pytest.raises(KbplanError):
            parse_disturbance(bad)


def _least_part_clearance(m) -> float:  # noqa: ANN001
    """The least clearance of any crane part from any obstacle at its true position, every
    1 ms (the coal verification's metrics)."""
    parts = [v for k, v in m.sim.metrics.items()
             if k.startswith("min_clearance_") and not k[len("min_clearance_")].isdigit()]
    assert len(parts) >= 6  # column, booms, cylinders, cable, payload
    return min(parts)


def test_appearing_sphere_is_avoided_by_the_whole_crane(planned):
    """A sphere that rises onto the planned path once the motion runs (unknown before) is
    kept d_safe away from every part of the crane at every 1 ms sample (coal, the sphere at
    its true position): the controller replans from several starts when it appears. The same
    sphere never seen hits the crane, and seen but without the multi-start replanning (one
    DDP iteration per cycle, no recovery) it is not kept d_safe away either: the test has
    teeth."""
    problem, run = planned
    target = run.payload[8]
    d_safe = problem.scenario.obstacles.d_safe

    def sphere(appears_at: float) -> MovingSphere:
        return MovingSphere(center=tuple(target - [0.0, 0.0, 0.6]), radius=0.2,
                            velocity=(0.0, 0.0, 1.5), moves_at=0.4, stops_at=0.8,
                            appears_at=appears_at)

    np.testing.assert_allclose(sphere(0).center_at(1.0), target)
    m = run_mpc(problem, run, MPCSettings(spheres=[sphere(0.4)], **ZOH))
    assert _least_part_clearance(m) >= d_safe
    assert not [v for v in m.sim.violations if "clearance" in v]
    # and the sway kept its bound while avoiding (every 1 ms sample)
    assert m.sim.metrics["max_sway_deg"] <= problem.scenario.bounds.phi_max_deg
    statuses = [c.status for c in m.cycles]
    assert statuses[4] in ("replan", "hold", "unsafe") and "replan" in statuses
    assert m.sim.metrics["replan_cycles"] == statuses.count("replan")
    one = run_mpc(problem, run, MPCSettings(spheres=[sphere(0.4)], replan_cycles=0,
                                            recover=False, **ZOH))
    assert _least_part_clearance(one) < d_safe
    # one iteration per cycle, but iterating on while a plan leaves its bounds: clear too
    rec = run_mpc(problem, run, MPCSettings(spheres=[sphere(0.4)], replan_cycles=0, **ZOH))
    assert _least_part_clearance(rec) >= d_safe and "recover" in [c.status for c in rec.cycles]
    blind = run_mpc(problem, run, MPCSettings(spheres=[sphere(99.0)], **ZOH))
    assert _least_part_clearance(blind) < 0
    assert any("moving 1" in v and "inside it" in v for v in blind.sim.violations)


def test_detour_starts_displace_the_seen_sphere_only(planned):
    """The multi-start's detours move a seen sphere (its centre and both waypoints of its
    predicted path) by detour_m up, out, sideways, in and down, and nothing else of w; an
    unseen sphere gives no detours."""
    from kbplan.sim.mpc import mpc_scenario

    problem, run = planned
    sp = MovingSphere(center=(2.0, 6.0, 3.0), radius=0.3, velocity=(0.0, 0.0, 1.0),
                      moves_at=0.2, appears_at=0.3)
    s = MPCSettings(spheres=[sp], detour_m=0.7)
    ctl = Controller(build_problem(mpc_scenario(problem.scenario, [sp])), run, s)
    assert ctl.detours(0.1, ctl.obstacle_w(0.1)) == []
    w = ctl.obstacle_w(0.5)
    sl = ctl.obs_slots[ctl.slot_of[0]]
    radial = np.array([2.0, 6.0, 0.0]) / np.hypot(2.0, 6.0)
    side = np.array([-radial[1], radial[0], 0.0])
    want = [(0, 0, 1), radial, side, -side, -radial, (0, 0, -1)]
    got = ctl.detours(0.5, w)
    assert len(got) == len(want)
    for wc, d in zip(got, want, strict=True):
        diff = wc - w
        for j in (0, 6, 9):
            np.testing.assert_allclose(diff[sl.start + j:sl.start + j + 3],
                                       0.7 * np.asarray(d, dtype=float), atol=1e-12)
            diff[sl.start + j:sl.start + j + 3] = 0.0
        assert not diff.any()


@pytest.mark.usefixtures("uncompiled")  # a layout of its own (a box, moving spheres); no solve
def test_detours_follow_the_obstacle_layout(planned):
    """On a scene of another layout (two spheres of the scenario, one of them with a
    velocity, a box, the ground; two disturbance spheres, one replacing a scenario sphere),
    each detour moves the seen sphere's whole predicted path by detour_m and nothing else:
    every obstacle's anchor, evaluated from w by the shape's own motion at the stage times,
    is where it was, the seen sphere's displaced by d; the rest of w is untouched."""
    from kbplan.ocp.constraints.shapes import NP
    from kbplan.sim.mpc import mpc_scenario

    problem, run = planned
    data = {**SCENARIO, "obstacles": {
        "spheres": [{"name": "a", "center": [-4.0, 8.0, 3.0], "radius": 0.5},
                    {"name": "b", "center": [0.0, 11.0, 6.0], "radius": 0.4,
                     "velocity": [0.1, 0.0, 0.0]}],
        "boxes": [{"name": "wall", "center": [0.0, 12.0, 1.0], "size": [1.0, 0.2, 2.0]}],
        "ground": {"z": -0.5}}}
    sc = scenario_from_data(data, "<test>")
    seen = MovingSphere(center=(2.0, 6.0, 3.0), radius=0.3, velocity=(0.0, 0.0, 1.0),
                        moves_at=0.2, appears_at=0.3, name="seen")
    later = MovingSphere(center=(-4.0, 8.0, 3.0), radius=0.5, velocity=(1.0, 0.0, 0.0),
                         appears_at=5.0, replaces="a")
    s = MPCSettings(spheres=[later, seen], detour_m=0.7)
    prob = build_problem(mpc_scenario(sc, s.spheres))
    ctl = Controller(prob, run, s)
    names = [o.name for o in prob.obstacles]
    assert names[:3] == ["a", "b", "seen"] and "wall" in names and "ground" in names
    i_seen = names.index("seen")
    assert ctl.slot_of == [0, i_seen]
    t_plan = 0.5
    w = ctl.obstacle_w(t_plan)
    times = np.linspace(0.0, 2.0, 9)

    def anchors(wv: np.ndarray) -> list[np.ndarray]:
        out = []
        for o, sl in zip(prob.obstacles, ctl.obs_slots, strict=True):
            m = wv[sl]
            sh = o.shape
            out.append(np.array([sh.motion.at(NP, m[:3], m[3 + sh.n_own:], np.asarray(t))
                                 for t in times]))
        return out

    base = anchors(w)
    radial = np.array([2.0, 6.0, 0.0]) / np.hypot(2.0, 6.0)
    side = np.array([-radial[1], radial[0], 0.0])
    want = [(0, 0, 1), radial, side, -side, -radial, (0, 0, -1)]
    got = ctl.detours(t_plan, w)
    assert len(got) == len(want)
    own = np.zeros(len(w), dtype=bool)
    for sl in ctl.obs_slots:
        own[sl] = True
    for wc, d in zip(got, want, strict=True):
        for k, (a, b) in enumerate(zip(anchors(wc), base, strict=True)):
            shift = 0.7 * np.asarray(d, dtype=float) if k == i_seen else np.zeros(3)
            np.testing.assert_allclose(a - b, np.tile(shift, (len(times), 1)), atol=1e-12)
        np.testing.assert_array_equal(wc[~own], w[~own])
        radius = ctl.obs_slots[i_seen].start + 3
        assert wc[radius] == w[radius]


def test_controller_sway_margin_is_inside_the_planning_bound(planned):
    """The controller's sway bound is --sway-margin inside the scenario's planning bound
    (phi_max_deg - margins.sway_deg), at every bounded angle and both signs: with no
    planning margin phi_max - 0.5 deg, with a 1 deg one phi_max - 1.5 deg, and with a zero
    controller margin the plan's own bound."""
    from kbplan.ocp.constraints import SwayBound

    problem, run = planned
    for margin, extra, want in ((0.0, 0.5, 9.5), (1.0, 0.5, 8.5), (1.0, 0.0, 9.0)):
        sc = scenario_from_data({**SCENARIO, "margins": {"sway_deg": margin}}, "<test>")
        prob = build_problem(sc)
        ctl = Controller(prob, run, MPCSettings(sway_margin_deg=extra))
        (i, c), = [(i, c) for i, c in enumerate(prob.constraints) if isinstance(c, SwayBound)]
        got = ctl.w[prob.layout.slots[f"c{i}"]]
        np.testing.assert_allclose(got, np.tile([-1.0, 1.0], len(c.indices))
                                   * np.radians(want), rtol=0, atol=1e-15)
        if extra == 0.0:
            np.testing.assert_array_equal(got, c.params())


@pytest.mark.usefixtures("uncompiled")  # first-order hold with RK4: no other fast test's structure
def test_hold_goal_is_rest_where_the_crane_is():
    """The safety fallback plans to come to rest at the crane's present configuration, on
    the holding forces there (first-order hold: the forces the cost ends on), with the same
    obstacles."""
    problem = build_problem(scenario_from_data(FOH, "<test>"))
    run = ddp.solve(problem)
    ctl = Controller(problem, run, MPCSettings(**ZOH))
    x = np.asarray(run.x)[6, :sym.NX]
    w = ctl.obstacle_w(0.6)
    wh = ctl.hold_w(x, w)
    L = problem.layout
    np.testing.assert_array_equal(wh[L.slots["xd"]][:10], x[:10])
    assert not wh[L.slots["xd"]][10:].any()
    xd = wh[L.slots["xd"]]
    np.testing.assert_allclose(wh[L.slots["u_goal"]] * problem.u_scale,
                               problem.model.holding_controls(xd), rtol=1e-12)
    assert not np.allclose(wh[L.slots["u_goal"]], w[L.slots["u_goal"]])  # it moved
    rest = np.ones(len(w), bool)
    for k in ("xd", "u_goal", "v_ref"):
        if k in L.slots:
            rest[L.slots[k]] = False
    np.testing.assert_array_equal(wh[rest], w[rest])


def test_prediction_chain_equals_step_by_step(planned):
    """The delay prediction and the mass fit chain the compiled step in one call: the same
    state as RK4 steps one by one (zoh: runs of equal commands; foh: a ramp)."""
    from kbplan.sim.mpc import PREDICT_STEP, predict

    problem, _ = planned
    step = plant_step()
    p, xi, h = problem.model.p, problem.model.xi, 1e-3
    u = np.asarray(problem.u_hold, dtype=float)
    rng = np.random.default_rng(3)
    x0 = np.asarray(problem.x0) + np.r_[np.zeros(10), 0.01 * rng.normal(size=10)]
    cmds = np.tile(u, (51, 1))
    cmds[23:] *= 1.02  # a run of 23 and one of 27 plant steps
    x = x0
    for a, b in ((0, 23), (23, 50)):
        n = int(np.ceil((b - a) * h / PREDICT_STEP - 1e-9))
        for _ in range(n):
            x = np.asarray(step(x, cmds[a], cmds[a], p, np.r_[(b - a) * h / n, xi])).ravel()
    np.testing.assert_array_equal(predict(x0, cmds, h, step, p, xi), x)
    ramp = u[None, :] * (1 + 0.001 * np.arange(51)[:, None])
    x = x0
    for j in range(0, 50, 10):
        x = np.asarray(step(x, ramp[j], ramp[j + 10], p, np.r_[10 * h, xi])).ravel()
    np.testing.assert_array_equal(predict(x0, ramp, h, step, p, xi, foh=True), x)
    # the mass fit's two predictions in one mapped call: each bit for bit its own call
    from kbplan.sim.mpc import predict, predict_many

    q = np.array(p, dtype=float)
    q[PARAM_INDEX["payload.mass"]] *= 1.01
    for c, foh in ((cmds, False), (ramp, True)):
        both = predict_many(x0, c, h, step, [p, q], xi, foh)
        one = [predict(x0, c, h, step, v, xi, foh) for v in (p, q)]
        assert not np.array_equal(one[0], one[1])  # the mass changes the motion
        for x_many, x_one in zip(both, one, strict=True):
            np.testing.assert_array_equal(x_many, x_one)


@pytest.mark.usefixtures("uncompiled")  # the finer RK4 model: 100 s of gcc, 2 s uncompiled
def test_controller_model_substeps(planned):
    """--substeps gives the controller a finer model than the scenario's (its own built
    problem), warm-started from the same offline plan; the plant is unchanged."""
    problem, run = planned
    m = run_mpc(problem, run, MPCSettings(substeps=2, **ZOH))
    assert m.settings.substeps == 2 and len(m.cycles) == 15
    assert m.name == "rti_p0.1_sub2_fine0"
    assert m.sim.metrics["terminal_error_m"] < 0.5  # the scenario's widened goal check
    with pytest.raises(KbplanError, match="substeps"):
        MPCSettings(substeps=0).validate(0.1)


@pytest.mark.usefixtures("uncompiled")  # the finer model's structures are this test's own
def test_finer_model_plans_only_the_short_horizons():
    """The plans of horizons of at most fine_nodes nodes are trajectories of the finer model
    (2 substeps: each planned state is that model's step from the one before under the
    plan's force ramp), the longer ones of the scenario's own model (1 step); the two models
    differ by far more than the tolerance, so the check tells them apart. (First-order hold,
    the executable scenario's, with Euler: see ZOH.)"""
    from kbplan.crane.model import compiled_steps

    problem = build_problem(scenario_from_data(FOH_EULER, "<test>"))
    run = ddp.solve(problem)
    run.name = "ddp"
    fine_nodes = 5
    m = run_mpc(problem, run, MPCSettings(fine_nodes=fine_nodes, estimate_mass=False))
    c = problem.step_c
    steps = {k: compiled_steps("euler", k, "foh")[0] for k in (1, 2)}
    us = problem.u_scale

    def roll(k: int, x0: np.ndarray, F: np.ndarray) -> np.ndarray:
        z = [np.concatenate([x0, F[0] / us])]
        for j in range(len(F) - 1):
            r = (F[j + 1] - F[j]) / problem.dt
            z.append(np.asarray(steps[k](z[-1], r, problem.model.p, c)).ravel())
        return np.array(z)[:, :sym.NX]

    def check(mm, fine_below: int) -> set[bool]:
        kinds = set()
        for cy in mm.cycles:
            n = int(np.sum(np.isfinite(cy.plan_u[:, 0])))
            X, F = cy.plan_x[:n], cy.plan_u[:n]  # the forces at the nodes 0 .. n-1
            own, other = (2, 1) if n <= fine_below else (1, 2)
            np.testing.assert_allclose(roll(own, X[0], F), X, rtol=0, atol=1e-9)
            assert np.abs(roll(other, X[0], F) - X).max() > 1e-6
            kinds.add(n <= fine_below)
        return kinds

    assert check(m, fine_nodes) == {True, False}
    assert m.name == "rti_p0.1_fine5"
    # switched off: every plan on the scenario's model
    assert check(run_mpc(problem, run, MPCSettings(fine_nodes=0, estimate_mass=False)),
                 0) == {False}
    for bad in ({"fine_nodes": -1}, {"fine_substeps": 0}):
        with pytest.raises(KbplanError, match=next(iter(bad))):
            MPCSettings(**bad).validate(0.1)


def test_cli_writes_the_mpc_group(tmp_path):
    import yaml

    scen = tmp_path / "s.yaml"
    scen.write_text(yaml.safe_dump(SCENARIO))
    out = tmp_path / "m.h5"
    r = runner.invoke(app, ["mpc", str(scen), "--out", str(out), "--no-plots", "--quiet",
                            "--fine-nodes", "0",
                            "--disturbance", "gust:t=0.5,duration=0.2,force=500/0/0"])
    assert r.exit_code in (0, 3), r.output
    with h5py.File(out) as f:
        g = f["ddp/mpc/rti_p0.1_fine0_gust1"]
        n = len(g["cycle_t"])
        assert n == 15 and g["solve_time_s"].shape == (n,) and g["plan_x"].shape == (n, 16, 20)
        assert g["x"].shape == (1501, 20) and list(g["u"].attrs["names"]) == list(sym.U_NAMES)
        assert g["status"].shape == (n,) and "metric_terminal_error_m" in g.attrs
        # every dataset of the closed-loop group has units (the interface's rule; status had
        # none)
        missing = []
        g.visititems(lambda k, v: missing.append(k) if isinstance(v, h5py.Dataset)
                     and "units" not in v.attrs else None)
        assert missing == []
    bad = runner.invoke(app, ["mpc", str(scen), "--period", "0.15", "--out", str(out)])
    assert bad.exit_code == 1 and "period" in bad.output
    bad = runner.invoke(app, ["mpc", str(scen), "--goal", "hard", "--out", str(out)])
    assert bad.exit_code == 1 and "goal 'hard': allowed plan, soft" in bad.output


def test_seen_sphere_is_predicted_along_its_velocity():
    """The planner's rows see a moving sphere where it truly is over the prediction time
    (c(t) + v tau, the stage time tau an input of the rows), not where it stood when seen;
    after it, where the prediction ends."""
    import copy

    from kbplan.ocp.constraints.shapes import NP
    from kbplan.sim.mpc import mpc_scenario

    sc = scenario_from_data(SCENARIO, "<test>")
    sp = MovingSphere(center=(3.0, 7.0, 2.0), radius=0.3, velocity=(0.5, -1.0, 0.25),
                      moves_at=0.2, appears_at=0.2)
    prob = build_problem(mpc_scenario(sc, [sp]))
    run = copy.copy(ddp.solve(build_problem(sc)))
    s = MPCSettings(spheres=[sp], sphere_growth=0.0)
    ctl = Controller(prob, run, s)
    i = ctl.slot_of[0]
    shape = prob.obstacles[i].shape
    t_meas, t_plan = 0.5, 0.6  # measured at 0.5 s, plan from 0.6 s (a 0.1 s delay)
    w = ctl.obstacle_w(t_meas, t_plan)
    T = ctl.predict_s
    assert T == pytest.approx(problem_T := 1.5) and s.predict_s is None  # the whole horizon
    for tau in (0.0, 0.1, T):  # along its velocity over the prediction time
        where = np.asarray(shape.where(NP, w[ctl.obs_slots[i]], np.asarray(tau)))
        np.testing.assert_allclose(where, sp.center_at(t_plan + tau), atol=1e-12)
    held = np.asarray(shape.where(NP, w[ctl.obs_slots[i]], np.asarray(problem_T + 1.0)))
    np.testing.assert_allclose(held, sp.center_at(t_plan + T), atol=1e-12)
    short = Controller(prob, run, MPCSettings(spheres=[sp], sphere_growth=0.0, predict_s=0.3))
    w3 = short.obstacle_w(t_meas, t_plan)
    held = np.asarray(shape.where(NP, w3[short.obs_slots[i]], np.asarray(1.0)))
    np.testing.assert_allclose(held, sp.center_at(t_plan + 0.3), atol=1e-12)
    # before it appears it is parked far away, still
    w0 = ctl.obstacle_w(0.1)
    far = np.asarray(shape.where(NP, w0[ctl.obs_slots[i]], np.asarray(1.0)))
    assert far[2] < -1e3


FOH = {**SCENARIO, "name": "mpc_foh", "task": {**SCENARIO["task"], "hold": "foh"},
       "bounds": {"u_rate_max": [1.0e5] * 4}, "weights": {"Qf": 1.0e4}}
FOH_EULER = {**FOH, "name": "mpc_foh_euler", "task": {**FOH["task"], "integrator": "euler"}}


@pytest.mark.usefixtures("uncompiled")  # as test_hold_goal_is_rest_where_the_crane_is
def test_foh_mpc_keeps_the_rate_bound_at_every_ms_and_estimates_the_mass():
    """With first-order hold the controller commands continuous forces from its planner
    state (x, u): under a 20 % heavier payload and a gust, the applied forces never change
    faster than u_rate_max between two 1 ms samples (the bound is reached, so it matters),
    and the online estimate ends within 1 % of the true payload mass (nominal 1 t)."""
    problem = build_problem(scenario_from_data(FOH, "<test>"))
    run = ddp.solve(problem)
    run.name = "ddp"
    assert problem.foh and len(run.u) == problem.N + 1
    s = MPCSettings(mass_scale=1.2, gusts=[Gust(0.5, 0.3, (3000.0, 0.0, 0.0))], **ZOH)
    m = run_mpc(problem, run, s)
    U = m.sim.u
    assert np.all(np.isfinite(U))
    rate = np.abs(np.diff(U, axis=0)) / s.dt
    assert rate.max() <= 1.0e5 * (1 + 1e-9), rate.max()
    assert rate.max() >= 0.99e5  # the plan with the disturbances wants more: it is clipped
    np.testing.assert_allclose(U[0], problem.u_hold, rtol=0, atol=1e-6)  # continuous start
    true_mass = m.sim.metrics["mass_true_kg"]
    assert abs(m.sim.metrics["mass_estimate_final_kg"] - true_mass) < 0.01 * true_mass
    # and without the estimate the planner keeps the nominal mass
    m0 = run_mpc(problem, run, MPCSettings(mass_scale=1.2, estimate_mass=False, **ZOH))
    assert {c.mass_estimate for c in m0.cycles} == {true_mass / 1.2}


def test_mpc_table_matches_the_plans_obstacles_by_name(planned):
    """With a disturbance sphere the closed loop has one obstacle more than the plan, before
    the ground: the table's plan column gives each obstacle the plan's own figure (computed
    here from the plan's payload path), '-' for the sphere the plan never knew, and the parts'
    rows their least verified clearance (the table put the plan's ground clearance on the
    sphere's row before, and a cable row that was always '-')."""
    from rich.console import Console

    from kbplan.io.tables import mpc_table

    problem, run = planned
    sp = MovingSphere(center=(-4.0, 3.0, 3.0), radius=0.3, velocity=(0.0, 0.0, 0.0))
    m = run_mpc(problem, run, MPCSettings(spheres=[sp], **ZOH))
    assert m.obstacle_names == ["far", "moving 1", "ground"]
    console = Console(record=True, width=250)
    console.print(mpc_table(m))
    cells = {}
    for line in console.export_text().splitlines():
        parts = [c.strip() for c in line.split("│")]
        if len(parts) == 5:
            cells[parts[1]] = (parts[2], parts[3])
    far = float(np.min(np.linalg.norm(run.payload - [-4.0, 8.0, 3.0], axis=1)) - 0.5)
    ground = float(run.payload[:, 2].min())  # ground at z = 0, payload radius 0
    assert float(cells["min clearance far [m] (payload)"][0]) == pytest.approx(far, abs=1e-4)
    assert float(cells["min clearance ground [m] (payload)"][0]) == pytest.approx(ground,
                                                                                 abs=1e-4)
    assert cells["min clearance moving 1 [m] (payload)"][0] == "-"
    executed = np.min(np.linalg.norm(m.sim.payload - [-4.0, 3.0, 3.0], axis=1)) - 0.3
    assert float(cells["min clearance moving 1 [m] (payload)"][1]) == pytest.approx(
        executed, abs=1e-4)
    for part in ("outer boom", "cable", "payload"):
        key = f"min_clearance_{part.replace(' ', '_')}_m"
        assert float(cells[f"min clearance {part} [m]"][1]) == pytest.approx(
            m.sim.metrics[key], abs=1e-4)
    assert "min cable clearance [m]" not in cells


@pytest.mark.parametrize("margin", [2.0, 3.0])
def test_a_sway_margin_that_leaves_no_sway_bound_is_refused(planned, margin: float):
    """The controller keeps the sway sway_margin inside the planning bound: a margin that
    uses the whole bound (2 deg here) or more is an error naming the numbers, not a bound of
    zero width (its rows divide by it) or an inverted one."""
    _, run = planned
    sc = copy.deepcopy(SCENARIO)
    sc["bounds"] = {"phi_max_deg": 2.0}
    prob = build_problem(scenario_from_data(sc, "<test>"))
    with pytest.raises(KbplanError, match="sway margin .* must stay above 0"):
        Controller(prob, run, MPCSettings(sway_margin_deg=margin, **ZOH))
    Controller(prob, run, MPCSettings(sway_margin_deg=1.9, **ZOH))  # 0.1 deg left: accepted


def test_cli_says_when_only_an_overrun_fails_the_closed_loop(tmp_path, monkeypatch):
    """One cycle made to take longer than the period (a real sleep) overruns it: kbplan mpc
    exits 3 and says so in a line, though every constraint may hold (the table's 'hard
    constraints met' was the only other word before)."""
    import time

    import yaml

    scen = tmp_path / "s.yaml"
    scen.write_text(yaml.safe_dump(SCENARIO))
    orig = Controller.cycle
    calls = []

    def cycle(self, *a, **kw):  # noqa: ANN001, ANN202
        calls.append(1)
        if len(calls) == 4:
            time.sleep(0.15)  # the period is 0.1 s
        return orig(self, *a, **kw)

    monkeypatch.setattr(Controller, "cycle", cycle)
    r = runner.invoke(app, ["mpc", str(scen), "--out", str(tmp_path / "m.h5"), "--no-plots",
                            "--quiet", "--fine-nodes", "0"])
    assert r.exit_code == 3, r.output
    import re

    # at least the slowed cycle (a loaded machine may add others)
    found = re.search(r"(\d+) of 15 cycle\(s\) overran the period of 0.1 s",
                      " ".join(r.output.split()))
    assert found and int(found.group(1)) >= 1, r.output


def test_controller_solves_on_one_thread_whatever_the_scenario_asks(planned):
    """The cycles run on one thread by default (a second thread costs more to wake between
    cycles than it saves, docs/speed.md): a scenario's solver.ddp.threads = 2 reaches the offline
    solve, not the controller's solvers; MPCSettings.threads sets theirs, within 1 .. 64."""
    _, run = planned
    sc = copy.deepcopy(SCENARIO)
    sc["solver"] = {"ddp": {"threads": 2}}
    prob = build_problem(scenario_from_data(sc, "<test>"))
    assert prob.scenario.solver.ddp.threads == 2
    ctl = Controller(prob, run, MPCSettings(**ZOH))
    assert {s.threads for s in ctl.solvers.values()} == {1}
    assert ctl.ddp.reg_max == prob.scenario.solver.ddp.reg_max  # the rest as the scenario's
    two = Controller(prob, run, MPCSettings(threads=2, **ZOH))
    assert {s.threads for s in two.solvers.values()} == {2}
    for bad in (0, 65, True):
        with pytest.raises(KbplanError, match="threads = .*: allowed 1 .. 64"):
            MPCSettings(threads=bad).validate(0.1)


def test_rti_iterates_on_when_one_iteration_leaves_the_bounds(planned):
    """rti with recovery (default): a cycle whose one-iteration plan leaves the planned
    bounds by more than recover_tol iterates on within its budget (status recover). Here the
    payload is twice as heavy as planned: the third cycle recovers; every cycle before it is
    the same as without recovery, and the recovered plan costs less than the one-iteration
    plan of the same cycle from the same state (each accepted step lowers the cost)."""
    problem, run = planned
    on = run_mpc(problem, run, MPCSettings(mass_scale=2.0, **ZOH))
    off = run_mpc(problem, run, MPCSettings(mass_scale=2.0, recover=False, **ZOH))
    assert all(c.iterations == 1 and c.status != "recover" for c in off.cycles)
    rec = [i for i, c in enumerate(on.cycles) if c.status == "recover"]
    assert rec and all(on.cycles[i].iterations > 1 for i in rec)
    first = rec[0]
    for a, b in zip(on.cycles[:first + 1], off.cycles[:first + 1], strict=True):
        assert np.array_equal(a.x_measured, b.x_measured)
    assert all(a.cost == b.cost for a, b in zip(on.cycles[:first], off.cycles[:first],
                                                 strict=True))
    assert on.cycles[first].cost < off.cycles[first].cost


def test_cable_length_estimate_plans_to_the_goal_for_the_measured_cable(planned):
    """--estimate-cable: the controller fits the cable length to the measured sway (2 % of
    the nominal per cycle at most) and plans to the rest state that puts the payload at the
    goal with that cable: with a cable 15 % longer than planned the estimate ends within 2 %
    of the truth and the payload nearer the goal than without it (without it the payload
    hangs the cable's difference too low)."""
    problem, run = planned
    kw = {"cable_scale": 1.15, **ZOH}
    on = run_mpc(problem, run, MPCSettings(estimate_cable=True, **kw))
    off = run_mpc(problem, run, MPCSettings(**kw))
    true = on.sim.metrics["cable_true_m"]
    assert abs(on.sim.metrics["cable_estimate_final_m"] - true) < 0.02 * true
    assert "cable_estimate_final_m" not in off.sim.metrics
    # the short test horizon ends short of the goal anyway (goal_tolerance 0.5 m), and the
    # estimate needs 8 of its 15 cycles to get there: it removes a third of the cable's
    # 0.3 m difference from the miss (0.105 m measured), asserted: a quarter
    gain = off.sim.metrics["terminal_error_m"] - on.sim.metrics["terminal_error_m"]
    assert gain > 0.25 * (true - true / 1.15)
    # a length with which no rest state reaches the goal is not taken (on a copy of the
    # crane, as run_mpc makes one: the fixture's stays as it is)
    own = problem.with_horizon(problem.N)
    own.model = copy.copy(own.model)
    own.model.p = own.model.p.copy()
    ctl = Controller(own, run, MPCSettings(**ZOH))
    w, xg = ctl.w.copy(), ctl.xg.copy()
    assert not ctl.set_cable(50.0)
    assert np.array_equal(ctl.w, w) and np.array_equal(ctl.xg, xg)
    length = 1.1 * problem.model.p[PARAM_INDEX["payload.cable_length"]]
    assert ctl.set_cable(length) and not np.array_equal(ctl.xg, xg)
    # the new goal state holds the payload at the goal with the new cable
    assert np.allclose(own.model.payload_position(ctl.xg[:10]), problem.scenario.task.goal.payload)


#: SCENARIO with a second sphere walking a two-waypoint path: the structure of the planner's
#: slot for a seen sphere, so the compiled code is test_seen_sphere_is_predicted's
WALKER = {"name": "walker", "center": [1.0, 6.0, 6.0], "radius": 0.3,
          "path": [{"t": 0.0, "at": [1.0, 6.0, 6.0]}, {"t": 1.5, "at": [2.5, 5.0, 6.3]}]}
PATHED = {**SCENARIO, "name": "mpc_path",
          "obstacles": {"spheres": [*SCENARIO["obstacles"]["spheres"], WALKER]}}


def test_scenario_path_obstacle_is_planned_at_the_plans_own_time(planned):
    """A scenario obstacle walking a ``path:``: measured at t = 0.5 s for a plan whose node 0
    is at 0.6 s (a 0.1 s delay), the planner's rows see it at stage time tau where the path
    has it at 0.6 + tau (not at 0.5 + tau, nor at tau)."""
    from kbplan.ocp.constraints.shapes import NP

    _, run = planned
    prob = build_problem(scenario_from_data(PATHED, "<test>"))
    ctl = Controller(prob, run, MPCSettings(**ZOH))
    i = [o.name for o in prob.obstacles].index("walker")
    shape, sl = prob.obstacles[i].shape, ctl.obs_slots[i]
    w = ctl.obstacle_w(0.5, 0.6)
    for tau in (0.0, 0.3, 0.9):
        seen = np.asarray(shape.where(NP, w[sl], np.asarray(tau))).ravel()
        true = np.asarray(shape.where(NP, prob.w[sl], np.asarray(0.6 + tau))).ravel()
        np.testing.assert_allclose(seen, true, rtol=0, atol=1e-12)
    # it moves 0.06 m per 0.1 s: the wrong time would be seen
    a, b = (np.asarray(shape.where(NP, prob.w[sl], np.asarray(t))).ravel() for t in (0.5, 0.6))
    assert np.linalg.norm(a - b) > 0.05


def test_clearance_margin_tightens_every_planned_obstacle_row(planned):
    """clearance_margin_m: every obstacle row the planner keeps (node and sub-samples) reads
    the clearance minus the margin (rows in m / clearance_scale); no other row moves."""
    problem, run = planned
    g = problem.symbolic["g"]
    rows = {}
    for margin in (0.0, 0.3):
        ctl = Controller(problem, run, MPCSettings(clearance_margin_m=margin, **ZOH))
        rows[margin] = np.asarray(g(problem.z0, np.zeros(4), ctl.w, 0.0)).ravel()
    diff = (rows[0.0] - rows[0.3]) * problem.scenario.barrier.clearance_scale
    moved = np.abs(diff) > 1e-12
    assert moved.sum() >= 2 * len(problem.obstacles)  # each obstacle, node and sub-sample
    np.testing.assert_allclose(diff[moved], 0.3, rtol=0, atol=1e-12)


def test_delay_prediction_is_the_plants_state_one_delay_ahead(planned):
    """With a 0.1 s delay every cycle plans from the state predicted one delay ahead: on the
    nominal crane without disturbances the plant's state at t + delay, to the difference of
    the prediction's 10 ms RK4 steps from the plant's 1 ms ones (1e-6 measured); a plant
    step short of it is 0.7 mm or more off (measured), far outside."""
    problem, run = planned
    s = MPCSettings(delay_s=0.1, **ZOH)
    m = run_mpc(problem, run, s)
    nP, nd = int(round(s.period / s.dt)), int(round(s.delay_s / s.dt))
    X = m.sim.x
    err, step = [], []
    for c, cy in enumerate(m.cycles[1:], start=1):
        i = c * nP + nd
        err.append(np.abs(cy.x_start - X[i]).max())
        step.append(np.abs(X[i] - X[i - 1]).max())
    assert max(err) < 1e-4, max(err)
    assert min(step) > 5e-4  # one plant step moves the state far more than that


def test_a_gust_acts_on_the_plant_for_its_own_duration(planned):
    """A 30 ms gust inside one control period (0.53 to 0.56 s): the plant feels it from its
    start, between two measurements. Until 0.53 s the closed loop is the one without it, bit
    for bit; the step after 0.53 s differs by the gust's impulse (velocity, not position,
    first), and from the next plant sample on the states differ."""
    problem, run = planned
    s = MPCSettings(**ZOH)
    calm = run_mpc(problem, run, s)
    gust = run_mpc(problem, run, MPCSettings(gusts=[Gust(0.53, 0.03, (3000.0, 0.0, 0.0))],
                                             **ZOH))
    i = int(round(0.53 / s.dt))
    np.testing.assert_array_equal(gust.sim.x[:i + 1], calm.sim.x[:i + 1])
    dv = np.abs(gust.sim.x[i + 1, 10:] - calm.sim.x[i + 1, 10:]).max()
    assert dv > 1e-4, dv  # 3 kN on the 1 t payload for 1 ms: of order 3e-3 m/s
    assert np.abs(gust.sim.x[i + 30] - calm.sim.x[i + 30]).max() > 1e-3


def test_the_closed_loop_stops_at_the_first_stroke_past_its_end_stop(planned):
    """The plant has no end stops: a closed loop stops at the first sample where a stroke
    leaves its range, as an executed plan does, and names it. A 200 kN downward pull on
    the 1 t payload from 0.3 s is more than the cylinders hold: with ``stop`` off the same
    loop runs on, bit for bit the same up to that sample, through strokes no crane has."""
    from kbplan.sim.execute import first_stroke_out

    problem, run = planned
    pull = [Gust(0.3, 1.0, (0.0, 0.0, -2e5))]
    stopped = run_mpc(problem, run, MPCSettings(gusts=pull, **ZOH))
    free = run_mpc(problem, run, MPCSettings(gusts=pull, stop=False, **ZOH))
    sim = stopped.sim
    j, name = first_stroke_out(problem, free.sim.x)  # where the free motion first leaves
    assert sim.stopped.startswith(f"stopped: stroke {name} left") and \
        sim.violations[0] == sim.stopped
    i = int(np.argmin(np.all(np.isfinite(sim.x), axis=1)))  # the first sample not simulated
    assert i == j + 1 and sim.metrics["stopped_at_s"] == pytest.approx(sim.t[j])
    assert f"at t = {sim.t[j]:.3f} s" in sim.stopped
    np.testing.assert_array_equal(sim.x[:i], free.sim.x[:i])
    assert np.isnan(sim.x[i:]).all() and np.isnan(sim.u[j:]).all()
    n_p = round(MPCSettings().period / MPCSettings().dt)  # plant steps per cycle
    assert len(stopped.cycles) == (j - 1) // n_p + 1  # none after the one it stopped in
    assert "diverged_at_s" not in sim.metrics and np.isnan(sim.metrics["terminal_error_m"])
    lo, hi = getattr(problem.scenario.bounds, name)
    k = {"d4": 3, "d6": 5, "d8": 7}[name]
    assert not free.sim.stopped and (np.nanmin(free.sim.x[:, k]) < lo - 0.5
                                     or np.nanmax(free.sim.x[:, k]) > hi + 0.5)


@pytest.fixture(scope="module")
def goal_planned():
    """The test task over 3 s with the goal as a constraint (task.goal_constraint)."""
    sc = {**SCENARIO, "task": {**SCENARIO["task"], "goal_constraint": True,
                               "goal_tolerance": 0.02, "horizon": 3.0}}
    problem = build_problem(scenario_from_data(sc, "<test>"))
    run = ddp.solve(problem)
    run.name = "ddp"
    assert run.status == "converged" and run.feasible, run.violations
    return problem, run


def test_goal_multipliers_are_the_augmented_lagrangians_estimate(goal_planned, tmp_path):
    """ddp.goal_multipliers: lam + rho c(x_N), c the goal rows; at the start state (at rest,
    no sway) c is the payload's offset from the goal, known from the task's numbers. A DDP
    plan carries its own (one per row), and they survive the result file."""
    from kbplan.io.result import make_result, read_result, write_result
    from kbplan.ocp.layout import GOAL_ROWS

    problem, run = goal_planned
    w = problem.w.copy()
    lam = np.random.default_rng(3).normal(size=GOAL_ROWS)
    problem.set_goal_multipliers(w, lam, 7.0)
    est, rho = ddp.goal_multipliers(problem, problem.z0[None, :], w)
    c = np.zeros(GOAL_ROWS)
    c[:3] = np.subtract(SCENARIO["task"]["start"]["payload"], SCENARIO["task"]["goal"]["payload"])
    np.testing.assert_allclose(est, lam + 7.0 * c, atol=1e-6)
    assert rho == 7.0
    assert run.goal_lam.shape == (GOAL_ROWS,) and np.all(np.isfinite(run.goal_lam))
    assert run.goal_rho >= problem.scenario.solver.ddp.goal_rho
    path = write_result(make_result(problem, [run]), tmp_path / "r.h5")
    back = read_result(path).runs[0]
    np.testing.assert_array_equal(back.goal_lam, run.goal_lam)
    assert back.goal_rho == run.goal_rho
    plain = read_result(write_result(make_result(problem, [ddp.solve(build_problem(
        scenario_from_data(SCENARIO, "<test>")))]), tmp_path / "p.h5")).runs[0]
    assert plain.goal_lam is None  # no goal rows, no multipliers


def test_mpc_holds_the_goal_as_the_plan_does(goal_planned):
    """With the goal as a constraint the controller's goal rows carry the plan's multipliers
    and penalty (goal: plan): its closed loops end on the goal, at nominal and x1.1 payload
    mass (measured 0.1 mm off), where the terminal cost alone (goal: soft) ends 6 cm off. Its
    fallback to rest prices its own goal, not the plan's."""
    problem, run = goal_planned
    held = Controller(problem, run, MPCSettings(**ZOH))
    lam, rho = problem.goal_multipliers(held.w)
    np.testing.assert_array_equal(lam, run.goal_lam)
    assert rho == run.goal_rho
    soft = Controller(problem, run, MPCSettings(goal="soft", **ZOH))
    np.testing.assert_array_equal(soft.w, controller_w(problem, MPCSettings()))
    rest = held.hold_w(problem.x0, held.w)
    np.testing.assert_array_equal(problem.goal_multipliers(rest)[0],
                                  problem.goal_multipliers(soft.w)[0])
    for mass in (1.0, 1.1):
        on = run_mpc(problem, run, MPCSettings(mass_scale=mass, **ZOH))
        off = run_mpc(problem, run, MPCSettings(goal="soft", mass_scale=mass, **ZOH))
        assert on.sim.feasible, on.sim.violations
        assert on.sim.metrics["terminal_error_m"] < 0.005
        assert off.sim.metrics["terminal_error_m"] > 0.02
    with pytest.raises(KbplanError, match="goal 'hard': allowed plan, soft"):
        MPCSettings(goal="hard").validate(problem.dt)
    from kbplan.cli.execute import _goal_words

    assert _goal_words(problem, "plan", run) == (f"held as the plan holds it (its "
                                                 f"multipliers, penalty {run.goal_rho:.3g})")
    plain = copy.copy(run)
    plain.goal_lam = None  # a plan without them (Ipopt's) is held by the soft goal either way
    assert _goal_words(problem, "soft", run) == _goal_words(problem, "plan", plain) == (
        "the terminal cost alone (soft)")
    np.testing.assert_array_equal(Controller(problem, plain, MPCSettings(**ZOH)).w, soft.w)
