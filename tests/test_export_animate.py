"""kbplan export (round trip at the plan's own samples, consistency between them) and
kbplan animate (a GIF with the expected number of frames)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import EVERY_SHAPE
from PIL import Image
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.crane import symbolic as sym
from kbplan.io.animate import frame_times
from kbplan.io.export import read_table
from kbplan.io.result import read_result

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_ipopt_comparison.yaml"
runner = CliRunner()


@pytest.fixture(scope="module")
def result_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ex") / "r.h5"
    res = runner.invoke(app, ["solve", str(SCENARIO), "--no-plots", "--quiet", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def _col(table, name: str) -> np.ndarray:
    return table.data[:, table.names.index(name)]


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_export_round_trip_at_the_plans_samples(result_file: Path, tmp_path: Path,
                                                fmt: str) -> None:
    run = read_result(result_file).runs[0]
    dt = float(run.t[1] - run.t[0])
    out = tmp_path / f"e.{fmt}"
    res = runner.invoke(app, ["export", str(result_file), "--rate", str(1 / dt), "--format", fmt,
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    tab = read_table(out)
    assert len(tab.data) == len(run.t)
    assert np.allclose(_col(tab, "t"), run.t, atol=1e-12)
    for j, n in enumerate(sym.Q_NAMES):
        assert tab.units[tab.names.index(n)] == sym.Q_UNITS[j]
        assert np.allclose(_col(tab, n), run.x[:, j], atol=1e-9, rtol=0), n
        assert np.allclose(_col(tab, f"{n}_dot"), run.x[:, 10 + j], atol=1e-9, rtol=0), n
        acc = np.diff(run.x[:, 10 + j]) / dt  # the step's mean acceleration, held (zoh)
        assert np.allclose(_col(tab, f"{n}_ddot")[:-1], acc, atol=1e-7, rtol=1e-9), n
    for j, n in enumerate(sym.U_NAMES):
        assert tab.units[tab.names.index(n)] == sym.U_UNITS[j]
        assert np.allclose(_col(tab, n)[:-1], run.u[:, j], atol=1e-6, rtol=0), n
    pay = np.column_stack([_col(tab, f"payload_{c}") for c in "xyz"])
    assert np.allclose(pay, run.payload, atol=1e-9)
    assert tab.meta["hold"] == "zoh"


def test_export_between_samples_is_consistent(result_file: Path, tmp_path: Path) -> None:
    """At 1 kHz: the controls are held (piecewise constant per step) and the velocities
    integrate to the positions (an Euler plan: the velocity held from each sample, so the left
    sum is the integral)."""
    run = read_result(result_file).runs[0]
    out = tmp_path / "e.csv"
    res = runner.invoke(app, ["export", str(result_file), "--rate", "1000", "--out", str(out)])
    assert res.exit_code == 0, res.output
    tab = read_table(out)
    t = _col(tab, "t")
    assert np.allclose(np.diff(t), 1e-3)
    dt = float(run.t[1] - run.t[0])
    k = np.minimum((t / dt + 1e-9).astype(int), len(run.u) - 1)
    assert np.allclose(_col(tab, "inner_cylinder_force"), run.u[k, 2])
    for n in ("theta1", "d6"):
        q, v = _col(tab, n), _col(tab, f"{n}_dot")
        integ = q[0] + np.concatenate([[0], np.cumsum(v[:-1] * 1e-3)])
        assert np.max(np.abs(integ - q)) < 1e-6, n


def test_export_of_an_euler_plan_keeps_the_plans_direction(result_file: Path) -> None:
    """Where the plan's q is monotone over a step, the exported q' has its sign at every
    sample inside the step and q stays between the step's end values (the Hermite curve
    through Euler samples ran the slew backwards in the first step)."""
    from kbplan.io.export import export_table

    res = read_result(result_file)
    run = res.runs[0]
    tab = export_table(res, run, 1000.0)
    t = _col(tab, "t")
    dt = float(run.t[1] - run.t[0])
    k = np.minimum((t / dt + 1e-9).astype(int), len(run.t) - 2)
    inner = np.abs(t / dt - np.round(t / dt)) > 1e-6  # samples strictly inside a step
    checked = 0
    for j, n in enumerate(sym.Q_NAMES):
        q, qd = _col(tab, n), _col(tab, f"{n}_dot")
        step = run.x[k + 1, j] - run.x[k, j]
        moving = inner & (np.abs(step) > 1e-9)
        assert np.all(np.sign(qd[moving]) == np.sign(step[moving])), n
        lo = np.minimum(run.x[k, j], run.x[k + 1, j]) - 1e-12
        hi = np.maximum(run.x[k, j], run.x[k + 1, j]) + 1e-12
        assert np.all((q >= lo) & (q <= hi)), n
        checked += int(moving.sum())
    assert checked > 1000
    first = inner & (k == 0)  # the slew starts forwards, as the plan does
    assert np.all(_col(tab, "theta1_dot")[first] * (run.x[1, 0] - run.x[0, 0]) >= 0)


def test_foh_export_accelerations_are_the_derivative_of_the_velocities() -> None:
    """With first-order hold, q'' is the derivative of the exported q': integrated at 10 kHz
    it gives back q' (linearly interpolated mean accelerations missed the change of q' over a
    step by up to 0.13 m/s on the executable plan), its mean over each step is the step's
    mean acceleration, and the controls are linear between the samples. A synthetic plan
    (smooth, not a cubic, so the curve is not exact between the samples)."""
    from types import SimpleNamespace

    from kbplan.io.export import resample

    dt, N = 0.1, 20
    t = np.arange(N + 1) * dt
    X = np.zeros((N + 1, 20))
    for j in range(10):
        X[:, j] = np.sin((j + 1) * 0.7 * t) + 0.1 * j
        X[:, 10 + j] = (j + 1) * 0.7 * np.cos((j + 1) * 0.7 * t)
    U = np.column_stack([np.exp(-t), t**2, np.cos(t), 1 + t])  # (N+1, 4): the node forces
    run = SimpleNamespace(t=t, x=X, u=U, hold="foh")
    ts, r = resample(run, 10_000.0)
    h = ts[1] - ts[0]
    qd, qdd = r["qd"], r["qdd"]
    integ = qd[0] + np.concatenate([np.zeros((1, 10)),
                                    np.cumsum((qdd[1:] + qdd[:-1]) / 2 * h, axis=0)])
    at_nodes = np.round(np.arange(N + 1) * dt / h).astype(int)
    # q'' jumps at the nodes (the curve is C1), so the trapezoid sum is compared at them
    assert np.max(np.abs(integ[at_nodes] - X[:, 10:])) < 1e-3
    for k in range(N):
        inside = (ts >= t[k] - 1e-12) & (ts <= t[k + 1] + 1e-12)
        mean = np.trapezoid(qdd[inside], ts[inside], axis=0) / dt
        np.testing.assert_allclose(mean, (X[k + 1, 10:] - X[k, 10:]) / dt, atol=2e-2)
    np.testing.assert_allclose(r["u"][at_nodes], U, atol=1e-12)
    mid = at_nodes[:-1] + 500
    np.testing.assert_allclose(r["u"][mid], (U[:-1] + U[1:]) / 2, atol=1e-12)
    # the positions are the cubic Hermite curve of (q, q') at the nodes: at mid-step
    # (q0 + q1) / 2 + dt (v0 - v1) / 8, and the exported q' integrates to them
    q = r["q"]
    want = (X[:-1, :10] + X[1:, :10]) / 2 + dt * (X[:-1, 10:] - X[1:, 10:]) / 8
    np.testing.assert_allclose(q[mid], want, atol=1e-9)
    integ_q = q[0] + np.concatenate([np.zeros((1, 10)),
                                     np.cumsum((qd[1:] + qd[:-1]) / 2 * h, axis=0)])
    assert np.max(np.abs(integ_q - q)) < 1e-6


def test_export_usage_errors(result_file: Path, tmp_path: Path) -> None:
    for args in (["--rate", "0"], ["--rate", "10", "--format", "xml"],
                 ["--rate", "10", "--run", "nope"]):
        res = runner.invoke(app, ["export", str(result_file), *args, "--out",
                                  str(tmp_path / "x.csv")])
        assert res.exit_code == 2, (args, res.output)


def test_animate_writes_a_gif_with_the_expected_frames(result_file: Path, tmp_path: Path) -> None:
    run = read_result(result_file).runs[0]
    fps = 1.0  # 6 frames (each frame is rendered: 4 fps took 33 s on a loaded machine)
    out = tmp_path / "a.gif"
    res = runner.invoke(app, ["animate", str(result_file), "--fps", str(fps), "--out", str(out)])
    assert res.exit_code == 0, res.output
    expected = len(frame_times(run.t, fps))
    assert expected == int(round((run.t[-1] - run.t[0]) * fps)) + 1
    with Image.open(out) as im:
        assert im.n_frames == expected
    again = runner.invoke(app, ["animate", str(result_file), "--fps", str(fps), "--out",
                                str(out)])
    assert again.exit_code == 0 and (tmp_path / "a_2.gif").is_file()  # never overwritten


def test_animate_rejects_other_formats(result_file: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["animate", str(result_file), "--out", str(tmp_path / "a.avi")])
    assert res.exit_code == 2, res.output


def test_animate_draws_every_obstacle_shape_and_moves_the_moving_ones(
        result_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Sphere, box, cylinder, half-space and the ground are drawn; a moving sphere is redrawn
    where it is at every frame's time; the GIF is 1200 x 600."""
    import copy

    import yaml

    import kbplan.io.animate as anim

    res = read_result(result_file)
    data = yaml.safe_load(res.scenario_yaml)
    data["obstacles"] = {"ground": {"z": 0.0}, **copy.deepcopy(EVERY_SHAPE)}
    res2 = copy.copy(res)
    res2.scenario_yaml = yaml.safe_dump(data, sort_keys=False)
    res2.obstacles = dict(res.obstacles, avoid=np.ones(5, dtype=bool))
    calls: list[tuple[str, float, np.ndarray]] = []
    real = anim._draw_obstacle

    def spy(ax, top, shape, avoided, j, t, extent):  # noqa: ANN001, ANN202
        calls.append((type(shape).__name__, t, shape.motion.anchor_np(shape.anchor, t)))
        return real(ax, top, shape, avoided, j, t, extent)

    monkeypatch.setattr(anim, "_draw_obstacle", spy)
    run = res2.runs[0]
    out, n = anim.animate(res2, run, tmp_path / "all.gif", fps=2.0)
    kinds = {k for k, _t, _c in calls}
    assert kinds == {"Sphere", "Box", "VerticalCylinder", "HalfSpace"}
    assert sum(k == "HalfSpace" for k, t, _c in calls if t == 0.0) == 2  # slope and ground
    ts = frame_times(np.asarray(run.t), 2.0)
    moved = [(t, c) for k, t, c in calls if k == "Sphere"]
    assert {round(t, 9) for t, _c in moved} == {round(float(t), 9) for t in ts}
    for t, c in moved:
        np.testing.assert_allclose(c, [2.0, 9.0 - 0.5 * t, 5.0], atol=1e-12)
    with Image.open(out) as im:
        assert im.size == (1200, 600) and im.n_frames == n == len(ts)


def test_animate_top_view_draws_the_obstacles_at_x_y(result_file: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The top view (the second axes) shows each sphere's outline about its (x, y) with its
    radius, and the payload path in (x, y)."""
    from matplotlib.figure import Figure

    from kbplan.io import animate as anim

    made: list[Figure] = []

    class Kept(Figure):  # the figure as drawn: animate clears it when done
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            made.append(self)

        def clear(self, keep_observers: bool = False) -> None:
            if self not in made:  # (Figure.__init__ clears too)
                super().clear(keep_observers)

    monkeypatch.setattr(anim, "Figure", Kept)
    res = read_result(result_file)
    run = res.runs[0]
    anim.animate(res, run, tmp_path / "a.gif", fps=1.0)
    top = made[-1].axes[1]
    centers = np.asarray(res.obstacles["center"], float).reshape(-1, 3)
    radii = np.asarray(res.obstacles["radius"], float).reshape(-1)
    balls = np.isfinite(radii)  # the spheres (a half-space has no radius)
    assert balls.any() and not np.allclose(centers[balls, 1], centers[balls, 2])  # y != z
    # each sphere is drawn in the top view as mesh lines of its surface seen from above: lines
    # wholly inside its circle about (x, y) that reach out to its radius
    lines = [ln.get_xydata() for ln in top.lines if len(ln.get_xydata())]
    for c, r in zip(centers[balls], radii[balls], strict=True):
        inside = [xy for xy in lines
                  if np.all(np.linalg.norm(xy - c[:2], axis=1) <= r * (1 + 1e-9))]
        assert inside, f"no outline of the sphere at {c} in the top view"
        reach = max(np.linalg.norm(xy - c[:2], axis=1).max() for xy in inside)
        assert reach == pytest.approx(r, rel=0.05)
    path = [ln for ln in top.lines if ln.get_label() == "payload path"][0]
    np.testing.assert_allclose(path.get_xydata(), np.asarray(run.payload)[:, :2])


def test_frame_times_are_evenly_spaced_and_end_at_the_plans_end() -> None:
    """fps frames per second from the first sample, and the last sample as a final frame when
    the spacing does not reach it exactly."""
    np.testing.assert_allclose(frame_times(np.array([0.0, 2.1]), 4.0),
                               [*np.arange(9) * 0.25, 2.1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame_times(np.array([1.0, 3.0]), 2.0), 1.0 + np.arange(5) * 0.5,
                               rtol=0, atol=1e-12)
    assert len(frame_times(np.array([0.0, 0.05]), 4.0)) == 2  # shorter than one frame
