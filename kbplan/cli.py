"""The kbplan command line: a thin Typer + Rich shell over plain functions.

Exit codes: 0 solved (converged, every hard constraint met); 1 bad input (a one-line message per
problem, never a traceback); 2 usage error (Typer's); 3 the planner ran but did not converge or
the result violates a constraint (the result file is still written); 130 interrupted before any
result existed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from kbplan.errors import KbplanError, UsageError
from kbplan.io.tables import print_table as _print_table
from kbplan.version import __version__

if TYPE_CHECKING:
    from kbplan.io.result import Result

def _hide_flag_types() -> None:
    """Typer 0.29 prints a type (``<bool>``) beside every flag in --help; a flag takes no value,
    so it gets none (the help option included)."""
    try:
        from typer.core import TyperOption
    except ImportError:  # pragma: no cover - another Typer layout: nothing to hide
        return
    orig = getattr(TyperOption, "display_type_rich", None)
    if orig is None or getattr(orig, "_kbplan", False):
        return

    def display_type_rich(self, ctx):  # type: ignore[no-untyped-def]
        return None if getattr(self, "is_flag", False) else orig(self, ctx)

    display_type_rich._kbplan = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_hide_flag_types()

app = typer.Typer(
    add_completion=False, no_args_is_help=True, rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Trajectory planning for hydraulic knuckle boom cranes (DDP with a relaxed log "
         "barrier; Ipopt for comparison).",
)
# soft_wrap: a line of text is never broken at the terminal's (or a pipe's 80) columns; tables
# are laid out as wide as they need (print_table)
console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)

EXIT_OK, EXIT_INPUT, EXIT_USAGE, EXIT_UNSOLVED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def _fail(err: BaseException) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {escape(str(err))}", soft_wrap=True)
    return typer.Exit(code=EXIT_USAGE if isinstance(err, UsageError) else EXIT_INPUT)


def print_table(table: Table, con: Console | None = None) -> None:
    """Print a table whole (``kbplan.io.tables.print_table``) on ``con`` or stdout."""
    _print_table(table, con or console)


def _version(value: bool) -> None:
    if value:
        console.print(f"kbplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    pass


def _shown(it: int) -> bool:
    """Iterations whose row the live table prints: 0-9, every 10th to 100, every 100th to
    1000, every 1000th after (the last row is always printed). By iteration, never by clock,
    so identical runs print identical rows."""
    return it < 10 or (it < 100 and it % 10 == 0) or (it < 1000 and it % 100 == 0) or \
        it % 1000 == 0


class _Progress:
    """Prints the iteration table live (rows chosen by :func:`_shown`); a row of dots stands
    for rows left out."""

    COLS = {"iter": "iter", "cost": "cost", "cost_no_barrier": "cost (10)",
            "max_violation": "violation", "max_phi": "max|Phi|", "alpha": "alpha", "reg": "reg",
            "time_s": "time [s]"}

    def __init__(self, quiet: bool, label: str = "") -> None:
        self.quiet = quiet
        self.label = label
        self.header = False
        self.pending: dict | None = None
        self.last_iter: int | None = None

    def __call__(self, row: dict) -> None:
        if self.quiet:
            return
        if _shown(int(row["iter"])):
            self._print(row)
        else:
            self.pending = row

    def _print(self, row: dict) -> None:
        if not self.header:
            cols = [h for c, h in self.COLS.items() if c in row]
            if self.label:
                console.print(f"[bold]{escape(self.label)}[/]")
            console.print(" ".join(f"{c:>9}" for c in cols), style="bold", markup=False)
            self.header = True
        if self.last_iter is not None and int(row["iter"]) > self.last_iter + 1:
            console.print(f"{'...':>9}", markup=False)
        self.last_iter = int(row["iter"])
        vals = []
        for c in self.COLS:
            if c not in row:
                continue
            v = row[c]
            vals.append(f"{v:>9d}" if isinstance(v, int) else f"{v:>9.4g}")
        console.print(" ".join(vals), markup=False)
        self.pending = None

    def flush(self) -> None:
        if not self.quiet and self.pending is not None:
            self._print(self.pending)


def _kept_pairs(result: Result) -> dict[str, set[str]]:
    """Obstacle name -> the parts it is avoided by (from the stored scenario)."""
    from kbplan.io.result import kept_pairs

    return kept_pairs(result)


def _part_rows(result: Result) -> list[tuple[str, list[str]]]:
    """One row per crane part: its least verified clearance (coal, 10 ms) and the closest
    obstacle; '(reported)' where no obstacle is avoided by that part."""

    runs = [r for r in result.runs if r.clearance_parts is not None]
    if not runs:
        return []
    return _part_clearance_rows(_kept_pairs(result), runs[0].clearance_parts.parts,
                                [r.clearance_parts for r in result.runs])


def _part_cell(cp, part: str, kept: dict[str, set[str]] | None = None) -> str:
    """A part's least verified clearance and its closest obstacle, '-' when not verified;
    ', reported' beside an obstacle the part is not kept clear of (``kept``: obstacle ->
    parts kept clear of it)."""
    from kbplan.crane.collision import GROUND_EXEMPT

    if cp is None or cp.values.shape[2] == 0 or part not in cp.parts:
        return "-"
    j = cp.parts.index(part)
    mins = np.array([np.inf if (o == "ground" and part in GROUND_EXEMPT) else v
                     for o, v in zip(cp.obstacles, cp.min_per_pair()[j], strict=True)])
    if not np.isfinite(mins).any():
        return "-"
    i = int(np.nanargmin(mins))
    o = cp.obstacles[i]
    reported = kept is not None and part not in kept.get(o, set())
    return f"{mins[i]:.4f} ({o}{', reported' if reported else ''})"


def _part_clearance_rows(kept: dict[str, set[str]], parts: tuple[str, ...],
                         cps: list) -> list[tuple[str, list[str]]]:
    """One row per part (label, a cell per verified clearance in ``cps``), '(reported)' where
    no obstacle is avoided by that part."""
    rows = []
    for part in parts:
        avoided = any(part in v for v in kept.values())
        label = part.replace("_", " ")  # table cells wrap at spaces
        rows.append((f"min clearance {label} [m]{'' if avoided else ' (reported)'}",
                     [_part_cell(cp, part, kept if avoided else None) for cp in cps]))
    return rows


def _reported_collisions(result: Result, run) -> list[str]:
    """Parts that enter an obstacle they are not kept from (no violation, but worth saying;
    not the column's foot in the ground it stands on)."""
    from kbplan.crane.collision import GROUND_EXEMPT

    cp = run.clearance_parts
    if cp is None:
        return []
    kept = _kept_pairs(result)
    out = []
    mins = cp.min_per_pair()
    for j, part in enumerate(cp.parts):
        for i, o in enumerate(cp.obstacles):
            if mins[j, i] < 0 and part not in kept.get(o, set()) and not (
                    o == "ground" and part in GROUND_EXEMPT):
                out.append(f"{o} (not avoided by the {part}): the {part} passes "
                           f"{-mins[j, i]:.3f} m inside it")
    return out


def _n_obstacles(sc) -> int:
    """Every obstacle of a scenario, of every shape, the ground included."""
    o = sc.obstacles
    return (len(o.spheres) + len(o.boxes) + len(o.cylinders) + len(o.half_spaces)
            + (o.ground is not None))


def _slew_cell(run) -> str:  # noqa: ANN001  (a Run)
    """The planned slew, signed (theta1 at the end minus at the start), and where it goes."""
    a, b = (float(np.degrees(run.x[i, 0])) for i in (0, -1))
    return f"{b - a:+.1f} ({a:.1f} -> {b:.1f})"


def summary_table(result: Result) -> Table:
    names = result.obstacle_names
    t = Table(title=f"kbplan: {result.scenario_name}", show_lines=False)
    t.add_column("metric")
    for r in result.runs:
        t.add_column(r.name, justify="right")
    rows: list[tuple[str, list[str]]] = [
        ("status", [r.status for r in result.runs]),
        ("iterations", [str(r.iterations) for r in result.runs]),
        ("setup time [s]", [f"{r.setup_time_s:.3f}" for r in result.runs]),
        ("solve time [s]", [f"{r.solve_time_s:.3f}" for r in result.runs]),
        ("cost (10), no barrier", [f"{r.cost:.6g}" for r in result.runs]),
        ("planned slew [deg]", [_slew_cell(r) for r in result.runs]),
    ]
    for i, n in enumerate(names):
        rows.append((f"min payload clearance {n} [m]",
                     [f"{r.clearance[:, i].min():.4f}" for r in result.runs]))
    rows += _part_rows(result)
    rows += [
        ("max |sway| [deg]", [f"{r.metrics['max_sway_deg']:.3f}" for r in result.runs]),
        ("final |sway| [deg]", [f"{r.metrics['final_sway_deg']:.3f}" for r in result.runs]),
        ("max ||Phi|| [m]", [f"{r.metrics['max_phi_m']:.3g}" for r in result.runs]),
        ("terminal error [m]", [f"{r.metrics['terminal_error_m']:.4f}" for r in result.runs]),
        ("hard constraints", ["met" if r.feasible else "VIOLATED" for r in result.runs]),
    ]
    if any("kkt_stationarity" in r.metrics for r in result.runs):  # kbplan.ocp.kkt
        def kkt(key: str) -> list[str]:
            return [f"{r.metrics[key]:.2e}" if key in r.metrics else "-" for r in result.runs]
        rows += [("KKT stationarity (rel.)", kkt("kkt_stationarity_rel")),
                 ("KKT complementarity", kkt("kkt_complementarity")),
                 ("KKT primal infeasibility", kkt("kkt_primal"))]
    for label, vals in rows:
        t.add_row(escape(label), *vals)
    return t


def _check_group_name(name: str) -> None:
    """``--name`` of a simulation or closed-loop group: letters, digits, _ . - (or empty: the
    default name)."""
    if name and not name.replace("_", "").replace(".", "").replace("-", "").isalnum():
        raise KbplanError(f"--name {name!r}: letters, digits, _ . - only")


#: the names a result file (HDF5) may have
RESULT_SUFFIXES = (".h5", ".hdf5")


def _check_result_name(out: Path) -> None:
    """A result file's name must say HDF5 (``--out plan.txt`` wrote an HDF5 file under a text
    file's name); a folder is left to ``check_writable``, whose error says what it is."""
    if out.suffix.lower() not in RESULT_SUFFIXES and not out.is_dir():
        raise UsageError(f"--out {out}: a result file is HDF5; give it a name ending in "
                         f"{' or '.join(RESULT_SUFFIXES)}")


def _result_destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """``_destination`` for a result file (``_check_result_name``)."""
    _check_result_name(out)
    return _destination(out, force)


def _destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """(where the result goes, the path asked for if that was taken and --force not given)."""
    from kbplan.io.result import check_writable, free_path

    if out.is_dir():
        check_writable(out)  # a folder is never a result file: the error says so
    dest = out if force else free_path(out)
    check_writable(dest)
    return dest, (out if dest != out else None)


def _file_destination(out: Path, force: bool) -> tuple[Path, Path | None]:
    """``_destination`` for a file that has no figure folder (a report, a figure): a taken
    name gets a counter, <stem>_2<suffix>, ... unless ``force``."""
    from kbplan.io.result import check_writable

    dest, n = out, 1
    while not force and dest.exists():
        n += 1
        dest = out.with_name(f"{out.stem}_{n}{out.suffix}")
    check_writable(dest)
    return dest, (out if dest != out else None)


def _clear_figures(folder: Path) -> None:
    """Remove the figures of an overwritten result (every figure format), so no stale figure
    stays beside the new ones. (matplotlib, which the figures module imports, only when
    there is such a folder: its import alone took longer than a whole plan.)"""
    if not folder.is_dir():
        return
    from kbplan.io.plots import FORMATS

    for f in folder.iterdir():
        if f.is_file() and f.suffix.lstrip(".") in FORMATS:
            f.unlink()


def _finish(result: Result, out: Path, plots: bool, fmt: str, reference: Path | None,
            asked: Path | None = None, problem: object = None,
            executed: dict[str, list] | None = None) -> int:
    from kbplan.io.result import figures_dir, read_result, write_result, write_simulations

    sims: dict[str, list] = {}
    if problem is not None:  # execution on the continuous crane: model error, verify cases
        from kbplan.planner import execute

        sims = execute(result, problem, executed)  # type: ignore[arg-type]
    write_result(result, out)
    if any(sims.values()):
        write_simulations(out, [s for v in sims.values() for s in v])
    _clear_figures(figures_dir(out))
    print_table(summary_table(result))
    if "model_error_max_m" in (result.runs[0].metrics if result.runs else {}):
        from kbplan.sim.verify import MODEL_ERROR_DT, model_error_step

        h = model_error_step(problem.dt) if problem is not None else MODEL_ERROR_DT
        at = f"at {1e3 * h:g} ms" if problem is not None else f"at <= {1e3 * h:g} ms"
        console.print("per-step model error (payload after one planning step against the "
                      f"continuous crane, RK4 {at}): " + ", ".join(
                          f"{r.name} max {1e3 * r.metrics['model_error_max_m']:.2f} mm"
                          for r in result.runs if "model_error_max_m" in r.metrics))
    for text in _model_error_warnings(result, problem):
        console.print(f"[yellow]{escape(text)}[/]")
    if problem is not None:
        for r in result.runs:
            if sims.get(r.name):
                for sm in sims[r.name]:
                    if "diverged_at_s" in sm.metrics:
                        console.print(f"[red]{r.name} executed {sm.name}: diverged at t = "
                                      f"{sm.metrics['diverged_at_s']:.3f} s[/]")
                print_table(simulation_table(r, sims[r.name], result.obstacle_names,
                                             problem.scenario.bounds, _kept_pairs(result)))
                for sm in sims[r.name]:
                    for v in sm.violations:
                        console.print(f"[yellow]{r.name} executed {sm.name}: {escape(v)}[/]")
    for r in result.runs:
        for v in r.violations:
            console.print(f"[yellow]{r.name}: {escape(v)}[/]")
        if r.status != "converged":
            console.print(f"[yellow]{r.name}: {r.status}: {escape(r.message)}[/]")
        for text in _reported_collisions(result, r):
            console.print(f"{r.name}: {escape(text)}")
    if problem is not None:  # in words a crane engineer acts on (kbplan/verdict.py)
        from kbplan.verdict import verdict

        for r in result.runs:
            v = verdict(problem, r, sims.get(r.name, []))
            for line in v.lines():
                console.print(escape(line) if v.ok else f"[bold red]{escape(line)}[/]")
    if asked is not None:
        console.print(f"wrote {out} ({asked} exists and is kept; --force overwrites)")
    else:
        console.print(f"wrote {out}")
    if plots:
        from kbplan.io.plots import plot_result

        ref = read_result(reference) if reference else None
        files = plot_result(result, figures_dir(out), fmt=fmt, reference=ref)
        if problem is not None:
            from kbplan.io.plots import plot_executed

            phi = problem.scenario.bounds.phi_max_deg  # type: ignore[attr-defined]
            files += [plot_executed(r, sims[r.name], figures_dir(out), fmt, phi)
                      for r in result.runs if sims.get(r.name)]
        console.print(f"wrote {len(files)} figures to {figures_dir(out)}")
    from kbplan.sim.verify import verified

    ok = all(verified(r, sims.get(r.name, [])) for r in result.runs)
    console.print(_verdict(ok, sum(len(v) for v in sims.values())))
    return EXIT_OK if ok else EXIT_UNSOLVED


def _verdict(ok: bool, cases: int) -> str:
    """The outcome in words: executable only when the plan holds and so does every executed
    verify case."""
    if ok and cases:
        return (f"[green]executable[/]: the plan keeps every hard constraint, and so does each "
                f"of the {cases} executed verify case(s) on the continuous crane")
    if ok:
        return "[green]solved[/]: the plan keeps every hard constraint (no verify case executed)"
    return ("[red]NOT executable[/]: the plan or an executed verify case breaks a hard "
            "constraint or did not converge (see above)")


def _model_error_warnings(result: Result, problem: object) -> list[str]:
    """A run whose per-step model error exceeds the clearance the plan keeps from its avoided
    obstacles (d_safe + margins.clearance_m): its executed motion may well not keep it."""
    sc = getattr(problem, "scenario", None)
    if sc is None or not any(o.avoided for o in getattr(problem, "obstacles", [])):
        return []
    keep = sc.obstacles.d_safe + sc.margins.clearance_m
    out = []
    for r in result.runs:
        err = r.metrics.get("model_error_max_m")
        if err is not None and err > keep:
            out.append(f"{r.name}: the per-step model error {1e3 * err:.2f} mm exceeds the "
                       f"clearance the plan keeps (d_safe {sc.obstacles.d_safe:g} m + "
                       f"margins.clearance_m {sc.margins.clearance_m:g} m = {1e3 * keep:.0f} mm)"
                       f": the crane may not execute it clear of the obstacles; plan with "
                       f"task.integrator rk4 (or a smaller task.dt)")
    return out


ScenarioArg = Annotated[Path, typer.Argument(
    help="A scenario YAML file; a result file (.h5), to replan its stored scenario; or the "
    "name of a shipped scenario (see kbplan scenarios).", show_default=False, metavar="SCENARIO")]
ResultArg = Annotated[Path, typer.Argument(help="Result file (.h5).", metavar="RESULT",
                                          show_default=False)]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE", help="Override a scenario field: key.path=value "
    "(repeatable).")]
OutOpt = Annotated[Path | None, typer.Option(
    "--out", metavar="FILE", help="Result file; default: results/NAME/BACKEND.h5 (NAME: the "
    "scenario's name).")]
def _force_opt(example: str, figures: bool = False) -> object:
    """``--force`` of a command whose output is named like ``example`` (``ddp.h5``)."""
    stem, _, ext = example.rpartition(".")
    return Annotated[bool, typer.Option(
        "--force", help="Overwrite an existing file" + (" (and remove its old figures)"
                                                        if figures else "")
        + f". Without it a taken name gets a counter: {stem}_2.{ext}, {stem}_3.{ext}, ...")]


ForceOpt = _force_opt("ddp.h5", figures=True)
CompareForceOpt = _force_opt("compare.h5", figures=True)
MpcForceOpt = _force_opt("mpc.h5", figures=True)
AnimateForceOpt = _force_opt("ddp.gif")
ExportForceOpt = _force_opt("ddp_100Hz.csv")
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots",
                                        help="Render the figures.")]
FmtOpt = Annotated[str, typer.Option("--format", metavar="FORMAT",
                                     help="Figure format: png, pdf or svg.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q",
                                        help="Print only the summary.")]
RefOpt = Annotated[Path | None, typer.Option(
    "--reference", metavar="FILE",
    help="Another result file whose cost history joins the cost figure.")]


RunOpt = Annotated[str | None, typer.Option(
    "--run", metavar="NAME", help="The run (group) to use; default: the first.")]


def _check_format(fmt: str) -> None:
    if fmt not in ("png", "pdf", "svg"):
        raise UsageError(f"--format {fmt!r}: allowed png, pdf, svg")


def _scenario_path(path: Path) -> Path:
    from kbplan.shipped import resolve_scenario

    return resolve_scenario(path)


def _warn_implausible(sc) -> None:  # noqa: ANN001  (a Scenario; imported lazily)
    """Print the warnings about values that are allowed but unlikely meant (units)."""
    from kbplan.ocp.plausible import plausibility_warnings

    for text in plausibility_warnings(sc):
        err_console.print(f"[yellow]warning:[/] {escape(text)}")


@app.command()
def solve(
    scenario: ScenarioArg,
    backend: Annotated[str, typer.Option(
        "--backend", "-b", metavar="BACKEND", help="ddp or ipopt, optionally with a variant: "
        "ddp:shrink, ipopt:dae_index1, ...")] = "ddp",
    out: OutOpt = None,
    force: ForceOpt = False,
    plots: PlotsOpt = True,
    fmt: FmtOpt = "png",
    set_: SetOpt = None,
    reference: RefOpt = None,
    quiet: QuietOpt = False,
    no_horizon_search: Annotated[bool, typer.Option(
        "--no-horizon-search", help="When the plan or a verify case fails, do not search the "
        "shortest horizon that verifies (searched by default).")] = False,
) -> None:
    """Plan one scenario with one backend; write the result file and figures."""
    from kbplan.io.result import make_result
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.solvers import check_backend, parse_backend

    try:
        _check_format(fmt)
        parse_backend(backend)
        sc = load_scenario(_scenario_path(scenario), set_ or [])
        _warn_implausible(sc)
        check_backend(sc, backend)
        out, asked = _result_destination(
            out or Path("results") / sc.name / f"{backend.replace(':', '_')}.h5", force)
        if reference is not None and not reference.is_file():
            raise KbplanError(f"--reference {reference}: no such file")
    except KbplanError as err:
        raise _fail(err) from None
    from kbplan import codegen
    from kbplan.planner import plan_run

    with codegen.background():  # a long compile holds up neither plan nor execution
        try:
            if not quiet:
                console.print(f"[bold]{sc.name}[/]: {backend}, N = {sc.task.N}, "
                              f"dt = {sc.task.dt} s, {_n_obstacles(sc)} obstacle(s)")
            if sc._horizon_auto:  # task.horizon: auto: plan at the shortest that verifies
                h = _horizon_search(sc, backend, quiet)
                sc = load_scenario(_scenario_path(scenario),
                                   [*(set_ or []), f"task.horizon={h!r}"])
            problem = build_problem(sc)
            prog = _Progress(quiet)
            planned = plan_run(problem, backend, prog)
            run, executed = planned.run, planned.executed
            for i, rd in enumerate(planned.rounds):
                console.print(f"robust ({sc.robust.method}): {escape(rd.describe(i))} "
                              f"({rd.time_s:.2f} s)")
            prog.flush()
        except KeyboardInterrupt:
            err_console.print("interrupted before the solver started; nothing written")
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
        code = _finish(make_result(problem, [run]), out, plots, fmt, reference, asked, problem,
                       executed)
        if (code == EXIT_UNSOLVED and not no_horizon_search and not sc._horizon_auto
                and run.status != "interrupted"):  # Ctrl-C stops, it starts nothing new
            try:  # a fixed horizon that fails: is a longer one executable?
                _horizon_search(sc, backend, quiet, failed=sc.task.horizon)
            except KeyboardInterrupt:
                raise typer.Exit(code=EXIT_INTERRUPTED) from None
    raise typer.Exit(code=code)


def _horizon_search(sc, backend: str, quiet: bool, failed: float | None = None) -> float:  # noqa: ANN001
    """Search the shortest horizon that verifies (kbplan/horizon.py), print it; the horizon
    to plan at (the shortest found, else the longest tried)."""
    from kbplan.horizon import search_horizon

    what = "auto" if failed is None else f"{failed:g} s is not executable"
    console.print(f"task.horizon: {what}; searching the shortest horizon whose plan verifies")
    found = search_horizon(sc, backend, failed=failed, max_trials=12 if failed is None else 8,
                           log=(lambda t: None) if quiet else console.print)
    for line in found.lines():
        console.print(line)
    return found.best if found.best is not None else found.trials[-1].horizon_s


@app.command()
def compare(
    backends: Annotated[list[str], typer.Argument(
        help="Backends to run, e.g. ddp ipopt ipopt:dae_index1 ddp:shrink.", metavar="BACKEND...",
        show_default=False)],
    scenario: Annotated[Path | None, typer.Option(
        "--scenario", "-s", metavar="SCENARIO", show_default=False,
        help="A scenario file, result file or shipped scenario's name; default: the paper's "
        "Sec. 4.3 comparison (paper_ipopt_comparison, shipped with kbplan).")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="Result file; default: results/NAME/compare.h5.")] = None,
    force: CompareForceOpt = False,
    plots: PlotsOpt = True,
    fmt: FmtOpt = "png",
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Run several backends on the same problem; one result file with a group per run."""
    from kbplan.io.result import make_result
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.shipped import COMPARISON_SCENARIO
    from kbplan.solvers import check_backend, parse_backend, run_backend

    try:
        _check_format(fmt)
        for b in backends:
            parse_backend(b)
        sc = load_scenario(_scenario_path(scenario or Path(COMPARISON_SCENARIO)), set_ or [])
        for b in backends:  # every backend refused before the first one runs
            check_backend(sc, b)
        out, asked = _result_destination(out or Path("results") / sc.name / "compare.h5", force)
    except KbplanError as err:
        raise _fail(err) from None
    runs = []
    problem = build_problem(sc)
    for b in backends:
        if not quiet:
            console.print(f"[bold]{sc.name}[/]: running {b}")
        prog = _Progress(quiet, b)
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
    raise typer.Exit(code=_finish(make_result(problem, runs), out, plots, fmt, None, asked,
                                   problem))


def simulation_table(run: object, sims: list, obstacle_names: list[str],
                     bounds: object, kept: dict[str, set[str]] | None = None) -> Table:
    """Planned against executed figures of one run and its simulations; ``kept``: obstacle
    name -> the parts avoiding it (for the '(reported)' marks of the per-part rows)."""
    from kbplan.crane import symbolic as sym
    from kbplan.ocp.problem import BOUNDED_STATES

    t = Table(title=f"{run.name}: planned vs executed on the continuous crane")
    t.add_column("metric")
    t.add_column("plan", justify="right")
    for s in sims:
        t.add_column(s.name, justify="right")

    def fmt(v: float, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    pm, rows = run.metrics, []
    rows.append(("off the plan, max [m]", "0", [fmt(s.metrics["deviation_max_m"], ".4f")
                                               for s in sims]))
    rows.append(("terminal error [m]", fmt(pm.get("terminal_error_m"), ".4f"),
                 [fmt(s.metrics["terminal_error_m"], ".4f") for s in sims]))
    rows.append(("max |sway| [deg]", fmt(pm.get("max_sway_deg"), ".3f"),
                 [fmt(s.metrics["max_sway_deg"], ".3f") for s in sims]))
    rows.append(("final |sway| [deg]", fmt(pm.get("final_sway_deg"), ".3f"),
                 [fmt(s.metrics.get("final_sway_deg"), ".3f") for s in sims]))
    for i, n in enumerate(obstacle_names):
        key = f"min_clearance_{i + 1}_m"
        rows.append((f"min clearance {n} [m] (payload)", fmt(pm.get(key), ".4f"),
                     [fmt(s.metrics.get(key), ".4f") for s in sims]))
    cps = [getattr(run, "clearance_parts", None)] + [getattr(s, "clearance_parts", None)
                                                      for s in sims]
    parts = next((cp.parts for cp in cps if cp is not None), ())
    for label, cells in _part_clearance_rows(kept or {}, parts, cps):
        rows.append((label, cells[0], cells[1:]))
    for name in ("d4", "d6", "d8"):
        i = BOUNDED_STATES[name]
        lo, hi = getattr(bounds, name)
        rows.append((f"{name} range [m] ({lo:g}..{hi:g})",
                     f"{run.x[:, i].min():.3f}..{run.x[:, i].max():.3f}",
                     [f"{np.nanmin(s.x[:, i]):.3f}..{np.nanmax(s.x[:, i]):.3f}" for s in sims]))
    for j, name in enumerate(sym.U_NAMES):
        rows.append((f"max |{name}| [kN]", f"{np.abs(run.u[:, j]).max() / 1e3:.1f}",
                     [f"{np.nanmax(np.abs(s.u[:, j])) / 1e3:.1f}" for s in sims]))
        key = f"max_rate_{j}"
        if key in pm:
            rows.append((f"max |d{name}/dt| [kN/s]", f"{pm[key] / 1e3:.1f}",
                         [fmt(s.metrics.get(key, float("nan")) / 1e3, ".1f") for s in sims]))
    rows.append(("saturated samples", "-",
                 [f"{100 * s.metrics['saturated_fraction']:.1f} %" for s in sims]))
    rows.append(("max ||Phi|| [m]", fmt(pm.get("max_phi_m"), ".3g"),
                 [fmt(s.metrics["max_phi_m"], ".3g") for s in sims]))
    rows.append(("hard constraints", "met" if run.feasible else "VIOLATED",
                 ["met" if s.feasible else "VIOLATED" for s in sims]))
    diverged = ["diverged_at_s" in s.metrics for s in sims]
    for n, (label, plan, vals) in enumerate(rows):
        if n < len(rows) - 1:  # a diverged motion's figures are meaningless; its verdict stays
            vals = ["diverged" if d else v for v, d in zip(vals, diverged, strict=True)]
        t.add_row(escape(label), plan, *vals)
    return t


@app.command()
def simulate(
    result: ResultArg,
    run: RunOpt = None,
    feedback: Annotated[str, typer.Option(
        "--feedback", metavar="LAW", help="track (TV-LQR with tracking weights: the law the "
        "verify cases use), gains (the plan's gains; TV-LQR for plans without), lqr (TV-LQR "
        "gains about the plan) or none (open loop).")] = "track",
    mass_scale: Annotated[float, typer.Option("--mass-scale", metavar="F",
        help="Payload mass x F.")] = 1.0,
    cable_scale: Annotated[float, typer.Option("--cable-scale", metavar="F",
        help="Cable length x F.")]
    = 1.0,
    delay: Annotated[float, typer.Option("--delay", metavar="S", help="Control delay, s.")] = 0.0,
    predict: Annotated[bool, typer.Option(
        "--predict/--no-predict", help="With a delay: feed back the state predicted one "
        "delay ahead (nominal model) and send the plan one delay early.")] = False,
    dt: Annotated[float, typer.Option("--dt", metavar="S",
        help="RK4 step of the plant, s.")] = 1e-3,
    saturate: Annotated[bool, typer.Option(
        "--saturate/--no-saturate", help="Clip the applied forces to the bounds.")] = True,
    name: Annotated[str | None, typer.Option(
        "--name", metavar="NAME",
            help="Group name under simulations/ (default from the settings).")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="Write a copy of the result file with the simulation "
        "here (default: add it to RESULT).")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace a simulation group of the same name. Without it the new "
        "one gets a counter: track_mass1.1_2, ...")] = False,
) -> None:
    """Execute a stored plan on the continuous crane (RK4 at --dt on the Baumgarte ODE).

    Exit 0 when the executed motion keeps every hard constraint, 3 when it does not."""
    from kbplan.io.result import (
        check_writable,
        read_result,
        read_simulations,
        write_simulations,
    )
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.sim import SimSettings
    from kbplan.sim import simulate as run_simulation

    try:
        res = read_result(result)
        if run is None:
            r = res.runs[0]
        else:
            try:
                r = res.run(run)
            except KeyError:
                raise KbplanError(f"--run {run!r}: no such run in {result}; runs: "
                                  + ", ".join(x.name for x in res.runs)) from None
        settings = SimSettings(feedback=feedback.strip().lower(), mass_scale=mass_scale,
                               cable_scale=cable_scale, delay_s=delay, dt=dt, saturate=saturate,
                               predict=predict, name=name or "")
        settings.validate()
        _check_group_name(settings.name)
        if out is not None:
            _check_result_name(out)
        check_writable(out or result)
        sc = loads_scenario(res.scenario_yaml, str(result))
        problem = build_problem(sc)
        sim = run_simulation(r, problem, settings)
    except KbplanError as err:
        raise _fail(err) from None
    except KeyboardInterrupt:
        err_console.print("interrupted; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    if not force:  # a group of the same name is kept: this one gets a counter
        taken = set(read_simulations(out if out is not None and out.exists() else result,
                                     r.name))
        base, n = sim.name, 1
        while sim.name in taken:
            n += 1
            sim.name = f"{base}_{n}"
    dest = write_simulations(result, [sim], out)
    if "diverged_at_s" in sim.metrics:  # first: the figures below are those of a blow-up
        console.print(f"[red]{sim.name}: diverged at t = {sim.metrics['diverged_at_s']:.3f} s[/]")
    print_table(simulation_table(r, [sim], res.obstacle_names, sc.bounds, _kept_pairs(res)))
    for v in sim.violations:
        console.print(f"[yellow]{sim.name}: {escape(v)}[/]")
    console.print(f"{sim.name}: feedback {sim.gains_source}, hold {sim.hold}, "
                  f"{len(sim.t) - 1} RK4 steps of {settings.dt:g} s in {sim.wall_time_s:.2f} s")
    note = f" ({base} exists and is kept; --force replaces it)" if not force and n > 1 else ""
    console.print(f"wrote {dest}:/{r.name}/simulations/{sim.name}{note}")
    console.print("[green]executed[/]: the motion keeps every hard constraint" if sim.feasible
                  else "[red]NOT executable[/] under these settings: the executed motion breaks "
                  "a hard constraint")
    raise typer.Exit(code=EXIT_OK if sim.feasible else EXIT_UNSOLVED)


def mpc_table(m) -> Table:  # noqa: ANN001  (an MPCRun; kbplan.sim is imported lazily)
    """The closed loop's figures beside the offline plan's."""
    t = Table(title=f"{m.name}: closed loop on the continuous crane")
    t.add_column("metric")
    t.add_column("offline plan", justify="right")
    t.add_column("executed", justify="right")
    pm, sm = m.offline.metrics, m.sim.metrics
    rows = [("terminal error [m]", pm.get("terminal_error_m"), sm["terminal_error_m"], ".4f"),
            ("max |sway| [deg]", pm.get("max_sway_deg"), sm["max_sway_deg"], ".3f"),
            ("off the plan, max [m]", 0.0, sm["deviation_max_m"], ".4f")]
    # the closed loop's obstacles are the scenario's and the disturbance spheres (before the
    # ground): the plan's figures are found by name, not by position
    cp = getattr(m.offline, "clearance_parts", None)
    planned = list(cp.obstacles) if cp is not None else []
    for i, n in enumerate(m.obstacle_names):
        key = f"min_clearance_{planned.index(n) + 1}_m" if n in planned else None
        rows.append((f"min clearance {n} [m] (payload)", pm.get(key) if key else None,
                     sm.get(f"min_clearance_{i + 1}_m"), ".4f"))
    from kbplan.crane.collision import PART_NAMES

    for part in PART_NAMES:  # every part's least verified clearance from any obstacle
        key = f"min_clearance_{part}_m"
        if key in pm or key in sm:
            rows.append((f"min clearance {part.replace('_', ' ')} [m]", pm.get(key),
                         sm.get(key), ".4f"))
    diverged = "diverged_at_s" in sm
    for label, a, b, spec in rows:
        t.add_row(escape(label), "-" if a is None else format(a, spec),
                  "diverged" if diverged else "-" if b is None else format(b, spec))
    tm = m.timing()
    t.add_row("solve time per cycle, median / p99 / max [ms]",
              f"offline {1e3 * m.offline.solve_time_s:.1f} (whole plan)",
              f"{1e3 * tm['solve_time_median_s']:.2f} / {1e3 * tm['solve_time_p99_s']:.2f} / "
              f"{1e3 * tm['solve_time_max_s']:.2f}")
    t.add_row("overruns (solve time > period)", "-",
              f"{int(tm['overruns'])} of {int(tm['cycles'])} (period {m.settings.period:g} s)")
    t.add_row("iterations per cycle, mean", "-", f"{tm['iterations_mean']:.2f}")
    t.add_row("hard constraints", "met" if m.offline.feasible else "VIOLATED",
              "met" if m.sim.feasible else "VIOLATED")
    return t


@app.command()
def mpc(
    scenario: ScenarioArg,
    period: Annotated[float, typer.Option("--period", metavar="S",
        help="Replanning period, s (a whole "
                                          "multiple of the scenario's dt).")] = 0.1,
    mode: Annotated[str, typer.Option(
        "--mode", metavar="MODE",
            help="rti (one DDP iteration per cycle) or converge (iterate to tol within "
        "--budget).")] = "rti",
    horizon: Annotated[str, typer.Option(
        "--horizon", metavar="HORIZON",
            help="shrink (to the scenario's end time) or recede (N nodes from "
        "now).")] = "shrink",
    budget: Annotated[float | None, typer.Option(
        "--budget", metavar="S",
            help="converge: time budget per cycle, s (default 0.8 x period).")] = None,
    mass_scale: Annotated[float, typer.Option("--mass-scale", metavar="F",
        help="Payload mass x F.")] = 1.0,
    cable_scale: Annotated[float, typer.Option("--cable-scale", metavar="F",
        help="Cable length x F.")]
    = 1.0,
    delay: Annotated[float, typer.Option("--delay", metavar="S",
        help="Control delay, s (the controller "
                                         "plans from the state predicted one delay "
                                         "ahead).")] = 0.0,
    disturbance: Annotated[list[str] | None, typer.Option(
        "--disturbance", metavar="SPEC", help="gust:t=S,duration=S,force=FX/FY/FZ or "
        "sphere:center=X/Y/Z,radius=R[,velocity=VX/VY/VZ,moves_at=S,stops_at=S,appears_at=S,"
        "name=N,replaces=OBSTACLE] (repeatable).")] = None,
    noise: Annotated[str | None, typer.Option(
        "--noise", metavar="q=STD,qd=STD", help="Gaussian measurement noise on q and q' "
        "(seeded).")] = None,
    seed: Annotated[int, typer.Option("--seed", metavar="N",
        help="Seed of the measurement noise.")] = 0,
    sway_margin: Annotated[float, typer.Option(
        "--sway-margin", metavar="DEG",
            help="The planner keeps the sway this far inside the scenario's "
        "planning bound (phi_max_deg - margins.sway_deg), deg (the bound holds between the "
        "nodes too).")] = 0.5,
    clearance_margin: Annotated[float, typer.Option(
        "--clearance-margin", metavar="M",
            help="The planner keeps this much more than d_safe, m.")] = 0.0,
    estimate_mass: Annotated[bool, typer.Option(
        "--estimate-mass/--no-estimate-mass", help="Estimate the payload mass online from the "
        "measured motion and plan with it.")] = True,
    estimate_cable: Annotated[bool, typer.Option(
        "--estimate-cable/--no-estimate-cable", help="Estimate the cable length online too "
        "(from the sway) and plan to the goal's rest state for it.")] = False,
    recover: Annotated[bool, typer.Option(
        "--recover/--no-recover", help="rti: a cycle whose plan leaves the planned bounds "
        "(worst row violation above 0.1) iterates on within the budget.")] = True,
    substeps: Annotated[int | None, typer.Option(
        "--substeps", metavar="N",
            help="Integrator steps per plan interval of the controller's model "
        "(default the scenario's task.substeps).")] = None,
    fine_nodes: Annotated[int, typer.Option(
        "--fine-nodes", metavar="N",
            help="Horizons of at most this many nodes (the shrinking horizon's "
        "last cycles) are planned on a finer model; 0: never.")] = 10,
    fine_substeps: Annotated[int | None, typer.Option(
        "--fine-substeps", metavar="N",
            help="Integrator steps per interval of that finer model (default "
        "twice the controller's).")] = None,
    predict: Annotated[float | None, typer.Option(
        "--predict", metavar="S",
            help="A seen moving sphere is predicted along its velocity this long, "
        "s, then held (default: over the whole horizon).")] = None,
    replan_cycles: Annotated[int, typer.Option(
        "--replan-cycles", metavar="N",
            help="Cycles of multi-start replanning (detours, a fallback to "
        "rest) after a sphere appears or changes its motion; 0: none.")] = 5,
    name: Annotated[str | None, typer.Option(
        "--name", metavar="NAME",
            help="Group name under mpc/ (default from the settings).")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="Result file; default: results/NAME/mpc.h5.")] = None,
    force: MpcForceOpt = False,
    plots: PlotsOpt = True,
    fmt: FmtOpt = "png",
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Replan with DDP every period on the continuous crane (closed loop) after an offline
    plan; write both (the closed loop under /ddp/mpc/NAME) and the figures.

    Exit 0 when the executed motion keeps every hard constraint and no cycle overran, 3 when
    not."""
    from kbplan.io.result import figures_dir, make_result, write_mpc
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import load_scenario
    from kbplan.sim.mpc import Gust, MPCSettings, parse_disturbance, parse_noise, run_mpc
    from kbplan.solvers import run_backend

    try:
        _check_format(fmt)
        sc = load_scenario(_scenario_path(scenario), set_ or [])
        _warn_implausible(sc)
        dist = [parse_disturbance(d) for d in disturbance or []]
        nq, nqd = parse_noise(noise) if noise else (0.0, 0.0)
        settings = MPCSettings(
            period=period, mode=mode.strip().lower(), horizon=horizon.strip().lower(),
            budget_s=budget, mass_scale=mass_scale, cable_scale=cable_scale, delay_s=delay,
            gusts=[d for d in dist if isinstance(d, Gust)],
            spheres=[d for d in dist if not isinstance(d, Gust)], noise_q=nq, noise_qd=nqd,
            seed=seed, sway_margin_deg=sway_margin, clearance_margin_m=clearance_margin,
            estimate_mass=estimate_mass, estimate_cable=estimate_cable, recover=recover,
            substeps=substeps,
            fine_nodes=fine_nodes,
            fine_substeps=fine_substeps, predict_s=predict,
            replan_cycles=replan_cycles, name=name or "")
        settings.validate(sc.task.dt)
        _check_group_name(settings.name)
        out, asked = _result_destination(out or Path("results") / sc.name / "mpc.h5", force)
    except KbplanError as err:
        raise _fail(err) from None
    try:
        problem = build_problem(sc)
        if not quiet:
            console.print(f"[bold]{sc.name}[/]: offline DDP plan, N = {sc.task.N}, "
                          f"dt = {sc.task.dt} s")
        offline = run_backend(problem, "ddp", _Progress(True))
        offline.name = "ddp"
        if not quiet:
            console.print(f"offline plan: {offline.status}, {offline.iterations} iterations, "
                          f"{offline.solve_time_s:.3f} s; closed loop: {settings.mode}, "
                          f"period {settings.period:g} s, horizon {settings.horizon}")

        def progress(c: int, n: int) -> None:
            if not quiet and (c % 10 == 0 or c == n):
                console.print(f"  cycle {c}/{n}")

        m = run_mpc(problem, offline, settings, progress=progress)
    except KbplanError as err:
        raise _fail(err) from None
    except KeyboardInterrupt:
        err_console.print("interrupted; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    dest = write_mpc(out, make_result(problem, [offline]), m)
    _clear_figures(figures_dir(dest))
    if "diverged_at_s" in m.sim.metrics:  # first: the figures below are those of a blow-up
        console.print(f"[red]{m.name}: diverged at t = {m.sim.metrics['diverged_at_s']:.3f} s[/]")
    print_table(mpc_table(m))
    for v in m.sim.violations:
        console.print(f"[yellow]{m.name}: {escape(v)}[/]")
    hold, unsafe = (int(m.sim.metrics.get(f"{k}_cycles", 0)) for k in ("hold", "unsafe"))
    if hold or unsafe:
        console.print(f"[yellow]{m.name}: no safe plan to the goal in {hold + unsafe} "
                      f"cycle(s): {hold} came to rest instead, {unsafe} found no plan that "
                      "keeps every bound (the least violating was sent)[/]")
    if m.overruns:  # exit 3 even when every constraint held: say so
        console.print(f"[yellow]{m.name}: {m.overruns} of {len(m.cycles)} cycle(s) overran "
                      f"the period of {settings.period:g} s (the previous plan's next control "
                      "was sent)[/]")
    where = f"{dest}:/{offline.name}/mpc/{m.name}"
    console.print(f"wrote {where}" + (f" ({asked} exists and is kept; --force overwrites)"
                                      if asked else ""))
    if plots:
        from kbplan.io.plots import plot_mpc

        files = plot_mpc(figures_dir(dest), fmt, offline=offline, t=m.sim.t,
                         payload=m.sim.payload, x=m.sim.x,
                         cycle_t=np.array([c.t for c in m.cycles]),
                         solve_time_s=m.solve_times,
                         overrun=np.array([c.overrun for c in m.cycles]),
                         period=settings.period, label=settings.mode)
        console.print(f"wrote {len(files)} figures to {figures_dir(dest)}")
    ok = m.sim.feasible and m.overruns == 0
    raise typer.Exit(code=EXIT_OK if ok else EXIT_UNSOLVED)


@app.command()
def plot(
    result: ResultArg,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FOLDER", help="Folder for the figures; default: RESULT's "
        "<stem>_figures beside it.")] = None,
    fmt: FmtOpt = "png",
    reference: RefOpt = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Overwrite figures already in the folder. Without it a folder holding "
        "any of them is kept and the figures go to <folder>_2, ...")] = False,
) -> None:
    """Render the figures of a result file."""
    from kbplan.io.plots import FIGURE_NAMES, plot_result
    from kbplan.io.result import figures_dir, read_result

    try:
        _check_format(fmt)
        res = read_result(result)
        ref = read_result(reference) if reference else None
    except KbplanError as err:
        raise _fail(err) from None
    asked = out or figures_dir(result)
    folder, n = asked, 1
    while not force and any((folder / f"{name}.{fmt}").exists() for name in FIGURE_NAMES):
        n += 1
        folder = asked.with_name(f"{asked.name}_{n}")
    files = plot_result(res, folder, fmt=fmt, reference=ref)
    for f in files:
        console.print(str(f))
    if folder != asked:
        console.print(f"{asked} holds figures and is kept (--force overwrites them)")


def _pick_run(res: Result, name: str | None):
    if name is None:
        return res.runs[0]
    try:
        return res.run(name)
    except KeyError:
        raise UsageError(f"--run {name!r}: not in this file; runs: "
                         + ", ".join(r.name for r in res.runs)) from None


@app.command()
def animate(
    result: ResultArg,
    run: RunOpt = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="FILE.gif (Pillow) or FILE.mp4 (needs ffmpeg); default: "
        "RESULT's <stem>.gif beside it (<stem>_<run>.gif for a run of another name).")] = None,
    fps: Annotated[float, typer.Option("--fps", metavar="N",
                                       help="Frames per second of plan time.")] = 10.0,
    force: AnimateForceOpt = False,
) -> None:
    """Animate a plan: the crane, cable, payload and obstacles in 3D and from above."""
    from rich.progress import Progress

    from kbplan.io.animate import animate as render
    from kbplan.io.result import read_result

    try:
        res = read_result(result)
        r = _pick_run(res, run)
        stem = result.stem if r.name == result.stem else f"{result.stem}_{r.name}"
        dest, asked = _file_destination(out or result.parent / f"{stem}.gif", force)
        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("rendering", total=None)
            path, n = render(res, r, dest, fps=fps, progress=lambda i, n: bar.update(
                task, completed=i + 1, total=n))
    except KbplanError as err:
        raise _fail(err) from None
    note = f" ({asked} exists and is kept; --force overwrites)" if asked else ""
    console.print(f"wrote {path}: {n} frames at {fps:g} fps{note}")


@app.command()
def export(
    result: ResultArg,
    rate: Annotated[float, typer.Option("--rate", metavar="HZ", help="Sample rate of the "
                                        "controller, Hz.")] = 100.0,
    run: RunOpt = None,
    fmt: Annotated[str, typer.Option("--format", metavar="FORMAT",
                                     help="csv or json.")] = "csv",
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="Default: RESULT's <stem>_<rate>Hz.<format> beside it "
        "(<stem>_<run>_<rate>Hz.<format> for a run of another name).")] = None,
    force: ExportForceOpt = False,
) -> None:
    """Export a plan for a controller: every joint and stroke with velocity and acceleration,
    payload, forces; resampled at --rate as the plan holds its controls."""
    from kbplan.io.export import FORMATS, export_table, write_table
    from kbplan.io.result import read_result

    try:
        if fmt not in FORMATS:
            raise UsageError(f"--format {fmt!r}: allowed {', '.join(FORMATS)}")
        res = read_result(result)
        r = _pick_run(res, run)
        stem = result.stem if r.name == result.stem else f"{result.stem}_{r.name}"
        dest, asked = _file_destination(out or result.parent / f"{stem}_{rate:g}Hz.{fmt}",
                                        force)
        table = export_table(res, r, rate)
        write_table(table, dest, fmt)
    except KbplanError as err:
        raise _fail(err) from None
    note = f" ({asked} exists and is kept; --force overwrites)" if asked else ""
    console.print(f"wrote {dest}: {len(table.data)} samples at {rate:g} Hz, "
                  f"{len(table.names)} columns (hold {table.meta['hold']}){note}")


@app.command()
def report(
    result: ResultArg,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="FILE.html; default: RESULT's <stem>.html beside "
        "it.")] = None,
    figures: Annotated[bool, typer.Option(
        "--figures/--no-figures", help="Embed the figures of kbplan plot too.")] = True,
    force: Annotated[bool, typer.Option(
        "--force", help="Overwrite an existing report. Without it a taken name gets a "
        "counter: ddp_2.html, ...")] = False,
) -> None:
    """Write one self-contained HTML page of a result to hand on (no network needed to open
    it): the scenario, the tables, an interactive 3D scene with a time slider, the executed
    motions beside the plan, the solver history and the figures (see docs/report.md)."""
    from kbplan.io.report import report_html, stored_simulations, write_report
    from kbplan.io.result import read_result

    try:
        res = read_result(result)
        if out is not None and out.suffix.lower() not in (".html", ".htm"):
            raise UsageError(f"--out {out}: the report is an HTML file; give it a name ending "
                             "in .html")
        dest, asked = _file_destination(out or result.with_suffix(".html"), force)
        sims = {r.name: stored_simulations(result, r.name) for r in res.runs}
        tables = [summary_table(res)]
        phi = None
        try:
            from kbplan.ocp.scenario import loads_scenario

            sc = loads_scenario(res.scenario_yaml, str(result))
            phi = sc.bounds.phi_max_deg
            tables += [simulation_table(r, sims[r.name], res.obstacle_names, sc.bounds,
                                        _kept_pairs(res)) for r in res.runs if sims[r.name]]
        except KbplanError:  # an old file whose scenario no longer loads: no verify table
            pass
        write_report(report_html(res, sims, tables, source=str(result), phi_max_deg=phi,
                                 figures=figures), dest)
    except KbplanError as err:
        raise _fail(err) from None
    note = f" ({asked} exists and is kept; --force overwrites)" if asked else ""
    console.print(f"wrote {dest}: {dest.stat().st_size / 1e6:.1f} MB, self-contained{note}")


@app.command()
def validate(
    scenarios: Annotated[list[Path], typer.Argument(help="Scenario files (or shipped names).",
                                                    metavar="SCENARIO...", show_default=False)],
    set_: SetOpt = None,
) -> None:
    """Check scenario files; every problem of every file is listed."""
    from kbplan.ocp.scenario import load_scenario

    bad = 0
    for path in scenarios:
        try:
            sc = load_scenario(_scenario_path(path), set_ or [])
        except UsageError as err:  # a malformed --set: the same for every file
            raise _fail(err) from None
        except KbplanError as err:
            bad += 1
            err_console.print(f"[red]invalid[/] {escape(str(err))}", soft_wrap=True)
            continue
        console.print(f"[green]ok[/] {escape(str(path))}: {sc.name}, N = {sc.task.N}, "
                      f"{_n_obstacles(sc)} obstacle(s)", soft_wrap=True)
        _warn_implausible(sc)
    raise typer.Exit(code=EXIT_INPUT if bad else EXIT_OK)


@app.command("scenarios")
def list_scenarios(
    folder: Annotated[Path | None, typer.Option(
        "--dir", metavar="FOLDER", help="List this folder instead (default: the shipped "
        "scenarios and those in ./scenarios).")] = None,
) -> None:
    """The shipped scenarios (usable by name from any folder) and those in ./scenarios."""
    from kbplan.ocp.scenario import load_scenario
    from kbplan.shipped import scenario_dir, shipped_scenarios

    if folder is not None:
        files = [(str(f), f) for f in sorted(folder.glob("*.yaml"))]
        if not files:
            raise _fail(KbplanError(f"{folder}: no scenario files (*.yaml)"))
    else:
        shipped = shipped_scenarios()
        seen = {f.resolve() for f in shipped}
        files = [(f.stem, f) for f in shipped]
        files += [(str(f), f) for f in sorted(Path("scenarios").glob("*.yaml"))
                  if f.resolve() not in seen]
        if not files:
            raise _fail(KbplanError(f"no scenario files (*.yaml) in {scenario_dir()} or "
                                    "./scenarios"))
    t = Table(show_header=True)
    for c in ("scenario", "N", "dt [s]", "obstacles", "description"):
        t.add_column(escape(c), no_wrap=c != "description", ratio=1 if c == "description"
                     else None)
    for label, f in files:
        try:
            sc = load_scenario(f)
        except KbplanError as err:
            t.add_row(escape(label), "", "", "",
                      "[red]invalid[/]: " + escape(str(err).splitlines()[0]))
            continue
        t.add_row(escape(label), str(sc.task.N), f"{sc.task.dt:g}",
                  f"{_n_obstacles(sc)}{'' if sc.obstacles.avoid else ' (reported)'}",
                  escape(" ".join(sc.description.split())))
    print_table(t)
    console.print("A shipped scenario can be given by name: kbplan solve paper_static_obstacles")


@app.command()
def regress(
    update: Annotated[bool, typer.Option("--update",
                                         help="Rewrite the baselines.")] = False,
    suite: Annotated[Path | None, typer.Option(
        "--suite", metavar="FILE", help="A suite file listing scenario files; default: "
        "./scenarios/suites/ci.yaml, else the shipped CI suite.")] = None,
    all_: Annotated[bool, typer.Option("--all",
                                       help="Every case, the slow ones too.")] = False,
    baselines: Annotated[Path | None, typer.Option(
        "--baselines", metavar="FOLDER", help="Baseline folder; default: ./results/baselines, "
        "else the one of the repository the suite is in.")] = None,
) -> None:
    """Run the regression suite against the stored baselines."""
    from kbplan.regress import run_regression

    try:
        ok = run_regression(suite=suite, include_slow=all_, update=update, baselines=baselines,
                            console=console)
    except KbplanError as err:
        raise _fail(err) from None
    raise typer.Exit(code=EXIT_OK if ok else EXIT_UNSOLVED)


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(
        help="Sweep YAML file, or a shipped sweep's name (goal_grid); the format: "
        "docs/sweeps.md, installed with kbplan as kbplan/docs/sweeps.md.",
        show_default=False, metavar="SWEEP")],
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar="ADDRESS", help="Address of a running Dask scheduler "
        "(tcp://host:8786); default: a local cluster on this machine.")] = None,
    workers: Annotated[int | None, typer.Option(
        "--workers", metavar="N", help="Local worker processes (default: one per core; 0: "
        "run the cases in this process).")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", help="Folder for table.csv, cases/ and summary.png (default "
        "results/sweeps/<sweep name>).")] = None,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Continue the sweep in --out (its table must exist); a rerun into "
        "the same folder skips finished cases too.")] = False,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", metavar="KEY=VALUE", help="Override a field of every case's scenario: "
        "key.path=value (repeatable; after the sweep file's own set).")] = None,
    quiet: QuietOpt = False,
) -> None:
    """Run a batch of cases (a grid or a seeded sample of one scenario) on Dask; one table row
    per case and backend. Exit 0 when every case has its row (failed cases included), 130 when
    interrupted (every finished case is kept)."""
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
        raise _fail(err) from None
    t = Table(title=f"kbplan sweep: {sw.name}")
    t.add_column("exit class")
    t.add_column("rows", justify="right")
    for cls, n in sorted(rep.by_class.items()):
        t.add_row(escape(cls), str(n))
    print_table(t)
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


def main() -> None:
    """Entry point of the ``kbplan`` console script."""
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover - outside any solve
        err_console.print("interrupted")
        raise SystemExit(EXIT_INTERRUPTED) from None


