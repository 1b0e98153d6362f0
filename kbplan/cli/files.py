"""``kbplan plot``, ``animate``, ``export`` and ``report``: what a stored result is turned
into (figures, an animation, a controller's table, an HTML page)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from kbplan.cli._shell import (
    FmtOpt,
    KbplanError,
    RefOpt,
    ResultArg,
    RunOpt,
    UsageError,
    check_format,
    console,
    err_console,
    fail,
    force_opt,
    kept_note,
    pick_run,
)

PlotOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FOLDER", help="Folder for the figures; default: RESULT's "
    "<stem>_figures beside it.")]
PlotForceOpt = Annotated[bool, typer.Option(
    "--force", help="Overwrite figures already in the folder. Without it a folder holding "
    "any of them is kept and the figures go to <folder>_2, ...")]


def plot(
    result: ResultArg,
    out: PlotOutOpt = None,
    fmt: FmtOpt = "png",
    reference: RefOpt = None,
    force: PlotForceOpt = False,
) -> None:
    """Render the figures of a result file."""
    from kbplan.io.paths import figure_folder
    from kbplan.io.plots import plot_result
    from kbplan.io.result import figures_dir, read_result

    try:
        check_format(fmt)
        res = read_result(result)
        ref = read_result(reference) if reference else None
    except KbplanError as err:
        raise fail(err) from None
    asked = out or figures_dir(result)
    folder = figure_folder(asked, fmt, force)
    files = plot_result(res, folder, fmt=fmt, reference=ref)
    for f in files:
        console.print(str(f))
    if folder != asked:
        console.print(f"{asked} holds figures and is kept (--force overwrites them)")


def _stem(result: Path, run: Any) -> str:  # noqa: ANN401  (a Run)
    """The default output name's stem: RESULT's, with the run's for a run of another name."""
    return result.stem if run.name == result.stem else f"{result.stem}_{run.name}"


AnimateOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FILE", help="FILE.gif (Pillow) or FILE.mp4 (needs ffmpeg); default: "
    "RESULT's <stem>.gif beside it (<stem>_<run>.gif for a run of another name).")]
FpsOpt = Annotated[float, typer.Option("--fps", metavar="N",
                                       help="Frames per second of plan time.")]


def animate(
    result: ResultArg,
    run: RunOpt = None,
    out: AnimateOutOpt = None,
    fps: FpsOpt = 10.0,
    force: force_opt("ddp.gif") = False,  # type: ignore[valid-type]
) -> None:
    """Animate a plan: the crane, cable, payload and obstacles in 3D and from above."""
    from rich.progress import Progress

    from kbplan.io.animate import animate as render
    from kbplan.io.paths import file_destination
    from kbplan.io.result import read_result

    try:
        res = read_result(result)
        r = pick_run(res, run)
        dest, asked = file_destination(out or result.parent / f"{_stem(result, r)}.gif", force)
        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("rendering", total=None)
            path, n = render(res, r, dest, fps=fps, progress=lambda i, n: bar.update(
                task, completed=i + 1, total=n))
    except KbplanError as err:
        raise fail(err) from None
    console.print(f"wrote {path}: {n} frames at {fps:g} fps{kept_note(asked)}")


RateOpt = Annotated[float, typer.Option("--rate", metavar="HZ", help="Sample rate of the "
                                        "controller, Hz.")]
ExportFmtOpt = Annotated[str, typer.Option("--format", metavar="FORMAT", help="csv or json.")]
ExportOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FILE", help="Default: RESULT's <stem>_<rate>Hz.<format> beside it "
    "(<stem>_<run>_<rate>Hz.<format> for a run of another name).")]


def export(
    result: ResultArg,
    rate: RateOpt = 100.0,
    run: RunOpt = None,
    fmt: ExportFmtOpt = "csv",
    out: ExportOutOpt = None,
    force: force_opt("ddp_100Hz.csv") = False,  # type: ignore[valid-type]
) -> None:
    """Export a plan for a controller: every joint and stroke with velocity and acceleration,
    payload, forces; resampled at --rate as the plan holds its controls."""
    from kbplan.io.export import FORMATS, export_table, write_table
    from kbplan.io.paths import file_destination
    from kbplan.io.result import read_result

    try:
        if fmt not in FORMATS:
            raise UsageError(f"--format {fmt!r}: allowed {', '.join(FORMATS)}")
        res = read_result(result)
        r = pick_run(res, run)
        dest, asked = file_destination(
            out or result.parent / f"{_stem(result, r)}_{rate:g}Hz.{fmt}", force)
        table = export_table(res, r, rate)
        write_table(table, dest, fmt)
    except KbplanError as err:
        raise fail(err) from None
    console.print(f"wrote {dest}: {len(table.data)} samples at {rate:g} Hz, "
                  f"{len(table.names)} columns (hold {table.meta['hold']}){kept_note(asked)}")


ReportOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FILE", help="FILE.html; default: RESULT's <stem>.html beside it.")]
FiguresOpt = Annotated[bool, typer.Option("--figures/--no-figures",
                                          help="Embed the figures of kbplan plot too.")]
ReportForceOpt = Annotated[bool, typer.Option(
    "--force", help="Overwrite an existing report. Without it a taken name gets a counter: "
    "ddp_2.html, ...")]


def report(
    result: ResultArg,
    out: ReportOutOpt = None,
    figures: FiguresOpt = True,
    force: ReportForceOpt = False,
) -> None:
    """Write one self-contained HTML page of a result to hand on (no network needed to open
    it): the scenario, the tables, an interactive 3D scene with a time slider, the executed
    motions beside the plan, the solver history and the figures (see docs/report.md)."""
    from kbplan.io.paths import file_destination
    from kbplan.io.report import report_html, stored_simulations, write_report
    from kbplan.io.result import read_result

    try:
        res = read_result(result)
        if out is not None and out.suffix.lower() not in (".html", ".htm"):
            raise UsageError(f"--out {out}: the report is an HTML file; give it a name ending "
                             "in .html")
        dest, asked = file_destination(out or result.with_suffix(".html"), force)
        sims = {r.name: stored_simulations(result, r.name) for r in res.runs}
        tables, phi = _report_tables(res, sims, result)
        write_report(report_html(res, sims, tables, source=str(result), phi_max_deg=phi,
                                 figures=figures), dest)
    except KbplanError as err:
        raise fail(err) from None
    console.print(f"wrote {dest}: {dest.stat().st_size / 1e6:.1f} MB, "
                  f"self-contained{kept_note(asked)}")


def _report_tables(res: Any, sims: dict[str, list],  # noqa: ANN401  (a Result)
                   source: Path) -> tuple[list, float | None]:
    """The report's tables (the summary, each run's verify table) and the sway bound; no
    verify table for an old file whose scenario no longer loads."""
    from kbplan.io.result import kept_pairs
    from kbplan.io.tables import simulation_table, summary_table
    from kbplan.ocp.scenario import loads_scenario

    tables, phi = [summary_table(res)], None
    try:
        sc = loads_scenario(res.scenario_yaml, str(source))
        phi = sc.bounds.phi_max_deg
        tables += [simulation_table(r, sims[r.name], res.obstacle_names, sc.bounds,
                                    kept_pairs(res)) for r in res.runs if sims[r.name]]
    except KbplanError:
        pass
    return tables, phi
