"""The lines printed beside a plan's tables: its per-step model error, when that error eats
the clearance the plan keeps, and the outcome in words (Rich markup)."""

from __future__ import annotations

from typing import Any


def model_error_line(result: Any, dt: float) -> str | None:  # noqa: ANN401  (a Result)
    """The runs' per-step model error (payload after one planning step of ``dt`` against the
    continuous crane), or None when no run has it."""
    if "model_error_max_m" not in (result.runs[0].metrics if result.runs else {}):
        return None
    from kbplan.sim.verify import model_error_step

    at = f"at {1e3 * model_error_step(dt):g} ms"
    return ("per-step model error (payload after one planning step against the continuous "
            f"crane, RK4 {at}): " + ", ".join(
                f"{r.name} max {1e3 * r.metrics['model_error_max_m']:.2f} mm"
                for r in result.runs if "model_error_max_m" in r.metrics))


def model_error_warnings(result: Any, problem: Any) -> list[str]:  # noqa: ANN401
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


def outcome_line(ok: bool, cases: int) -> str:
    """The outcome in words: executable only when the plan holds and so does every executed
    verify case."""
    if ok and cases:
        return (f"[green]executable[/]: the plan keeps every hard constraint, and so does each "
                f"of the {cases} executed verify case(s) on the continuous crane")
    if ok:
        return "[green]solved[/]: the plan keeps every hard constraint (no verify case executed)"
    return ("[red]NOT executable[/]: the plan or an executed verify case breaks a hard "
            "constraint or did not converge (see above)")
