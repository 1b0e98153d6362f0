"""``kbplan validate``, ``scenarios``, ``regress`` and ``sweep``: many scenarios at once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from kbplan.cli._shell import (
    EXIT_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNSOLVED,
    KbplanError,
    QuietOpt,
    SetOpt,
    UsageError,
    console,
    err_console,
    fail,
    print_table,
    scenario_path,
    warn_implausible,
)

ScenariosArg = Annotated[list[Path], typer.Argument(help="Scenario files (or shipped names).",
                                                    metavar="SCENARIO...", show_default=False)]


def validate(scenarios: ScenariosArg, set_: SetOpt = None) -> None:
    """Check scenario files; every problem of every file is listed."""
    from kbplan.io.tables import n_obstacles
    from kbplan.ocp.scenario import load_scenario

    bad = 0
    for path in scenarios:
        try:
            sc = load_scenario(scenario_path(path), set_ or [])
        except UsageError as err:  # a malformed --set: the same for every file
            raise fail(err) from None
        except KbplanError as err:
            bad += 1
            err_console.print(f"[red]invalid[/] {escape(str(err))}", soft_wrap=True)
            continue
        console.print(f"[green]ok[/] {escape(str(path))}: {sc.name}, N = {sc.task.N}, "
                      f"{n_obstacles(sc)} obstacle(s)", soft_wrap=True)
        warn_implausible(sc)
    raise typer.Exit(code=EXIT_INPUT if bad else EXIT_OK)


DirOpt = Annotated[Path | None, typer.Option(
    "--dir", metavar="FOLDER", help="List this folder instead (default: the shipped "
    "scenarios and those in ./scenarios).")]


def list_scenarios(folder: DirOpt = None) -> None:
    """The shipped scenarios (usable by name from any folder) and those in ./scenarios."""
    from kbplan.io.tables import scenario_table
    from kbplan.shipped import scenario_dir, shipped_scenarios

    if folder is not None:
        files = [(str(f), f) for f in sorted(folder.glob("*.yaml"))]
        if not files:
            raise fail(KbplanError(f"{folder}: no scenario files (*.yaml)"))
    else:
        shipped = shipped_scenarios()
        seen = {f.resolve() for f in shipped}
        files = [(f.stem, f) for f in shipped]
        files += [(str(f), f) for f in sorted(Path("scenarios").glob("*.yaml"))
                  if f.resolve() not in seen]
        if not files:
            raise fail(KbplanError(f"no scenario files (*.yaml) in {scenario_dir()} or "
                                   "./scenarios"))
    print_table(scenario_table(files))
    console.print("A shipped scenario can be given by name: kbplan solve paper_static_obstacles")


UpdateOpt = Annotated[bool, typer.Option("--update", help="Rewrite the baselines.")]
SuiteOpt = Annotated[Path | None, typer.Option(
    "--suite", metavar="FILE", help="A suite file listing scenario files; default: "
    "./scenarios/suites/ci.yaml, else the shipped CI suite.")]
AllOpt = Annotated[bool, typer.Option("--all", help="Every case, the slow ones too.")]
BaselinesOpt = Annotated[Path | None, typer.Option(
    "--baselines", metavar="FOLDER", help="Baseline folder; default: ./results/baselines, "
    "else the one of the repository the suite is in.")]


def regress(update: UpdateOpt = False, suite: SuiteOpt = None, all_: AllOpt = False,
            baselines: BaselinesOpt = None) -> None:
    """Run the regression suite against the stored baselines."""
    from kbplan.regress import run_regression

    try:
        ok = run_regression(suite=suite, include_slow=all_, update=update, baselines=baselines,
                            console=console)
    except KbplanError as err:
        raise fail(err) from None
    raise typer.Exit(code=EXIT_OK if ok else EXIT_UNSOLVED)


SweepArg = Annotated[Path, typer.Argument(
    help="Sweep YAML file, or a shipped sweep's name (goal_grid); the format: "
    "docs/sweeps.md, installed with kbplan as kbplan/docs/sweeps.md.",
    show_default=False, metavar="SWEEP")]
SchedulerOpt = Annotated[str | None, typer.Option(
    "--scheduler", metavar="ADDRESS", help="Address of a running Dask scheduler "
    "(tcp://host:8786); default: a local cluster on this machine.")]
WorkersOpt = Annotated[int | None, typer.Option(
    "--workers", metavar="N", help="Local worker processes (default: one per core; 0: "
    "run the cases in this process).")]
SweepOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="DIR", help="Folder for table.csv, cases/ and summary.png (default "
    "results/sweeps/<sweep name>).")]
ResumeOpt = Annotated[bool, typer.Option(
    "--resume", help="Continue the sweep in --out (its table must exist); a rerun into "
    "the same folder skips finished cases too.")]
SweepSetOpt = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE", help="Override a field of every case's scenario: "
    "key.path=value (repeatable; after the sweep file's own set).")]


def sweep(sweep_file: SweepArg, scheduler: SchedulerOpt = None, workers: WorkersOpt = None,
          out: SweepOutOpt = None, resume: ResumeOpt = False, set_: SweepSetOpt = None,
          quiet: QuietOpt = False) -> None:
    """Run a batch of cases (a grid or a seeded sample of one scenario) on Dask; one table row
    per case and backend. Exit 0 when every case has its row (failed cases included), 130 when
    interrupted (every finished case is kept)."""
    from kbplan.io.tables import sweep_table
    from kbplan.sweep import load_sweep, run_sweep
    from kbplan.sweep.progress import SweepProgress

    try:
        if workers is not None and workers < 0:
            raise KbplanError(f"--workers {workers}: must be 0 or more")
        if workers is not None and scheduler:
            raise KbplanError("--workers applies to the local cluster; with --scheduler the "
                              "cluster's workers are used")
        sw = load_sweep(sweep_file, set_ or [])
        out = out or Path("results") / "sweeps" / sw.name
        if not quiet:
            console.print(f"[bold]{escape(sw.name)}[/]: {len(sw.cases)} case(s) x "
                          f"{len(sw.backends)} backend(s), varying {escape(', '.join(sw.fields))}")
        with SweepProgress(console, quiet) as prog:
            rep = run_sweep(sw, out, scheduler=scheduler, workers=workers, resume=resume,
                            progress=prog.update, log=prog.log)
    except KbplanError as err:
        raise fail(err) from None
    print_table(sweep_table(sw.name, rep.by_class))
    ran = rep.counts.done
    console.print(f"ran {ran} case(s) in {rep.wall_s:.1f} s ({rep.counts.rate:.2f} cases/s on "
                  f"{rep.workers} worker(s); warm-up {rep.warm_s:.1f} s), skipped {rep.skipped} "
                  "already in the table")
    console.print(f"wrote {rep.table}" + (f" and {rep.figure}" if rep.figure else ""))
    if rep.interrupted:
        err_console.print(f"interrupted: {ran} finished case(s) kept; run again with --resume "
                          "to continue")
        raise typer.Exit(code=EXIT_INTERRUPTED)
    raise typer.Exit(code=EXIT_OK)
