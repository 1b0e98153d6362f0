"""The kbplan command line: a thin Typer + Rich shell over plain functions.

One module per group of commands (``plan``: solve, compare; ``execute``: simulate, mpc;
``files``: plot, animate, export, report; ``suite``: validate, scenarios, regress, sweep);
what they share is in ``_shell``. The tables and texts they print are in ``kbplan.io``
(``tables``, ``notes``, ``progress``), where outputs go in ``kbplan.io.paths``.

Exit codes: 0 solved (converged, every hard constraint met); 1 bad input (a one-line message per
problem, never a traceback); 2 usage error (Typer's); 3 the planner ran but did not converge or
the result violates a constraint (the result file is still written); 130 interrupted before any
result existed.
"""

from __future__ import annotations

from typing import Annotated

import typer

from kbplan.cli import execute, files, plan, suite
from kbplan.cli._shell import EXIT_INTERRUPTED, Command, Group, console, err_console
from kbplan.version import __version__

app = typer.Typer(
    cls=Group, add_completion=False, no_args_is_help=True, rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Trajectory planning for hydraulic knuckle boom cranes (DDP with a relaxed log "
         "barrier; Ipopt for comparison).",
)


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


for _fn, _name in ((plan.solve, None), (plan.compare, None), (execute.simulate, None),
                   (execute.mpc, None), (files.plot, None), (files.animate, None),
                   (files.export, None), (files.report, None), (suite.validate, None),
                   (suite.list_scenarios, "scenarios"), (suite.regress, None),
                   (suite.sweep, None)):
    app.command(_name, cls=Command)(_fn)


def main() -> None:
    """Entry point of the ``kbplan`` console script."""
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover - outside any solve
        err_console.print("interrupted")
        raise SystemExit(EXIT_INTERRUPTED) from None


__all__ = ["app", "main"]
