"""kbplan.io.plots: the figure files, their names and formats, and what the figures show."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from kbplan import load_scenario, plan
from kbplan.io.plots import FIGURE_NAMES, make_figures, plot_result, side_direction
from kbplan.io.result import Result

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper_static_obstacles.yaml"
FAST = ["solver.ddp.max_iter=3"]
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


@pytest.fixture(scope="module")
def result() -> Result:
    return plan(load_scenario(SCENARIO, overrides=FAST))


@pytest.fixture(scope="module")
def no_obstacles() -> Result:
    return plan(load_scenario(SCENARIO, overrides=[*FAST, "obstacles.spheres=[]",
                                                   "obstacles.ground=null"]))


def _has_magic(path: Path, fmt: str) -> bool:
    head = path.read_bytes()[:512]
    if fmt == "svg":
        return b"<svg" in head or (head.lstrip().startswith(b"<?xml") and b"svg" in head)
    return head.startswith(MAGIC[fmt])


# png in the fast suite; pdf and svg (the same figures, another matplotlib backend) in
# make test-all
@pytest.mark.parametrize("fmt", ["png", pytest.param("pdf", marks=pytest.mark.slow),
                                 pytest.param("svg", marks=pytest.mark.slow)])
def test_files_written(result, tmp_path, fmt):
    paths = plot_result(result, tmp_path / "figs", fmt=fmt)
    assert {p.name for p in paths} == {f"{n}.{fmt}" for n in FIGURE_NAMES}
    for p in paths:
        assert p.parent == tmp_path / "figs"
        assert p.is_file() and p.stat().st_size > 0, p
        assert _has_magic(p, fmt), p


def test_unknown_format(result, tmp_path):
    with pytest.raises(ValueError, match="jpeg"):
        plot_result(result, tmp_path, fmt="jpeg")
    assert not any(tmp_path.iterdir())


def test_no_obstacles_no_clearance(no_obstacles, tmp_path):
    assert len(no_obstacles.obstacles["radius"]) == 0
    paths = plot_result(no_obstacles, tmp_path, fmt="png")
    assert {p.name for p in paths} == {f"{n}.png" for n in FIGURE_NAMES if n != "clearance"}
    assert "clearance" not in make_figures(no_obstacles)


def test_path3d_axes(result):
    fig = make_figures(result)["path3d"]
    ax, top, side = fig.axes
    assert ax.name == "3d"
    assert (top.get_title(), top.get_xlabel(), top.get_ylabel()) == ("top view", "x [m]", "y [m]")
    # the side view looks across the motion: its axis runs from the start to the goal (here
    # -x: the paper slews from 60 to 120 deg)
    e = side_direction(result)
    assert np.allclose(e, [-1.0, 0.0], atol=1e-6)
    assert (side.get_title(), side.get_ylabel()) == ("side view", "z [m]")
    assert side.get_xlabel().startswith("along start → goal")
    # the payload path in the views: (x, y) from above, (along e, z) from the side
    run0 = result.runs[0]
    def drawn(vax, want):
        return any(ln.get_xydata().shape == want.shape and np.allclose(ln.get_xydata(), want)
                   for ln in vax.get_lines())

    p = run0.payload
    assert drawn(top, p[:, [0, 1]])
    assert drawn(side, np.column_stack([p[:, 0] * e[0] + p[:, 1] * e[1], p[:, 2]]))
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    assert result.scenario_name in ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    run = result.runs[0]
    assert any(run.name in s for s in labels)
    assert {"start", "goal", *result.obstacle_names} <= set(labels)
    # crane snapshots from the start to the end of the horizon (which ones: test below)
    cranes = [s for s in labels if s.startswith("crane")]
    assert cranes[0] == "crane at t = 0.0 s" and cranes[-1] == f"crane at t = {run.t[-1]:.1f} s"
    # the payload path is drawn with the run's data
    xs, ys, zs = ax.get_lines()[0].get_data_3d()
    np.testing.assert_allclose(np.c_[xs, ys, zs], run.payload)
    # the box aspect follows the data ranges (equal scale on the three axes)
    ranges = np.array([np.ptp(ax.get_xlim3d()), np.ptp(ax.get_ylim3d()),
                       np.ptp(ax.get_zlim3d())])
    aspect = np.asarray(ax.get_box_aspect())
    np.testing.assert_allclose(aspect / aspect.max(), ranges / ranges.max(), rtol=1e-6)


def test_not_avoided_obstacles_in_legend(result):
    res = copy.copy(result)
    res.obstacles = dict(result.obstacles, avoid=np.array(False))
    ax = make_figures(res)["path3d"].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {f"{n} (not avoided)" for n in result.obstacle_names} <= set(labels)


def test_sway_limits(result):
    fig = make_figures(result)["sway"]
    axes = fig.axes
    assert len(axes) == 2
    phi_max_deg = math.degrees(float(result.limits["phi_max_rad"]))
    assert phi_max_deg == pytest.approx(10.0)
    for j, ax in enumerate(axes):
        assert ax.get_ylabel() == f"φ{j + 1} [deg]"
        limits = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        values = sorted(float(ln.get_ydata()[0]) for ln in limits)
        assert values == pytest.approx([-phi_max_deg, phi_max_deg])
        assert all(np.ptp(ln.get_ydata()) == 0 for ln in limits)  # horizontal
        # the run's curve is the sway angle in degrees
        data = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
        np.testing.assert_allclose(data[0].get_ydata(), np.degrees(result.runs[0].x[:, 8 + j]))
    assert result.scenario_name in fig.get_suptitle()


def test_cost_with_reference(result, no_obstacles):
    fig = make_figures(result, reference=no_obstacles)["cost"]
    (ax,) = fig.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    for res in (result, no_obstacles):
        assert f"{res.scenario_name}: {res.runs[0].name}" in labels
    c = result.runs[0].history["cost"]
    assert ax.get_yscale() == ("log" if np.all(c > 0) else "linear")
    solid = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    np.testing.assert_allclose(solid[0].get_ydata(), c)


def test_controls_and_violation(result):
    figs = make_figures(result)
    ctrl = figs["controls"]
    axes = ctrl.axes
    assert len(axes) == 4
    assert axes[0].get_ylabel() in ("slew torque [kN m]", "slew torque [MN m]")
    assert all(ax.get_ylabel()[-4:] in ("[kN]", "[MN]") for ax in axes[1:])
    # each control is drawn as stairs over the N intervals of t, in the axis' unit
    run = result.runs[0]
    for j, ax in enumerate(axes):
        scale = 1e-6 if "[M" in ax.get_ylabel() else 1e-3
        (st,) = [p for p in ax.patches if p.get_label() == run.name]
        values, edges, _ = st.get_data()
        np.testing.assert_allclose(values, scale * run.u[:, j])
        np.testing.assert_allclose(edges, run.t)
    viol = figs["violation"].axes[0]
    assert viol.get_yscale() == "log"
    y = viol.get_lines()[0].get_ydata()
    assert y.min() >= 1e-16
    np.testing.assert_allclose(y, np.maximum(run.constraint_violation, 1e-16))


def test_clearance_d_safe(result):
    """One panel per run: per part, the verified clearance from the closest obstacle it is kept
    clear of (solid) and, dashed and labelled "(reported)", from the closest one it is only
    reported against (the paper keeps only the payload clear of its spheres)."""
    from kbplan.io.result import kept_pairs

    fig = make_figures(result)["clearance"]
    assert len(fig.axes) == len(result.runs)
    d_safe = float(result.limits["d_safe"])
    cp = result.runs[0].clearance_parts
    ax = fig.axes[0]
    limit = [ln for ln in ax.get_lines() if ln.get_label().startswith("d_safe")]
    assert [float(ln.get_ydata()[0]) for ln in limit] == pytest.approx([d_safe])
    curves = {ln.get_label().split(":")[0]: ln for ln in ax.get_lines()
              if len(ln.get_ydata()) == len(cp.t)}
    kept = kept_pairs(result)
    assert kept and "outer_boom (reported)" in curves
    drawn = 0
    for j, part in enumerate(cp.parts):
        for reported in (False, True):
            sel = np.array([(part in kept[o]) != reported for o in cp.obstacles])
            key = f"{part}{' (reported)' if reported else ''}"
            w = cp.values[:, j, sel]
            if not sel.any() or not np.isfinite(w).any():
                assert key not in curves
                continue
            ln = curves[key]
            np.testing.assert_allclose(ln.get_ydata(), np.nanmin(w, axis=1))
            assert ln.get_linestyle() == ("--" if reported else "-")
            drawn += 1
    assert drawn == len(curves)


# -- figures a person reads: units, distinct runs, barrier stages, strokes -------------------
@pytest.fixture(scope="module")
def two_runs(result) -> Result:
    """The same run twice under two names: identical curves, which must stay distinguishable."""
    res = copy.copy(result)
    twin = copy.copy(result.runs[0])
    twin.name = "twin"
    res.runs = [result.runs[0], twin]
    return res


def test_controls_in_kn_or_mn_without_an_axis_multiplier(result):
    fig = make_figures(result)["controls"]
    fig.canvas.draw()  # offset texts are set when the ticks are drawn
    run = result.runs[0]
    for j, ax in enumerate(fig.axes):
        label = ax.get_ylabel()
        base = "N m" if j == 0 else "N"
        unit = label[label.rindex("[") + 1: -1]
        scale = {f"k{base}": 1e-3, f"M{base}": 1e-6, base: 1.0}[unit]
        # the unit follows the largest magnitude drawn (data and any drawn bound)
        bounds = [float(ln.get_ydata()[0]) / scale for ln in ax.get_lines()
                  if ln.get_gid() == "bound"]
        peak = max(np.abs(run.u[:, j]).max(), *np.abs(bounds), 0.0)
        want = 1e-6 if peak >= 1e6 else 1e-3 if peak >= 1e3 else 1.0
        assert scale == want, (label, peak)
        assert ax.yaxis.get_offset_text().get_text() == ""  # no "1e5" above the axis
        (st,) = [p for p in ax.patches if p.get_label() == run.name]
        np.testing.assert_allclose(st.get_data()[0], scale * run.u[:, j])
    # the paper's holding forces are near 1e6 N: megannewtons on the cylinder axes
    assert fig.axes[3].get_ylabel() == "outer cylinder force [MN]"


def test_compared_runs_get_distinct_styles(two_runs):
    figs = make_figures(two_runs)

    def styles(lines):
        return [(ln.get_color(), str(ln.get_linestyle()), ln.get_marker()) for ln in lines]

    path3d = next(a for a in figs["path3d"].axes if a.name == "3d")
    for name, axes in (("sway", figs["sway"].axes), ("violation", figs["violation"].axes),
                       ("strokes", figs["strokes"].axes), ("path3d", [path3d])):
        for ax in axes:
            runs = [ln for ln in ax.get_lines() if ln.get_label().rsplit(" ", 1)[-1]
                    in ("ddp", "twin")]
            assert len(runs) == 2, name
            s0, s1 = styles(runs)
            # colour, line style and marker all differ; the curves themselves are identical
            assert all(a != b for a, b in zip(s0, s1, strict=True)), (name, s0, s1)
            np.testing.assert_array_equal(runs[0].get_ydata(), runs[1].get_ydata())
            # markers on different samples, so neither hides the other's
            me0, me1 = (ln.get_markevery() for ln in runs)
            assert me0 != me1
    ctrl = figs["controls"].axes[0]
    stairs = [p for p in ctrl.patches if p.get_label() in ("ddp", "twin")]
    assert len({str(p.get_linestyle()) for p in stairs}) == 2
    marks = [ln for ln in ctrl.get_lines() if ln.get_gid() == "markers"]
    assert len({ln.get_marker() for ln in marks}) == 2
    legend = [(h.get_linestyle(), h.get_marker())
              for h in ctrl.get_legend().legend_handles]
    assert len(set(legend)) == 2
    # the cost keeps "dashed = without barrier": runs differ by colour and marker there
    cost = [ln for ln in figs["cost"].axes[0].get_lines() if ln.get_label() in ("ddp", "twin")]
    assert {ln.get_linestyle() for ln in cost} == {"-"}
    assert len({(ln.get_color(), ln.get_marker()) for ln in cost}) == 2


def test_cost_marks_the_barrier_stages_where_omega_changes():
    res = plan(load_scenario(SCENARIO))  # the shipped shrinking barrier: several stages
    om = np.asarray(res.runs[0].history["omega"])
    changes = [k for k in range(1, len(om)) if om[k] != om[k - 1]]
    assert len(changes) >= 2  # the shrinking schedule changes omega during the solve
    ax = make_figures(res)["cost"].axes[0]
    marks = [ln for ln in ax.get_lines() if ln.get_gid() == "stage"]
    xs = sorted(float(ln.get_xdata()[0]) for ln in marks)
    assert xs == pytest.approx([k - 0.5 for k in changes])
    texts = {t.get_text() for t in ax.texts}
    assert {f"ω = {om[k]:.3g}" for k in changes} <= texts
    assert "barrier stage change (new ω)" in [t.get_text() for t in ax.get_legend().get_texts()]
    # a fixed barrier has one stage: no marks
    fixed = plan(load_scenario(SCENARIO, overrides=["barrier.schedule=fixed"]))
    assert len(set(fixed.runs[0].history["omega"])) == 1
    ax = make_figures(fixed)["cost"].axes[0]
    assert not [ln for ln in ax.get_lines() if ln.get_gid() == "stage"]


def test_strokes_figure_against_the_scenarios_bounds(result):
    sc = load_scenario(SCENARIO, overrides=FAST)
    np.testing.assert_array_equal(result.limits["strokes"],
                                  [sc.bounds.d4, sc.bounds.d6, sc.bounds.d8])
    fig = make_figures(result)["strokes"]
    assert len(fig.axes) == 3
    run = result.runs[0]
    for ax, qi, name, (lo, hi) in zip(fig.axes, (3, 5, 7), ("d4", "d6", "d8"),
                                      (sc.bounds.d4, sc.bounds.d6, sc.bounds.d8), strict=True):
        assert ax.get_ylabel() == f"{name} [m]"
        (lmin,) = [ln for ln in ax.get_lines() if ln.get_gid() == "bound_min"]
        (lmax,) = [ln for ln in ax.get_lines() if ln.get_gid() == "bound_max"]
        assert np.all(np.asarray(lmin.get_ydata()) == lo)
        assert np.all(np.asarray(lmax.get_ydata()) == hi)
        (curve,) = [ln for ln in ax.get_lines() if ln.get_label() == run.name]
        np.testing.assert_allclose(curve.get_ydata(), run.x[:, qi])
        margin = min(run.x[:, qi].min() - lo, hi - run.x[:, qi].max())
        assert f"least margin to a bound: {margin:.3g} m" in ax.get_title()


def test_strokes_bounds_in_the_result_file(result, tmp_path):
    from kbplan.io.result import read_result, write_result

    path = tmp_path / "r.h5"
    write_result(result, path)
    back = read_result(path)
    np.testing.assert_array_equal(back.limits["strokes"], result.limits["strokes"])
    import h5py

    with h5py.File(path) as f:
        ds = f["limits/strokes"]
        names = [s.decode() if isinstance(s, bytes) else s for s in ds.attrs["names"]]
        rows = [s.decode() if isinstance(s, bytes) else s for s in ds.attrs["row_names"]]
        assert (names, rows, ds.attrs["units"]) == (["min", "max"], ["d4", "d6", "d8"], "m")


def _snapshots(fig, run):
    """(node, legend colour) of every crane drawn in the 3D figure, from its legend."""
    (ax,) = [a for a in fig.axes if a.name == "3d"]
    out = []
    for h in ax.get_legend().legend_handles:
        lab = h.get_label()
        if lab.startswith("crane"):
            t = float(lab.rsplit("t = ", 1)[1].split(" s")[0])
            out.append((int(np.argmin(np.abs(run.t - t))), h.get_color()))
    return ax, out


def test_path3d_draws_distinct_poses_coloured_by_time(result):
    from matplotlib.colors import to_rgba

    from kbplan.io.plots import MIN_POSE_DISTANCE

    run = result.runs[0]
    ax, snaps = _snapshots(make_figures(result)["path3d"], run)
    idx = [k for k, _ in snaps]
    assert len(idx) >= 3 and idx == sorted(set(idx)) and idx[0] == 0
    cp = np.asarray(run.crane_points)
    for a in idx:  # every pair of drawn poses differs by at least MIN_POSE_DISTANCE
        for b in idx:
            if a < b:
                assert np.abs(cp[a] - cp[b]).max() >= MIN_POSE_DISTANCE
    # one colour per instant, none grey, and the crane is drawn in it at that pose
    cols = [to_rgba(c) for _, c in snaps]
    assert len(set(cols)) == len(cols)
    assert all(np.ptp(c[:3]) > 0.1 for c in cols)
    for k, c in zip(idx, cols, strict=True):
        boom = [ln for ln in ax.get_lines() if to_rgba(ln.get_color())[:3] == c[:3]
                and len(ln.get_data_3d()[0]) == 4]
        assert boom, k
        xs, ys, zs = boom[0].get_data_3d()
        np.testing.assert_allclose(np.c_[xs, ys, zs][-1], cp[k][4])  # ends at the boom tip
    # the time beside each drawn crane
    texts = [t.get_text().strip() for t in ax.texts if t.get_gid() == "snapshot_time"]
    assert texts == [f"{run.t[k]:.1f} s" for k in idx]


def test_path3d_a_crane_at_rest_is_drawn_once(result):
    res = copy.copy(result)
    run = copy.copy(result.runs[0])
    run.crane_points = np.repeat(np.asarray(run.crane_points)[:1], len(run.t), axis=0)
    res.runs = [run]
    _, snaps = _snapshots(make_figures(res)["path3d"], run)
    assert [k for k, _ in snaps] == [0]


def test_figures_render_without_warnings(result, tmp_path, caplog):
    """A user running ``make demo`` sees no matplotlib warnings: the side views fix both
    limits with equal scales, which logged "Ignoring fixed x limits to fulfill fixed data
    aspect ..." with adjustable="datalim"."""
    import logging
    import warnings

    with warnings.catch_warnings(), caplog.at_level(logging.WARNING):
        warnings.simplefilter("error")
        paths = plot_result(result, tmp_path / "quiet", fmt="png")
    assert len(paths) == len(FIGURE_NAMES)
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []
