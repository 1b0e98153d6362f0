"""Where the shipped scenarios and the regression suite live, from any working folder.

The repository's ``scenarios/`` folder is the one source of truth; the package reaches it as
``kbplan/scenarios`` (a link into the repository, installed as package data), so an installed
kbplan finds the same files wherever it is run from.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: the Sec. 4.3 scenario: DDP against Ipopt (the default of ``kbplan compare``)
COMPARISON_SCENARIO = "paper_ipopt_comparison"


def scenario_dir() -> Path:
    """The package's scenario folder (the repository's ``scenarios/``)."""
    return Path(str(resources.files("kbplan") / "scenarios"))


def default_suite() -> Path:
    """The CI suite: ``./scenarios/suites/ci.yaml`` if there is one, else the shipped one."""
    local = Path("scenarios/suites/ci.yaml")
    return local if local.is_file() else scenario_dir() / "suites" / "ci.yaml"


def shipped_scenarios() -> list[Path]:
    """Every shipped scenario file, sorted by name."""
    return sorted(scenario_dir().glob("*.yaml"))


def shipped_scenario(name: str) -> Path | None:
    """The shipped scenario called ``name`` (file stem, with or without ``.yaml``), or None."""
    stem = name[:-5] if name.endswith(".yaml") else name
    if not stem or "/" in stem or "\\" in stem or stem.startswith("."):
        return None
    p = scenario_dir() / f"{stem}.yaml"
    return p if p.is_file() else None


def _shipped_relative(path: Path) -> Path | None:
    """The shipped file a repository path stands for (``scenarios/sweeps/goal_grid.yaml`` ->
    the installed ``sweeps/goal_grid.yaml``), or None: so the commands the documentation
    gives from a clone work from any folder with an installed kbplan."""
    parts = path.parts
    if path.is_absolute() or len(parts) < 2 or parts[0] != "scenarios" or ".." in parts:
        return None
    p = scenario_dir().joinpath(*parts[1:])
    return p if p.is_file() else None


def resolve_scenario(path: str | Path) -> Path:
    """A scenario argument as given: an existing file as it is; otherwise, when it names a
    shipped scenario (``paper_static_obstacles``) or a shipped file by its path in the
    repository (``scenarios/paper_static_obstacles.yaml``), that file."""
    path = Path(path)
    if path.exists():
        return path
    found = shipped_scenario(str(path)) or _shipped_relative(path)
    return found if found is not None else path


def shipped_sweeps() -> list[Path]:
    """Every shipped sweep file, sorted by name."""
    return sorted((scenario_dir() / "sweeps").glob("*.yaml"))


def resolve_sweep(path: str | Path) -> Path:
    """A sweep argument as given: an existing file as it is; otherwise a shipped sweep by name
    (``goal_grid``) or by its path in the repository (``scenarios/sweeps/goal_grid.yaml``)."""
    path = Path(path)
    if path.exists():
        return path
    stem = path.name[:-5] if path.name.endswith(".yaml") else path.name
    if len(path.parts) == 1 and stem and not stem.startswith("."):
        p = scenario_dir() / "sweeps" / f"{stem}.yaml"
        if p.is_file():
            return p
    found = _shipped_relative(path)
    return found if found is not None else path
