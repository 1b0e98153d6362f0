"""Regression runs against stored baselines.

A case is a scenario and a backend. Its key metrics are compared with the baseline JSON in
``results/baselines/`` (one file per case), each with its own tolerance (``TOLERANCES``).
``update=True`` rewrites the baselines, and only then.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import yaml
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from kbplan.errors import KbplanError
from kbplan.io.tables import print_table
from kbplan.shipped import default_suite, scenario_dir


@dataclass(frozen=True)
class Tol:
    abs: float = 0.0
    rel: float = 0.0
    exact: bool = False

    def ok(self, base: object, new: object) -> bool:
        if self.exact:
            return base == new
        b, n = float(base), float(new)  # type: ignore[arg-type]
        return abs(n - b) <= self.abs + self.rel * abs(b)

    def describe(self) -> str:
        if self.exact:
            return "exact"
        parts = [f"{self.abs:g}" if self.abs else "", f"{100 * self.rel:g}%" if self.rel else ""]
        return "±" + "+".join(p for p in parts if p)


TOLERANCES: dict[str, Tol] = {
    "status": Tol(exact=True),
    "feasible": Tol(exact=True),
    "cost": Tol(rel=1e-3, abs=1e-6),
    "iterations": Tol(abs=2, rel=0.10),
    "min_clearance_m": Tol(abs=5e-3),
    "max_sway_deg": Tol(abs=0.05),
    "max_phi_m": Tol(rel=0.25, abs=1e-9),
    "terminal_error_m": Tol(abs=2e-3),
}


@dataclass
class Case:
    scenario: Path
    backend: str
    slow: bool = False
    overrides: tuple[str, ...] = ()
    label: str = ""

    @property
    def id(self) -> str:
        return self.label or f"{self.scenario.stem}__{self.backend.replace(':', '_')}"


def _case_scenario(suite: Path, name: str) -> Path:
    """A case's scenario: an absolute path as it is; a relative one is looked up beside the
    suite file, then in each folder above it (so ``scenarios/x.yaml`` in
    ``<repo>/scenarios/suites/ci.yaml`` is ``<repo>/scenarios/x.yaml`` from any working folder),
    then in the working folder."""
    p = Path(name)
    if p.is_absolute():
        return p
    for folder in [suite.parent, *suite.parent.parents]:
        if (folder / p).is_file():
            return folder / p
    return p


def load_suite(path: Path | None) -> list[Case]:
    """Cases of a suite file (default: the CI suite, see :func:`kbplan.shipped.default_suite`)."""
    path = Path(path) if path is not None else default_suite()
    if not path.is_file():
        raise KbplanError(f"{path}: no such suite file")
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise KbplanError(f"{path}: cannot read the suite ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("cases"), list):
        raise KbplanError(f"{path}: a suite is a mapping with a list 'cases'")
    cases = []
    for i, c in enumerate(data["cases"]):
        keys = {"scenario", "backend", "slow", "set", "name"}
        if not isinstance(c, dict) or "scenario" not in c or set(c) - keys:
            raise KbplanError(f"{path}: cases[{i}]: expected a mapping with keys from "
                              f"{sorted(keys)}, 'scenario' required (got {c!r})")
        _check_case(path, i, c)
        cases.append(Case(_case_scenario(path, c["scenario"]), c.get("backend", "ddp"),
                          c.get("slow", False), tuple(c.get("set", [])), c.get("name", "")))
    seen: dict[str, int] = {}
    for i, case in enumerate(cases):  # each case writes its own baseline file
        if case.id in seen:
            raise KbplanError(f"{path}: cases[{i}]: the baseline name {case.id!r} is already "
                              f"cases[{seen[case.id]}]'s; give one of them a 'name'")
        seen[case.id] = i
    return cases


def _check_case(path: Path, i: int, c: dict) -> None:
    """A case's values have their types (a string set was split into its characters, and
    ``slow: "no"`` read as true) and its backend exists."""
    from kbplan.solvers import parse_backend

    for key, kind, what in (("scenario", str, "a scenario file"), ("name", str, "a name"),
                            ("backend", str, "a backend, e.g. ddp or ipopt:dae"),
                            ("slow", bool, "true or false")):
        if key in c and not isinstance(c[key], kind):
            raise KbplanError(f"{path}: cases[{i}].{key}: {c[key]!r} is not {what}")
    sets = c.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
        raise KbplanError(f"{path}: cases[{i}].set: {sets!r} is not a list of key.path=value "
                          "strings (as kbplan solve --set takes)")
    try:
        parse_backend(c.get("backend", "ddp"))
    except KbplanError as err:
        raise KbplanError(f"{path}: cases[{i}].backend: {err}") from None


def case_metrics(case: Case) -> dict:
    """Run one case and return its key metrics."""
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.solvers import run_backend

    sc = load_scenario(case.scenario, list(case.overrides))
    problem = build_problem(sc)
    run = run_backend(problem, case.backend)
    m = run.metrics
    out = {
        "status": run.status,
        "feasible": run.feasible,
        "cost": run.cost,
        "iterations": run.iterations,
        "max_sway_deg": m["max_sway_deg"],
        "max_phi_m": m["max_phi_m"],
        "terminal_error_m": m["terminal_error_m"],
    }
    # the clearances as the run reports them (computed once, in make_run)
    out.update({k: v for k, v in m.items()
                if k.startswith("min_clearance_")})
    out["_solve_time_s"] = run.solve_time_s
    return out


def tolerance_for(key: str) -> Tol | None:
    """The tolerance of a metric; None for a metric this version does not know."""
    if key.startswith("min_clearance_"):
        return TOLERANCES["min_clearance_m"]
    return TOLERANCES.get(key)


def compare_metrics(base: dict, new: dict) -> list[tuple[str, object, object, bool, str]]:
    """(metric, baseline, new, ok, tolerance) for every metric of the baseline."""
    rows = []
    for k, b in base.items():
        if k.startswith("_"):
            continue
        tol = tolerance_for(k)
        if tol is None:
            rows.append((k, b, new.get(k), False, "unknown metric"))
            continue
        if k not in new:
            rows.append((k, b, None, False, tol.describe()))
            continue
        n = new[k]
        ok = tol.ok(b, n) if not (isinstance(n, float) and math.isnan(n)) else False
        rows.append((k, b, n, ok, tol.describe()))
    for k in new:
        if not k.startswith("_") and k not in base:
            rows.append((k, None, new[k], False, "not in baseline"))
    return rows


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return "-" if v is None else str(v)


def default_baselines(suite: Path) -> Path:
    """``results/baselines`` of the repository the suite belongs to (``<repo>/scenarios/suites/
    ci.yaml`` -> ``<repo>/results/baselines``), or of the working folder if it has one."""
    local = Path("results/baselines")
    if local.is_dir():
        return local
    real = suite.resolve()
    if real.parent.name == "suites" and real.parent.parent.name == "scenarios":
        repo = real.parent.parent.parent / "results" / "baselines"
        if repo.is_dir():
            return repo
    shipped = shipped_baselines()
    if shipped.is_dir() and suite.resolve().is_relative_to(scenario_dir().resolve()):
        return shipped  # the installed suite: the baselines installed with it
    return local


def shipped_baselines() -> Path:
    """The baselines installed with kbplan (the repository's results/baselines)."""
    return Path(str(resources.files("kbplan") / "baselines"))


def _installed(folder: Path) -> bool:
    """Whether ``folder`` is inside an installed package (site-packages), not a clone."""
    parts = folder.resolve().parts
    return "site-packages" in parts or "dist-packages" in parts


def _cases_to_run(suite: Path, include_slow: bool) -> tuple[list[Case], list[Case]]:
    """The suite's cases to run and those skipped as slow; an error when none is left."""
    cases = load_suite(suite)
    todo = [c for c in cases if include_slow or not c.slow]
    skipped = [c for c in cases if c not in todo]
    if not todo:
        raise KbplanError(f"{suite}: no regression case to run (" + (
            f"{len(cases)} case(s), all marked slow: add --all)" if cases
            else "the suite lists no cases)"))
    return todo, skipped


def _baseline_folder(suite: Path, baselines: Path | None, todo: list[Case],
                     update: bool) -> Path:
    """The baseline folder to read (or write); refuses, before any case runs (they take
    minutes), to overwrite the installed baselines or to compare with none at all."""
    given = baselines is not None
    baselines = Path(baselines) if baselines is not None else default_baselines(suite)
    if update and not given and _installed(baselines):
        raise KbplanError(f"{baselines}: these are the baselines installed with kbplan; write "
                          "your own elsewhere: kbplan regress --update --baselines FOLDER")
    missing = [c.id for c in todo if not (baselines / f"{c.id}.json").exists()]
    if missing and not update:  # said before any case runs (they take minutes)
        hint = ("give the folder that holds them (--baselines FOLDER), or write new ones "
                "there with --update --baselines FOLDER")
        if not baselines.is_dir():
            raise KbplanError(f"no baselines: {baselines} does not exist; {hint}")
        if len(missing) == len(todo):
            raise KbplanError(f"{baselines}: no baseline for any of the {len(todo)} case(s) "
                              f"({', '.join(missing)}); {hint}")
    return baselines


def _read_baseline(path: Path) -> dict:
    try:
        base = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise KbplanError(f"{path}: cannot read the baseline ({err})") from None
    if not isinstance(base, dict):
        raise KbplanError(f"{path}: a baseline is a JSON object of metrics")
    return base


def _compare_case(case: Case, new: dict, base: dict, console: Console) -> bool:
    """Print one case's table of metrics against its baseline; True when all are within
    tolerance."""
    all_ok = True
    table = Table(title=f"{case.id}  ({new['_solve_time_s']:.2f} s)", title_justify="left")
    for col in ("metric", "baseline", "now", "change", "tolerance", "result"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    for k, b, n, ok, tol in compare_metrics(base, new):
        all_ok &= ok
        change = ""
        if isinstance(b, int | float) and isinstance(n, int | float) and not isinstance(
                b, bool):
            change = f"{n - b:+.3g}"
        table.add_row(k, _fmt(b), _fmt(n), change, escape(tol),
                      "[green]ok[/]" if ok else "[red]REGRESSION[/]")
    print_table(table, console)  # never cut a metric's name
    return all_ok


def check_case(case: Case, baselines: Path, console: Console, update: bool = False) -> bool:
    """Run one case and print its table against ``baselines/<case id>.json`` (or, with
    ``update``, write that baseline); True when every metric is within its tolerance."""
    new = case_metrics(case)
    path = baselines / f"{case.id}.json"
    if update:
        baselines.mkdir(parents=True, exist_ok=True)
        clean = {k: v for k, v in new.items() if not k.startswith("_")}
        path.write_text(json.dumps(clean, indent=2) + "\n")
        console.print(f"{case.id}: baseline written to {path}")
        return True
    if not path.exists():
        console.print(f"[red]{case.id}: no baseline[/] {path} (write it with kbplan regress "
                      "--update" + (" --baselines FOLDER" if _installed(baselines) else "")
                      + ")")
        return False
    return _compare_case(case, new, _read_baseline(path), console)


def run_regression(suite: Path | None = None, include_slow: bool = False, update: bool = False,
                   baselines: Path | None = None,
                   console: Console | None = None) -> bool:
    """Run the suite; True when every case matches its baseline (or baselines were written).

    A suite without a case to run is an error (KbplanError) that says which file was read."""
    console = console or Console()
    suite = Path(suite) if suite is not None else default_suite()
    todo, skipped = _cases_to_run(suite, include_slow)
    baselines = _baseline_folder(suite, baselines, todo, update)
    console.print(f"suite {suite}, baselines {baselines}")
    all_ok = True
    t0 = time.perf_counter()
    for case in todo:
        all_ok &= check_case(case, baselines, console, update)
    for c in skipped:
        console.print(f"skipped (slow; run with --all): {c.id}")
    console.print(f"{len(todo)} case(s) in {time.perf_counter() - t0:.1f} s: "
                  + ("baselines written" if update else "all within tolerance" if all_ok
                     else "[red]regressions found[/]"))
    return all_ok
