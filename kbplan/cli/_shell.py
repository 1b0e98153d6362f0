"""What every command shares: the consoles, the exit codes, the error printer, the options
several commands take, and the help layout (a flag shows no type)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperCommand, TyperGroup

from kbplan.errors import KbplanError, UsageError
from kbplan.io.tables import print_table as _print_table

# soft_wrap: a line of text is never broken at the terminal's (or a pipe's 80) columns; tables
# are laid out as wide as they need (print_table)
console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)

EXIT_OK, EXIT_INPUT, EXIT_USAGE, EXIT_UNSOLVED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def fail(err: BaseException) -> typer.Exit:
    """Print ``err`` as one line on stderr; the Exit to raise (2 usage, 1 bad input)."""
    err_console.print(f"[bold red]error:[/] {escape(str(err))}", soft_wrap=True)
    return typer.Exit(code=EXIT_USAGE if isinstance(err, UsageError) else EXIT_INPUT)


def print_table(table: Any) -> None:
    """Print a table whole on stdout (``kbplan.io.tables.print_table``)."""
    _print_table(table, console)


def _hide_flag_types(params: list[Any]) -> list[Any]:
    """Typer prints a type (``<bool>``) beside every flag in --help; a flag takes no value, so
    it gets none (the help option included). Per parameter object, so Typer itself is left
    as it is."""
    for p in params:
        if getattr(p, "is_flag", False) and hasattr(p, "display_type_rich"):
            p.display_type_rich = lambda ctx: None  # noqa: ARG005
    return params


class Command(TyperCommand):
    """A kbplan command: Typer's, its flags shown without a type."""

    def get_params(self, ctx: Any) -> list[Any]:  # noqa: ANN401
        return _hide_flag_types(super().get_params(ctx))


class Group(TyperGroup):
    """The kbplan command group: Typer's, its flags shown without a type."""

    def get_params(self, ctx: Any) -> list[Any]:  # noqa: ANN401
        return _hide_flag_types(super().get_params(ctx))


def check_format(fmt: str) -> None:
    if fmt not in ("png", "pdf", "svg"):
        raise UsageError(f"--format {fmt!r}: allowed png, pdf, svg")


def scenario_path(path: Path) -> Path:
    """A scenario file, a result file or a shipped scenario's name, as a path."""
    from kbplan.shipped import resolve_scenario

    return resolve_scenario(path)


def warn_implausible(sc: Any) -> None:  # noqa: ANN401  (a Scenario; imported lazily)
    """Print the warnings about values that are allowed but unlikely meant (units)."""
    from kbplan.ocp.plausible import plausibility_warnings

    for text in plausibility_warnings(sc):
        err_console.print(f"[yellow]warning:[/] {escape(text)}")


def kept_note(asked: Path | None, what: str = "overwrites") -> str:
    """`` (<asked> exists and is kept; --force overwrites)`` when the output got a counter."""
    return f" ({asked} exists and is kept; --force {what})" if asked else ""


def pick_run(res: Any, name: str | None,  # noqa: ANN401  (a Result, its Run)
             path: Path | None = None) -> Any:  # noqa: ANN401
    """The run ``--run`` names in a result file (default: the first). An unknown name is a
    usage error; with ``path`` an input error naming the file (``kbplan simulate``)."""
    if name is None:
        return res.runs[0]
    try:
        return res.run(name)
    except KeyError:
        runs = ", ".join(r.name for r in res.runs)
        if path is not None:
            raise KbplanError(f"--run {name!r}: no such run in {path}; runs: {runs}") from None
        raise UsageError(f"--run {name!r}: not in this file; runs: {runs}") from None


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


def force_opt(example: str, figures: bool = False) -> object:
    """``--force`` of a command whose output is named like ``example`` (``ddp.h5``)."""
    stem, _, ext = example.rpartition(".")
    return Annotated[bool, typer.Option(
        "--force", help="Overwrite an existing file" + (" (and remove its old figures)"
                                                        if figures else "")
        + f". Without it a taken name gets a counter: {stem}_2.{ext}, {stem}_3.{ext}, ...")]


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

__all__ = ["EXIT_INPUT", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_UNSOLVED", "EXIT_USAGE",
           "Command", "FmtOpt", "Group", "KbplanError", "OutOpt", "PlotsOpt", "QuietOpt",
           "RefOpt", "ResultArg", "RunOpt", "ScenarioArg", "SetOpt", "UsageError",
           "check_format", "console", "err_console", "fail", "force_opt", "kept_note",
           "pick_run", "print_table", "scenario_path", "warn_implausible"]
