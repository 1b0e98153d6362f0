"""What a new user ran into (issue 24): shipped names from any folder, the scenario API, every
obstacle shape in the animation, nothing overwritten unasked, the messages of the CLI."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_load_scenario_takes_shipped_names_from_any_folder(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's snippet outside the clone: a shipped name, or its path in the repository."""
    from kbplan.scenario import load_scenario, loads_scenario, scenario_from_data

    monkeypatch.chdir(tmp_path)
    sc = load_scenario("paper_static_obstacles")
    assert sc.name == "paper_static_obstacles"
    assert load_scenario("scenarios/paper_static_obstacles.yaml").to_yaml() == sc.to_yaml()
    assert loads_scenario(sc.to_yaml()).to_yaml() == sc.to_yaml()
    import yaml

    assert scenario_from_data(yaml.safe_load(sc.to_yaml()), "x").name == sc.name
    from kbplan.errors import KbplanError

    with pytest.raises(KbplanError, match="no_such_scenario"):
        load_scenario("no_such_scenario")
