"""``kbplan solve`` and ``kbplan compare``: plan, verify, write the result, print the tables
and the verdict."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape

from kbplan.cli._shell import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNSOLVED,
    FmtOpt,
    KbplanError,
    OutOpt,
    PlotsOpt,
    QuietOpt,
    RefOpt,
    ScenarioArg,
    SetOpt,
    check_format,
    console,
    err_console,
    fail,
    force_opt,
    kept_note,
    print_table,
    scenario_path,
    warn_implausible,
)

if TYPE_CHECKING:
    from kbplan.planner import Verified

NoSearchOpt = Annotated[bool, typer.Option(
    "--no-horizon-search", help="When the plan or a verify case fails, do not search the "
    "shortest horizon that verifies (searched by default).")]
BackendOpt = Annotated[str, typer.Option(
    "--backend", "-b", metavar="BACKEND", help="ddp or ipopt, optionally with a variant: "
    "ddp:shrink, ipopt:dae_index1, ...")]
BackendsArg = Annotated[list[str], typer.Argument(
    help="Backends to run, e.g. ddp ipopt ipopt:dae_index1 ddp:shrink.", metavar="BACKEND...",
    show_default=False)]
CompareScenarioOpt = Annotated[Path | None, typer.Option(
    "--scenario", "-s", metavar="SCENARIO", show_default=False,
    help="A scenario file, result file or shipped scenario's name; default: the paper's "
    "Sec. 4.3 comparison (paper_ipopt_comparison, shipped with kbplan).")]
CompareOutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FILE", help="Result file; default: results/NAME/compare.h5.")]


def solve(
    scenario: ScenarioArg,
    backend: BackendOpt = "ddp",
    out: OutOpt = None,
    force: force_opt("ddp.h5", figures=True) = False,  # type: ignore[valid-type]
    plots: PlotsOpt = True,
    fmt: FmtOpt = "png",
    set_: SetOpt = None,
    reference: RefOpt = None,
    quiet: QuietOpt = False,
    no_horizon_search: NoSearchOpt = False,
) -> None:
    """Plan one scenario with one backend; write the result file and figures."""
    from kbplan.io.paths import result_destination
    from kbplan.ocp.scenario import load_scenario
    from kbplan.solvers import check_backend, parse_backend

    try:
        check_format(fmt)
        parse_backend(backend)
        sc = load_scenario(scenario_path(scenario), set_ or [])
        warn_implausible(sc)
        check_backend(sc, backend)
        out, asked = result_destination(
            out or Path("results") / sc.name / f"{backend.replace(':', '_')}.h5", force)
        if reference is not None and not reference.is_file():
            raise KbplanError(f"--reference {reference}: no such file")
    except KbplanError as err:
        raise fail(err) from None
    from kbplan import codegen

    with codegen.background():  # a long compile holds up neither plan nor execution
        v, problem = _plan(sc, scenario, set_ or [], backend, quiet)
        code = finish(v, problem, out, plots, fmt, reference, asked)
        run = v.result.runs[0]
        if (code == EXIT_UNSOLVED and not no_horizon_search and not sc._horizon_auto
                and run.status != "interrupted"):  # Ctrl-C stops, it starts nothing new
            try:  # a fixed horizon that fails: is a longer one executable?
                h = horizon_search(sc, backend, quiet, failed=sc.task.horizon)
                if h is not None:
                    console.print(escape(_replan_command(scenario, set_ or [], backend, h)))
            except KeyboardInterrupt:
                raise typer.Exit(code=EXIT_INTERRUPTED) from None
    raise typer.Exit(code=code)


def _plan(sc: Any, scenario: Path, sets: list[str], backend: str,  # noqa: ANN401
          quiet: bool) -> tuple[Verified, Any]:
    """Plan and verify ``sc`` (at the shortest horizon that verifies for ``task.horizon:
    auto``), printing the iterations and robust rounds: (the outcome, its problem)."""
    from kbplan.io.progress import IterationPrinter
    from kbplan.io.tables import n_obstacles
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.planner import plan_verified

    try:
        if not quiet:
            console.print(f"[bold]{sc.name}[/]: {backend}, N = {sc.task.N}, "
                          f"dt = {sc.task.dt} s, {n_obstacles(sc)} obstacle(s)")
        if sc._horizon_auto:  # task.horizon: auto: plan at the shortest that verifies
            h = horizon_search(sc, backend, quiet)
            sc = load_scenario(scenario_path(scenario), [*sets, f"task.horizon={h!r}"])
        problem = build_problem(sc)
        prog = IterationPrinter(console, quiet)
        v = plan_verified(problem, backend, prog)
        for i, rd in enumerate(v.rounds):
            console.print(f"robust ({sc.robust.method}): {escape(rd.describe(i))} "
                          f"({rd.time_s:.2f} s)")
        if v.fallback:
            console.print(f"robust (fallback {sc.robust.fallback}): {escape(v.fallback)}")
        prog.flush()
    except KeyboardInterrupt:
        err_console.print("interrupted before a result existed; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    return v, problem


def _replan_command(scenario: Path, sets: list[str], backend: str, h: float) -> str:
    """The command that plans the same task at the horizon ``h`` the search found."""
    import shlex

    keep = [x for x in sets if not x.replace(" ", "").startswith("task.horizon=")]
    args = [str(scenario), *[a for x in keep for a in ("--set", x)], "--set",
            f"task.horizon={h:g}"] + (["-b", backend] if backend != "ddp" else [])
    return ("plan it: kbplan solve " + " ".join(shlex.quote(a) for a in args)
            + "   (or task.horizon: auto in the file)")


def horizon_search(sc: Any, backend: str, quiet: bool,  # noqa: ANN401  (a Scenario)
                   failed: float | None = None) -> float | None:
    """Search the shortest horizon that verifies (kbplan/horizon.py), print it; the horizon
    to plan at (the shortest found; else for auto the longest tried, after a ``failed``
    fixed horizon None)."""
    from kbplan.horizon import search_horizon

    what = "auto" if failed is None else f"{failed:g} s is not executable"
    console.print(f"task.horizon: {what}; searching the shortest horizon whose plan verifies")
    found = search_horizon(sc, backend, failed=failed, max_trials=12 if failed is None else 8,
                           log=(lambda t: None) if quiet else console.print)
    for line in found.lines():
        console.print(line)
    if failed is not None:  # after a failed fixed horizon: the one to plan at, if any
        return found.best
    return found.best if found.best is not None else found.trials[-1].horizon_s


def compare(
    backends: BackendsArg,
    scenario: CompareScenarioOpt = None,
    out: CompareOutOpt = None,
    force: force_opt("compare.h5", figures=True) = False,  # type: ignore[valid-type]
    plots: PlotsOpt = True,
    fmt: FmtOpt = "png",
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Run several backends on the same problem; one result file with a group per run."""
    from kbplan.io.paths import result_destination
    from kbplan.io.progress import IterationPrinter
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.planner import verify_runs
    from kbplan.shipped import COMPARISON_SCENARIO
    from kbplan.solvers import check_backend, parse_backend, run_backend

    try:
        check_format(fmt)
        for b in backends:
            parse_backend(b)
        sc = load_scenario(scenario_path(scenario or Path(COMPARISON_SCENARIO)), set_ or [])
        for b in backends:  # every backend refused before the first one runs
            check_backend(sc, b)
        out, asked = result_destination(out or Path("results") / sc.name / "compare.h5", force)
    except KbplanError as err:
        raise fail(err) from None
    runs = []
    problem = build_problem(sc)
    for b in backends:
        if not quiet:
            console.print(f"[bold]{sc.name}[/]: running {b}")
        prog = IterationPrinter(console, quiet, b)
        try:
            runs.append(run_backend(problem, b, prog))
        except KeyboardInterrupt:
            break
        prog.flush()
        if runs[-1].status == "interrupted":
            break
    if not runs:
        err_console.print("interrupted before any run finished; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED)
    raise typer.Exit(code=finish(verify_runs(problem, runs), problem, out, plots, fmt, None,
                                  asked))


def finish(v: Verified, problem: Any, out: Path, plots: bool, fmt: str,  # noqa: ANN401
           reference: Path | None, asked: Path | None) -> int:
    """Write the result file (with the executed verify cases), print its tables, notes and
    verdict, render the figures; the exit code (0 solved, 3 not)."""
    from kbplan.io.notes import outcome_line
    from kbplan.io.paths import clear_figures
    from kbplan.io.result import figures_dir, write_result, write_simulations

    result, sims = v.result, v.sims
    write_result(result, out)
    if any(sims.values()):
        write_simulations(out, [s for x in sims.values() for s in x])
    clear_figures(figures_dir(out))
    _print_outcome(v, problem)
    console.print(f"wrote {out}{kept_note(asked)}")
    if plots:
        _plot(v, problem, out, fmt, reference)
    console.print(outcome_line(v.ok, v.cases))
    return EXIT_OK if v.ok else EXIT_UNSOLVED


def _print_outcome(v: Verified, problem: Any) -> None:  # noqa: ANN401  (a Problem)
    """The summary table, the model error, each run's verify table and what it broke, and the
    verdict in words (kbplan/verdict.py)."""
    from kbplan.io.notes import model_error_line, model_error_warnings
    from kbplan.io.result import kept_pairs
    from kbplan.io.tables import reported_collisions, simulation_table, summary_table
    from kbplan.verdict import verdict

    result, sims = v.result, v.sims
    print_table(summary_table(result))
    line = model_error_line(result, problem.dt)
    if line is not None:
        console.print(line)
    for text in model_error_warnings(result, problem):
        console.print(f"[yellow]{escape(text)}[/]")
    for r in result.runs:
        for sm in sims.get(r.name) or []:
            if "diverged_at_s" in sm.metrics:
                console.print(f"[red]{r.name} executed {sm.name}: diverged at t = "
                              f"{sm.metrics['diverged_at_s']:.3f} s[/]")
        if sims.get(r.name):
            print_table(simulation_table(r, sims[r.name], result.obstacle_names,
                                         problem.scenario.bounds, kept_pairs(result)))
        for sm in sims.get(r.name) or []:
            for text in sm.violations:
                console.print(f"[yellow]{r.name} executed {sm.name}: {escape(text)}[/]")
    for r in result.runs:
        for text in r.violations:
            console.print(f"[yellow]{r.name}: {escape(text)}[/]")
        if r.status != "converged":
            console.print(f"[yellow]{r.name}: {r.status}: {escape(r.message)}[/]")
        for text in reported_collisions(result, r):
            console.print(f"{r.name}: {escape(text)}")
    for r in result.runs:
        vd = verdict(problem, r, sims.get(r.name, []))
        for text in vd.lines():
            console.print(escape(text) if vd.ok else f"[bold red]{escape(text)}[/]")


def _plot(v: Verified, problem: Any, out: Path, fmt: str,  # noqa: ANN401
          reference: Path | None) -> None:
    """The figures of the result and of each run's executed verify cases."""
    from kbplan.io.plots import plot_executed, plot_result
    from kbplan.io.result import figures_dir, read_result

    ref = read_result(reference) if reference else None
    files = plot_result(v.result, figures_dir(out), fmt=fmt, reference=ref)
    phi = problem.scenario.bounds.phi_max_deg
    files += [plot_executed(r, v.sims[r.name], figures_dir(out), fmt, phi)
              for r in v.result.runs if v.sims.get(r.name)]
    console.print(f"wrote {len(files)} figures to {figures_dir(out)}")
