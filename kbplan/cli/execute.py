"""``kbplan simulate`` and ``kbplan mpc``: a plan executed on the continuous crane, open or
closed loop."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.markup import escape

from kbplan.cli._shell import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNSOLVED,
    FmtOpt,
    KbplanError,
    PlotsOpt,
    QuietOpt,
    ResultArg,
    RunOpt,
    ScenarioArg,
    SetOpt,
    check_format,
    console,
    err_console,
    fail,
    force_opt,
    kept_note,
    pick_run,
    print_table,
    scenario_path,
    warn_implausible,
)


def _opt(name: str, metavar: str, help: str) -> Any:  # noqa: A002, ANN401
    return typer.Option(name, metavar=metavar, help=help)


def _flag(decl: str, help: str) -> Any:  # noqa: A002, ANN401
    return typer.Option(decl, help=help)


MassOpt = Annotated[float, _opt("--mass-scale", "F", "Payload mass x F.")]
CableOpt = Annotated[float, _opt("--cable-scale", "F", "Cable length x F.")]
FeedbackOpt = Annotated[str, _opt(
    "--feedback", "LAW", "track (TV-LQR with tracking weights: the law the verify cases use), "
    "gains (the plan's gains; TV-LQR for plans without), lqr (TV-LQR gains about the plan) or "
    "none (open loop).")]
SimDelayOpt = Annotated[float, _opt("--delay", "S", "Control delay, s.")]
SimPredictOpt = Annotated[bool, _flag(
    "--predict/--no-predict", "With a delay: feed back the state predicted one delay ahead "
    "(nominal model) and send the plan one delay early.")]
DtOpt = Annotated[float, _opt("--dt", "S", "RK4 step of the plant, s.")]
SaturateOpt = Annotated[bool, _flag("--saturate/--no-saturate",
                                    "Clip the applied forces to the bounds.")]
SimNameOpt = Annotated[str | None, _opt(
    "--name", "NAME", "Group name under simulations/ (default from the settings).")]
SimOutOpt = Annotated[Path | None, _opt(
    "--out", "FILE", "Write a copy of the result file with the simulation here (default: add "
    "it to RESULT).")]
SimForceOpt = Annotated[bool, _flag(
    "--force", "Replace a simulation group of the same name. Without it the new one gets a "
    "counter: track_mass1.1_2, ...")]


def simulate(
    result: ResultArg,
    run: RunOpt = None,
    feedback: FeedbackOpt = "track",
    mass_scale: MassOpt = 1.0,
    cable_scale: CableOpt = 1.0,
    delay: SimDelayOpt = 0.0,
    predict: SimPredictOpt = False,
    dt: DtOpt = 1e-3,
    saturate: SaturateOpt = True,
    name: SimNameOpt = None,
    out: SimOutOpt = None,
    force: SimForceOpt = False,
) -> None:
    """Execute a stored plan on the continuous crane (RK4 at --dt on the Baumgarte ODE).

    Exit 0 when the executed motion keeps every hard constraint, 3 when it does not."""
    from kbplan.io.paths import check_group_name, check_result_name
    from kbplan.io.result import check_writable, read_result, write_simulations
    from kbplan.ocp.problem import build_problem
    from kbplan.ocp.scenario import loads_scenario
    from kbplan.sim import SimSettings
    from kbplan.sim import simulate as run_simulation

    try:
        res = read_result(result)
        r = pick_run(res, run, result)
        settings = SimSettings(feedback=feedback.strip().lower(), mass_scale=mass_scale,
                               cable_scale=cable_scale, delay_s=delay, dt=dt, saturate=saturate,
                               predict=predict, name=name or "")
        settings.validate()
        check_group_name(settings.name)
        if out is not None:
            check_result_name(out)
        check_writable(out or result)
        sc = loads_scenario(res.scenario_yaml, str(result))
        sim = run_simulation(r, build_problem(sc), settings)
    except KbplanError as err:
        raise fail(err) from None
    except KeyboardInterrupt:
        err_console.print("interrupted; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    base = sim.name
    if not force:  # a group of the same name is kept: this one gets a counter
        _free_name(sim, out if out is not None and out.exists() else result, r.name)
    dest = write_simulations(result, [sim], out)
    _print_simulation(res, r, sim, sc, settings.dt)
    note = f" ({base} exists and is kept; --force replaces it)" if sim.name != base else ""
    console.print(f"wrote {dest}:/{r.name}/simulations/{sim.name}{note}")
    console.print("[green]executed[/]: the motion keeps every hard constraint" if sim.feasible
                  else "[red]NOT executable[/] under these settings: the executed motion breaks "
                  "a hard constraint")
    raise typer.Exit(code=EXIT_OK if sim.feasible else EXIT_UNSOLVED)


def _free_name(sim: Any, path: Path, run_name: str) -> None:  # noqa: ANN401  (a Simulation)
    """Give ``sim`` the first name <name>_2, <name>_3, ... not taken in ``path``'s run."""
    from kbplan.io.result import read_simulations

    taken = set(read_simulations(path, run_name))
    base, n = sim.name, 1
    while sim.name in taken:
        n += 1
        sim.name = f"{base}_{n}"


def _print_simulation(res: Any, r: Any, sim: Any, sc: Any, dt: float) -> None:  # noqa: ANN401
    from kbplan.io.result import kept_pairs
    from kbplan.io.tables import simulation_table

    if "diverged_at_s" in sim.metrics:  # first: the figures below are those of a blow-up
        console.print(f"[red]{sim.name}: diverged at t = {sim.metrics['diverged_at_s']:.3f} s[/]")
    print_table(simulation_table(r, [sim], res.obstacle_names, sc.bounds, kept_pairs(res)))
    for v in sim.violations:
        console.print(f"[yellow]{sim.name}: {escape(v)}[/]")
    console.print(f"{sim.name}: feedback {sim.gains_source}, hold {sim.hold}, "
                  f"{len(sim.t) - 1} RK4 steps of {dt:g} s in {sim.wall_time_s:.2f} s")


PeriodOpt = Annotated[float, _opt(
    "--period", "S", "Replanning period, s (a whole multiple of the scenario's dt).")]
ModeOpt = Annotated[str, _opt(
    "--mode", "MODE", "rti (one DDP iteration per cycle) or converge (iterate to tol within "
    "--budget).")]
HorizonOpt = Annotated[str, _opt(
    "--horizon", "HORIZON", "shrink (to the scenario's end time) or recede (N nodes from "
    "now).")]
BudgetOpt = Annotated[float | None, _opt(
    "--budget", "S", "converge: time budget per cycle, s (default 0.8 x period).")]
MpcDelayOpt = Annotated[float, _opt(
    "--delay", "S", "Control delay, s (the controller plans from the state predicted one "
    "delay ahead).")]
DisturbanceOpt = Annotated[list[str] | None, _opt(
    "--disturbance", "SPEC", "gust:t=S,duration=S,force=FX/FY/FZ or "
    "sphere:center=X/Y/Z,radius=R[,velocity=VX/VY/VZ,moves_at=S,stops_at=S,appears_at=S,"
    "name=N,replaces=OBSTACLE] (repeatable).")]
NoiseOpt = Annotated[str | None, _opt(
    "--noise", "q=STD,qd=STD", "Gaussian measurement noise on q and q' (seeded).")]
SeedOpt = Annotated[int, _opt("--seed", "N", "Seed of the measurement noise.")]
SwayMarginOpt = Annotated[float, _opt(
    "--sway-margin", "DEG", "The planner keeps the sway this far inside the scenario's "
    "planning bound (phi_max_deg - margins.sway_deg), deg (the bound holds between the nodes "
    "too).")]
ClearanceMarginOpt = Annotated[float, _opt(
    "--clearance-margin", "M", "The planner keeps this much more than d_safe, m.")]
EstimateMassOpt = Annotated[bool, _flag(
    "--estimate-mass/--no-estimate-mass", "Estimate the payload mass online from the measured "
    "motion and plan with it.")]
EstimateCableOpt = Annotated[bool, _flag(
    "--estimate-cable/--no-estimate-cable", "Estimate the cable length online too (from the "
    "sway) and plan to the goal's rest state for it.")]
RecoverOpt = Annotated[bool, _flag(
    "--recover/--no-recover", "rti: a cycle whose plan leaves the planned bounds (worst row "
    "violation above 0.1) iterates on within the budget.")]
SubstepsOpt = Annotated[int | None, _opt(
    "--substeps", "N", "Integrator steps per plan interval of the controller's model (default "
    "the scenario's task.substeps).")]
FineNodesOpt = Annotated[int, _opt(
    "--fine-nodes", "N", "Horizons of at most this many nodes (the shrinking horizon's last "
    "cycles) are planned on a finer model; 0: never.")]
FineSubstepsOpt = Annotated[int | None, _opt(
    "--fine-substeps", "N", "Integrator steps per interval of that finer model (default twice "
    "the controller's).")]
PredictOpt = Annotated[float | None, _opt(
    "--predict", "S", "A seen moving sphere is predicted along its velocity this long, s, then "
    "held (default: over the whole horizon).")]
ReplanOpt = Annotated[int, _opt(
    "--replan-cycles", "N", "Cycles of multi-start replanning (detours, a fallback to rest) "
    "after a sphere appears or changes its motion; 0: none.")]
GoalOpt = Annotated[str, _opt(
    "--goal", "GOAL", "plan (the goal held with the offline plan's multipliers and penalty, "
    "when the scenario has the goal as a constraint) or soft (the terminal cost alone).")]
MpcNameOpt = Annotated[str | None, _opt(
    "--name", "NAME", "Group name under mpc/ (default from the settings).")]
MpcOutOpt = Annotated[Path | None, _opt(
    "--out", "FILE", "Result file; default: results/NAME/mpc.h5.")]


def mpc(
    scenario: ScenarioArg, period: PeriodOpt = 0.1, mode: ModeOpt = "rti",
    horizon: HorizonOpt = "shrink", budget: BudgetOpt = None, mass_scale: MassOpt = 1.0,
    cable_scale: CableOpt = 1.0, delay: MpcDelayOpt = 0.0,
    disturbance: DisturbanceOpt = None, noise: NoiseOpt = None, seed: SeedOpt = 0,
    sway_margin: SwayMarginOpt = 0.5, clearance_margin: ClearanceMarginOpt = 0.0,
    estimate_mass: EstimateMassOpt = True, estimate_cable: EstimateCableOpt = False,
    recover: RecoverOpt = True, substeps: SubstepsOpt = None, fine_nodes: FineNodesOpt = 10,
    fine_substeps: FineSubstepsOpt = None, predict: PredictOpt = None,
    replan_cycles: ReplanOpt = 5, goal: GoalOpt = "plan", name: MpcNameOpt = None,
    out: MpcOutOpt = None,
    force: force_opt("mpc.h5", figures=True) = False,  # type: ignore[valid-type]
    plots: PlotsOpt = True, fmt: FmtOpt = "png", set_: SetOpt = None, quiet: QuietOpt = False,
) -> None:
    """Replan with DDP every period on the continuous crane (closed loop) after an offline
    plan; write both (the closed loop under /ddp/mpc/NAME) and the figures.

    Exit 0 when the executed motion keeps every hard constraint and no cycle overran, 3 when
    not."""
    from kbplan.io.paths import check_group_name, result_destination
    from kbplan.ocp.scenario import load_scenario

    try:
        check_format(fmt)
        sc = load_scenario(scenario_path(scenario), set_ or [])
        warn_implausible(sc)
        settings = _mpc_settings(
            disturbance, noise, period=period, mode=mode.strip().lower(),
            horizon=horizon.strip().lower(), budget_s=budget, mass_scale=mass_scale,
            cable_scale=cable_scale, delay_s=delay, seed=seed, sway_margin_deg=sway_margin,
            clearance_margin_m=clearance_margin, estimate_mass=estimate_mass,
            estimate_cable=estimate_cable, recover=recover, substeps=substeps,
            fine_nodes=fine_nodes, fine_substeps=fine_substeps, predict_s=predict,
            replan_cycles=replan_cycles, goal=goal.strip().lower(), name=name or "")
        settings.validate(sc.task.dt)
        check_group_name(settings.name)
        out, asked = result_destination(out or Path("results") / sc.name / "mpc.h5", force)
    except KbplanError as err:
        raise fail(err) from None
    problem, offline, m = _run_mpc(sc, settings, quiet)
    _write_mpc(problem, offline, m, out, asked, plots, fmt)
    ok = m.sim.feasible and m.overruns == 0
    raise typer.Exit(code=EXIT_OK if ok else EXIT_UNSOLVED)


def _mpc_settings(disturbance: list[str] | None, noise: str | None,
                  **kw: Any) -> Any:  # noqa: ANN401  (an MPCSettings)
    """The closed loop's settings from the options: the disturbances and noise parsed."""
    from kbplan.sim.mpc import Gust, MPCSettings, parse_disturbance, parse_noise

    dist = [parse_disturbance(d) for d in disturbance or []]
    nq, nqd = parse_noise(noise) if noise else (0.0, 0.0)
    return MPCSettings(gusts=[d for d in dist if isinstance(d, Gust)],
                       spheres=[d for d in dist if not isinstance(d, Gust)], noise_q=nq,
                       noise_qd=nqd, **kw)


def _run_mpc(sc: Any, settings: Any, quiet: bool) -> tuple[Any, Any, Any]:  # noqa: ANN401
    """The offline DDP plan and the closed loop after it: (problem, offline run, MPCRun)."""
    from kbplan.io.progress import IterationPrinter
    from kbplan.ocp.problem import build_problem
    from kbplan.sim.mpc import run_mpc
    from kbplan.solvers import run_backend

    try:
        problem = build_problem(sc)
        if not quiet:
            console.print(f"[bold]{sc.name}[/]: offline DDP plan, N = {sc.task.N}, "
                          f"dt = {sc.task.dt} s")
        offline = run_backend(problem, "ddp", IterationPrinter(console, True))
        offline.name = "ddp"
        if not quiet:
            console.print(f"offline plan: {offline.status}, {offline.iterations} iterations, "
                          f"{offline.solve_time_s:.3f} s; closed loop: {settings.mode}, "
                          f"period {settings.period:g} s, horizon {settings.horizon}, "
                          f"goal {_goal_words(problem, settings.goal, offline)}")

        def progress(c: int, n: int) -> None:
            if not quiet and (c % 10 == 0 or c == n):
                console.print(f"  cycle {c}/{n}")

        m = run_mpc(problem, offline, settings, progress=progress)
    except KbplanError as err:
        raise fail(err) from None
    except KeyboardInterrupt:
        err_console.print("interrupted; nothing written")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    return problem, offline, m


def _goal_words(problem: Any, goal: str, offline: Any) -> str:  # noqa: ANN401
    """How the closed loop holds the goal, in words (``--goal``)."""
    from kbplan.sim.mpc.controller import holds_plan_goal

    if holds_plan_goal(problem, offline, goal):
        return f"held as the plan holds it (its multipliers, penalty {offline.goal_rho:.3g})"
    return "the terminal cost alone (soft)"


def _write_mpc(problem: Any, offline: Any, m: Any, out: Path,  # noqa: ANN401
               asked: Path | None, plots: bool, fmt: str) -> None:
    """Write the offline plan and the closed loop, print its table and notes, the figures."""
    from kbplan.io.paths import clear_figures
    from kbplan.io.result import figures_dir, make_result, write_mpc
    from kbplan.io.tables import mpc_table

    dest = write_mpc(out, make_result(problem, [offline]), m)
    clear_figures(figures_dir(dest))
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
                      f"the period of {m.settings.period:g} s (the previous plan's next "
                      "control was sent)[/]")
    console.print(f"wrote {dest}:/{offline.name}/mpc/{m.name}{kept_note(asked)}")
    if plots:
        from kbplan.io.plots import plot_mpc

        files = plot_mpc(figures_dir(dest), fmt, offline=offline, t=m.sim.t,
                         payload=m.sim.payload, x=m.sim.x,
                         cycle_t=np.array([c.t for c in m.cycles]),
                         solve_time_s=m.solve_times,
                         overrun=np.array([c.overrun for c in m.cycles]),
                         period=m.settings.period, label=m.settings.mode)
        console.print(f"wrote {len(files)} figures to {figures_dir(dest)}")
