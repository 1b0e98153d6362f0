"""task.horizon: auto and the search of the shortest horizon that verifies (kbplan/horizon.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

import kbplan.horizon as hz
from kbplan.cli import app
from kbplan.ocp.scenario import scenario_from_data


def _fake(monkeypatch, needed: float) -> list[float]:
    """Trials that verify exactly from ``needed`` s on; the horizons tried, in order."""
    tried: list[float] = []

    def trial(scenario, h: float, backend: str = "ddp") -> hz.Trial:
        tried.append(h)
        return hz.Trial(h, h >= needed - 1e-9, 0.0, "" if h >= needed else "too fast")

    monkeypatch.setattr(hz, "trial", trial)
    return tried


SC = SimpleNamespace(task=SimpleNamespace(dt=0.1, horizon=5.0))


@pytest.mark.parametrize("needed", [1.0, 2.3, 3.7, 5.0, 6.1, 11.4])
def test_search_finds_the_shortest_to_the_step(monkeypatch, needed: float) -> None:
    tried = _fake(monkeypatch, needed)
    s = hz.search_horizon(SC)
    assert s.best == pytest.approx(needed)
    assert s.longest_failed is None or s.longest_failed == pytest.approx(needed - 0.1)
    assert len(tried) == len(set(tried)) <= 12  # each horizon planned once
    assert all(abs(h * 10 - round(h * 10)) < 1e-9 for h in tried)  # on the 0.1 s grid
    assert s.lines()[0].startswith(f"shortest horizon that verifies: {needed:g} s")


def test_search_above_a_failed_horizon_and_when_none_verifies(monkeypatch) -> None:
    tried = _fake(monkeypatch, 4.2)
    s = hz.search_horizon(SC, failed=3.0)
    assert s.best == pytest.approx(4.2) and min(tried) > 3.0
    _fake(monkeypatch, 1e9)
    s = hz.search_horizon(SC, longest=20.0)
    assert s.best is None and s.trials[-1].horizon_s == pytest.approx(20.0)
    assert "no horizon up to 20 s verifies" in s.lines()[0]


def test_auto_is_read_as_the_first_trial() -> None:
    sc = scenario_from_data({"name": "a", "profile": "paper", "task": {
        "start": {"payload": [4.7321, 8.1962, 3.0]}, "goal": {"payload": [-4.7321, 8.1962, 3.0]},
        "horizon": "auto"}}, "<a>")
    assert sc._horizon_auto and sc.task.horizon == 5.0


def test_auto_plans_at_the_horizon_found(tmp_path) -> None:
    res = CliRunner().invoke(app, ["solve", "paper_no_obstacles", "--set", "task.horizon=auto",
                                   "--no-plots", "-q", "--out", str(tmp_path / "r.h5")])
    out = " ".join(res.output.split())
    assert res.exit_code == 0, out
    assert "task.horizon: auto" in out and "shortest horizon that verifies:" in out
    h = float(out.split("shortest horizon that verifies: ")[1].split(" s")[0])
    assert 1.0 <= h <= 5.0
    import h5py

    with h5py.File(tmp_path / "r.h5") as f:
        t = f["ddp"]["t"][()]
    assert t[-1] == pytest.approx(h)
