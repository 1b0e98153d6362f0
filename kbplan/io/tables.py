"""The report tables of a result: the summary of its runs, a run planned against its executed
motions, a closed loop against its offline plan; and one printer that prints a table whole."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.measure import Measurement
from rich.table import Table

if TYPE_CHECKING:
    from kbplan.io.result import Result


def print_table(table: Table, con: Console) -> None:
    """Print a table without cutting a cell: as wide as its widest rows need, past the
    terminal's width if it must (rich would otherwise shrink columns and cut names)."""
    # measured without the terminal's limit (Measurement clamps to options.max_width)
    need = Measurement.get(con, con.options.update(max_width=10**4), table).maximum
    width = con.width
    con.width = max(width, need)  # print(width=...) cannot exceed the console's own width
    try:
        con.print(table)
    finally:
        con.width = width


def _kept(result: Result) -> dict[str, set[str]]:
    """Obstacle name -> the parts it is avoided by (from the stored scenario)."""
    from kbplan.io.result import kept_pairs

    return kept_pairs(result)


def _part_rows(result: Result) -> list[tuple[str, list[str]]]:
    """One row per crane part: its least verified clearance (coal, 10 ms) and the closest
    obstacle; '(reported)' where no obstacle is avoided by that part."""

    runs = [r for r in result.runs if r.clearance_parts is not None]
    if not runs:
        return []
    return _part_clearance_rows(_kept(result), runs[0].clearance_parts.parts,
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


def reported_collisions(result: Result, run) -> list[str]:
    """Parts that enter an obstacle they are not kept from (no violation, but worth saying;
    not the column's foot in the ground it stands on)."""
    from kbplan.crane.collision import GROUND_EXEMPT

    cp = run.clearance_parts
    if cp is None:
        return []
    kept = _kept(result)
    out = []
    mins = cp.min_per_pair()
    for j, part in enumerate(cp.parts):
        for i, o in enumerate(cp.obstacles):
            if mins[j, i] < 0 and part not in kept.get(o, set()) and not (
                    o == "ground" and part in GROUND_EXEMPT):
                out.append(f"{o} (not avoided by the {part}): the {part} passes "
                           f"{-mins[j, i]:.3f} m inside it")
    return out


def n_obstacles(sc) -> int:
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


def simulation_table(run: object, sims: list, obstacle_names: list[str],
                     bounds: object, kept: dict[str, set[str]] | None = None) -> Table:
    """Planned against executed figures of one run and its simulations; ``kept``: obstacle
    name -> the parts avoiding it (for the '(reported)' marks of the per-part rows)."""
    t = Table(title=f"{run.name}: planned vs executed on the continuous crane")
    t.add_column("metric")
    t.add_column("plan", justify="right")
    for s in sims:
        t.add_column(s.name, justify="right")
    rows = _simulation_rows(run, sims, obstacle_names, bounds, kept)
    diverged = ["diverged_at_s" in s.metrics for s in sims]
    for n, (label, plan, vals) in enumerate(rows):
        if n < len(rows) - 1:  # a diverged motion's figures are meaningless; its verdict stays
            vals = ["diverged" if d else v for v, d in zip(vals, diverged, strict=True)]
        t.add_row(escape(label), plan, *vals)
    return t


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _simulation_rows(run: object, sims: list, obstacle_names: list[str], bounds: object,
                     kept: dict[str, set[str]] | None) -> list[tuple[str, str, list[str]]]:
    """(label, the plan's cell, a cell per simulation) of :func:`simulation_table`; the
    verdict ("hard constraints") last."""
    from kbplan.crane import symbolic as sym
    from kbplan.ocp.problem import BOUNDED_STATES

    fmt = _fmt  # a cell: '-' for a figure the plan or motion lacks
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
    return rows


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


def sweep_table(name: str, by_class: dict[str, int]) -> Table:
    """A sweep's rows by exit class."""
    t = Table(title=f"kbplan sweep: {name}")
    t.add_column("exit class")
    t.add_column("rows", justify="right")
    for cls, n in sorted(by_class.items()):
        t.add_row(escape(cls), str(n))
    return t


def scenario_table(files: list[tuple[str, Path]]) -> Table:
    """One row per scenario file (label, path): N, dt, its obstacles and description, or why
    it does not load."""
    from kbplan.errors import KbplanError
    from kbplan.ocp.scenario import load_scenario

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
                  f"{n_obstacles(sc)}{'' if sc.obstacles.avoid else ' (reported)'}",
                  escape(" ".join(sc.description.split())))
    return t
