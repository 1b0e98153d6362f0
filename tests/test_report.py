"""kbplan report: one self-contained HTML page (no network: no script or link from http(s)),
the tables, the 3D scene with every obstacle shape and a frame per shown instant, the executed
motions; and, where Chromium is installed, the page rendered in a real browser."""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import EVERY_SHAPE
from typer.testing import CliRunner

from kbplan import load_scenario, plan
from kbplan.cli import app
from kbplan.io.report import StoredSimulation, report_html
from kbplan.io.result import Result, read_result, write_result
from kbplan.io.scene import frame_indices, scene_figure

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
#: added to the stored scenario of a short paper plan: every other obstacle shape, a moving
#: sphere among them (the scene draws the stored scenario's obstacles; the plan is the paper's,
#: compiled once for the figure tests too)
EXTRA = EVERY_SHAPE


def every_shape(res: Result) -> Result:
    """``res`` whose stored scenario has the EXTRA obstacles too (reported, not avoided)."""
    data = yaml.safe_load(res.scenario_yaml)
    obs = data["obstacles"]
    for k, v in EXTRA.items():
        obs[k] = (obs.get(k) or []) + v
    out = copy.copy(res)
    out.scenario_yaml = yaml.safe_dump(data, sort_keys=False)
    n = sum(len(obs.get(k) or []) for k in ("spheres", "boxes", "cylinders", "half_spaces"))
    out.obstacles = dict(res.obstacles, avoid=np.ones(n + 1, dtype=bool))
    return out


@pytest.fixture(scope="module")
def result_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    res = plan(load_scenario(ROOT / "scenarios" / "paper_static_obstacles.yaml",
                             overrides=["solver.ddp.max_iter=3"]))
    return write_result(every_shape(res), tmp_path_factory.mktemp("rep") / "r.h5")


def _data(page: str) -> list[dict]:
    m = re.search(r'<script id="kbplan-data" type="application/json">(.*?)</script>', page,
                  re.S)
    assert m is not None
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_is_self_contained_with_tables_scene_and_history(result_file: Path,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "page.html"
    res = runner.invoke(app, ["report", str(result_file), "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    page = out.read_text(encoding="utf-8")
    # nothing fetched: no external script, stylesheet or image; plotly.js is inside
    assert not re.search(r"<script[^>]+src=", page)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", markup)
    assert not re.search(r"<link[^>]+stylesheet", markup)
    assert "Plotly" in page and len(page) > 1_000_000
    # the summary table with units, the scenario, the verdict
    assert "<caption>kbplan: paper_static_obstacles</caption>" in page
    for label in ("terminal error [m]", "max |sway| [deg]",
                  "min payload clearance obstacle 1 [m]"):
        assert f"<th>{label}</th>" in page
    assert "name: paper_static_obstacles" in page and 'id="verdict"' in page
    charts = {c["id"]: c["fig"] for c in _data(page)}
    assert set(charts) == {"scene0", "history"}
    scene = charts["scene0"]
    names = {t.get("name") for t in scene["data"]}
    for n in ("column and booms", "cylinders", "cable", "payload", "wall", "drone", "silo",
              "slope", "ground", "obstacle 1"):
        assert n in names, n
    assert len(scene["frames"]) == len(frame_indices(len(read_result(result_file).runs[0].t)))
    assert len(scene["layout"]["sliders"][0]["steps"]) == len(scene["frames"])
    assert scene["layout"]["updatemenus"][0]["buttons"][0]["label"] == "play"
    hist = charts["history"]["data"]
    assert hist and all(len(h["x"]) == len(h["y"]) for h in hist)


def test_scene_frames_move_the_crane_and_the_moving_sphere(result_file: Path) -> None:
    res = read_result(result_file)
    run = res.runs[0]
    fig = scene_figure(res, run, [])
    drone = [i for i, t in enumerate(fig["data"]) if t.get("name") == "drone"]
    wall = [i for i, t in enumerate(fig["data"]) if t.get("name") == "wall"]
    assert len(drone) == 1 and wall
    first, last = fig["frames"][0], fig["frames"][-1]
    assert drone[0] in first["traces"] and not set(wall) & set(first["traces"])
    k = first["traces"].index(drone[0])
    y0, y1 = (np.nanmean(np.array(f["data"][k]["y"], dtype=float)) for f in (first, last))
    assert y1 - y0 == pytest.approx(-0.5 * float(run.t[-1]), abs=1e-3)  # the sphere's motion
    pay = first["traces"].index(3)
    assert last["data"][pay]["x"][0] == pytest.approx(run.crane_points[-1, 5, 0], abs=1e-5)


def test_report_shows_executed_motions_and_says_executable(result_file: Path) -> None:
    """With a stored executed motion the page has the planned-against-executed chart, the
    executed path in the scene, and the verdict in words (NOT executable when a case fails)."""
    res = read_result(result_file)
    run = res.runs[0]
    sim = StoredSimulation("track_mass0.9", run.t, run.x, np.vstack([run.u, run.u[-1]]),
                           run.payload + 0.01, {"terminal_error_m": 0.01})
    page = report_html(res, {run.name: [sim]}, [], figures=False)
    charts = {c["id"]: c["fig"] for c in _data(page)}
    assert "executed0" in charts
    assert "executed: track_mass0.9" in {t.get("name") for t in charts["scene0"]["data"]}
    verdict = re.search(r'id="verdict">(.*?)</p>', page).group(1)
    ok = run.ok
    assert verdict.startswith("executable") == ok
    bad = StoredSimulation("gust", sim.t, sim.x, sim.u, sim.payload, {}, ["sway 12 deg > 10"])
    page = report_html(res, {run.name: [sim, bad]}, [], figures=False)
    assert re.search(r'id="verdict">NOT executable', page)


def test_report_refuses_other_names_and_keeps_an_existing_page(result_file: Path,
                                                               tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", str(result_file), "--out", str(tmp_path / "r.png")])
    assert res.exit_code == 2 and ".html" in res.output
    out = tmp_path / "p.html"
    out.write_text("mine")
    res = runner.invoke(app, ["report", str(result_file), "--out", str(out), "--no-figures"])
    assert res.exit_code == 0 and out.read_text() == "mine"
    assert (tmp_path / "p_2.html").is_file() and "--force" in res.output


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow  # a minute or more: Chromium renders WebGL in software (SwiftShader)
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (make report-check "
                    "installs it)")
def test_report_renders_in_headless_chromium(result_file: Path, tmp_path: Path) -> None:
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    from report_check import check_page

    out = tmp_path / "page.html"
    res = runner.invoke(app, ["report", str(result_file), "--out", str(out)])
    assert res.exit_code == 0, res.output
    rep = check_page(out, tmp_path / "shot.png", CHROMIUM)
    assert rep.errors == [], rep.errors
    assert rep.scenes == 1 and rep.table_rows > 10
    assert (tmp_path / "shot.png").stat().st_size > 10_000
