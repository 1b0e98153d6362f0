"""The live iteration table of a solve: one row per shown iteration, chosen by iteration."""

from __future__ import annotations

from rich.console import Console
from rich.markup import escape


def shown(it: int) -> bool:
    """Iterations whose row the live table prints: 0-9, every 10th to 100, every 100th to
    1000, every 1000th after (the last row is always printed). By iteration, never by clock,
    so identical runs print identical rows."""
    return it < 10 or (it < 100 and it % 10 == 0) or (it < 1000 and it % 100 == 0) or \
        it % 1000 == 0


class IterationPrinter:
    """Prints the iteration table live on ``console`` (rows chosen by :func:`shown`); a row
    of dots stands for rows left out. Called with each iteration's log row (a backend's
    ``progress`` callback); :meth:`flush` prints the last row if it was left out."""

    COLS = {"iter": "iter", "cost": "cost", "cost_no_barrier": "cost (10)",
            "max_violation": "violation", "max_phi": "max|Phi|", "alpha": "alpha", "reg": "reg",
            "time_s": "time [s]"}

    def __init__(self, console: Console, quiet: bool = False, label: str = "") -> None:
        self.console = console
        self.quiet = quiet
        self.label = label
        self.header = False
        self.pending: dict | None = None
        self.last_iter: int | None = None

    def __call__(self, row: dict) -> None:
        if self.quiet:
            return
        if shown(int(row["iter"])):
            self._print(row)
        else:
            self.pending = row

    def _print(self, row: dict) -> None:
        con = self.console
        if not self.header:
            cols = [h for c, h in self.COLS.items() if c in row]
            if self.label:
                con.print(f"[bold]{escape(self.label)}[/]")
            con.print(" ".join(f"{c:>9}" for c in cols), style="bold", markup=False)
            self.header = True
        if self.last_iter is not None and int(row["iter"]) > self.last_iter + 1:
            con.print(f"{'...':>9}", markup=False)
        self.last_iter = int(row["iter"])
        vals = []
        for c in self.COLS:
            if c not in row:
                continue
            v = row[c]
            vals.append(f"{v:>9d}" if isinstance(v, int) else f"{v:>9.4g}")
        con.print(" ".join(vals), markup=False)
        self.pending = None

    def flush(self) -> None:
        if not self.quiet and self.pending is not None:
            self._print(self.pending)
