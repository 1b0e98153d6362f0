"""Mutation testing: does the test suite catch realistic single-line bugs? (`make mutation`)

Each mutant names a file, an exact snippet of its source and the replacement: one realistic
bug (a sign, a unit, a bound, a tolerance, an exit code, a validation rule). For every mutant
the script copies the repository into a scratch folder, applies the change there (never to the
working tree) and runs pytest on the copy (``-x``, the default markers minus the tests that
compare against the stored baselines, a timeout per mutant). A mutant whose snippet is no
longer in the file (the code moved on) is reported STALE, not skipped silently.

    python tools/mutation.py [--jobs 2] [--timeout 900] [--only ID ...] [--list]
                             [--tests TEST ...] [--full]

A mutant may name the tests that judge it (``tests``: files or pytest node ids, the direct
tests of the code it changes): only those run for it, so a mutant of generated code compiles
only what those tests build; the others run the whole suite (``FIRST`` files first, ``-x``).
``--full`` runs the whole suite for every mutant; ``--tests`` runs the given tests for every
mutant (triage: does this test catch these mutants?).

Prints a table (mutant, file, result, seconds) and the score; exits 1 if any mutant survived
or is stale, 2 if the unmutated suite fails in the scratch copy. Compiled libraries are shared
through ``KBPLAN_CACHE`` (the same content-keyed cache as everywhere), so only mutants that
change generated code compile anything.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTEST_ARGS = ["-x", "-q", "-p", "no:cacheprovider", "-m", "not slow and not baseline"]
#: test files run first (quick and direct: a mutant is usually caught within seconds); every
#: other test file follows in name order. test_problem (the cost and barrier by hand, no
#: solve) before test_ddp_rules, whose last tests solve to convergence: a broken barrier
#: made them iterate for minutes
FIRST = ["test_problem.py", "test_ddp_rules.py", "test_validation_rules.py",
         "test_architecture.py", "test_metrics.py", "test_exit_codes.py"]


def _test_files(copy: Path) -> list[str]:
    names = sorted(p.name for p in (copy / "tests").glob("test_*.py"))
    order = [n for n in FIRST if n in names] + [n for n in names if n not in FIRST]
    return [f"tests/{n}" for n in order]


def _selection(m: Mutant, copy: Path, override: list[str] | None, full: bool) -> list[str]:
    """The tests a mutant is judged on: --tests, else its own (unless --full), else all."""
    if override:
        return list(override)
    if m.tests and not full:
        return list(m.tests)
    return _test_files(copy)


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str  # exact snippet, must occur exactly once
    new: str
    why: str
    tests: tuple[str, ...] = ()  # the tests that judge it (default: the whole suite)


M = Mutant
MUTANTS: list[Mutant] = [
    # --- crane model ---------------------------------------------------------------------
    M("euler_B", "kbplan/crane/model.py",
      "xn, A, B = xs + dt * k, I20 + dt * kx, dt * ku",
      "xn, A, B = xs + dt * k, I20 + dt * kx, 0.5 * dt * ku",
      "Euler step Jacobian B off by a factor"),
    M("rk4_weights", "kbplan/crane/model.py",
      "xn = xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)",
      "xn = xs + dt / 6 * (k1 + 2 * k2 + k3 + 2 * k4)",
      "RK4 stage weights swapped"),
    # (the sign of Phi_q^T in the holding-force system is an equivalent mutant: lambda is
    # free and flips with it)
    M("holding_sign", "kbplan/crane/model.py",
      "sol, *_ = np.linalg.lstsq(A, -F, rcond=None)", "sol, *_ = np.linalg.lstsq(A, F, rcond=None)",
      "holding controls push with gravity instead of against it"),
    M("cylinder_length", "kbplan/crane/model.py",
      "d8 = float(np.hypot(*v) - c.outer_cylinder.length_closed)",
      "d8 = float(np.hypot(*v) - c.inner_cylinder.length_closed)",
      "closed-form loop closure uses the wrong cylinder"),
    M("ik_branch", "kbplan/crane/model.py",
      "s = ce - np.sqrt(disc)", "s = ce + np.sqrt(disc)",
      "inverse kinematics takes the other extension"),
    M("joint_upper_bound", "kbplan/crane/model.py",
      "if not lo - 1e-9 <= val <= hi + 1e-9:", "if not lo - 1e-9 <= val:",
      "reachability ignores the upper stroke bound"),
    M("gravity", "kbplan/crane/symbolic.py",
      'g = p[PARAM_INDEX["gravity"]]', 'g = 0.5 * p[PARAM_INDEX["gravity"]]',
      "gravity halved in the equations of motion"),
    # --- optimal control problem ---------------------------------------------------------
    M("state_bound_scale", "kbplan/ocp/constraints/bounds.py",
      "z = ctx.x[self.index]\n        return [(z - lo) / (hi - lo), (hi - z) / (hi - lo)]",
      "z = ctx.x[self.index]\n        return [(z - lo) / (hi - lo), (hi - z)]",
      "upper stroke bound not normalized"),
    M("sway_bound_scale", "kbplan/ocp/constraints/bounds.py",
      "out += [(ctx.x[i] - lo) / (hi - lo), (hi - ctx.x[i]) / (hi - lo)]",
      "out += [(ctx.x[i] - lo) / (hi - lo), (hi - ctx.x[i]) / (hi + lo)]",
      "upper sway row normalized by the wrong span"),
    M("barrier_payload_radius", "kbplan/ocp/constraints/obstacles.py",
      "[self.parts[n].radius for n in self.kept]", "[0.0 for n in self.kept]",
      "planner ignores the parts' radii (the payload's too)"),
    M("report_payload_radius", "kbplan/ocp/constraints/obstacles.py",
      'return self.shape.clearance(payload, self.parts["payload"].radius, t)',
      "return self.shape.clearance(payload, 0.0, t)",
      "reported clearance ignores the payload radius"),
    M("sphere_radius_sign", "kbplan/ocp/constraints/shapes.py",
      "return ops.norm(p - self.where(ops, prm, t)) - prm[3] - radius",
      "return ops.norm(p - self.where(ops, prm, t)) - prm[3] + radius",
      "the sphere's one clearance function adds the part's radius"),
    M("u_scale", "kbplan/ocp/problem.py",
      "u_scale = np.maximum(np.abs(b.u_min), np.abs(b.u_max))",
      "u_scale = np.abs(b.u_max)",
      "control normalization from the upper bound only"),
    M("terminal_weight", "kbplan/ocp/build.py",
      'cost_f = ca.dot(W("Qf") * ex, ex)', 'cost_f = ca.dot(W("Q") * ex, ex)',
      "terminal cost with the stage weight"),
    M("barrier_c0", "kbplan/ocp/barrier_terms.py",
      "quad = omega / 2 * (((g - 2 * delta) / delta) ** 2 - 1) - omega * ca.log(delta)",
      "quad = omega / 2 * (((g - 2 * delta) / delta) ** 2 - 1)",
      "relaxed barrier not continuous at delta"),
    M("barrier_curvature", "kbplan/ocp/barrier_terms.py",
      "omega / delta**2)", "omega / delta)",
      "Gauss-Newton barrier curvature below delta"),
    M("obstacles_unsaturated", "kbplan/ocp/build.py",
      "sat += [c.saturate] * len(r)", "sat += [False] * len(r)",
      "obstacle rows not saturated for the barrier"),
    # --- evaluation (Run, metrics, violations) -------------------------------------------
    M("sway_unit", "kbplan/ocp/evaluate.py",
      '"max_sway_deg": float(np.degrees(sway)),', '"max_sway_deg": float(sway),',
      "max sway stored in rad under a deg name"),
    M("terminal_error_norm", "kbplan/ocp/evaluate.py",
      '"terminal_error_m": float(np.linalg.norm(payload[-1] - goal)),',
      '"terminal_error_m": float(np.abs(payload[-1] - goal).max()),',
      "terminal error as the max norm"),
    M("sway_one_angle", "kbplan/ocp/evaluate.py",
      'sway_idx = [BOUNDED_STATES["phi1"], BOUNDED_STATES["phi2"]]\n    sway = np.abs(',
      'sway_idx = [BOUNDED_STATES["phi1"]]\n    sway = np.abs(',
      "sway judged on one angle only"),
    M("final_sway_node", "kbplan/ocp/evaluate.py",
      '"final_sway_deg": float(np.degrees(np.abs(X[-1, sway_idx]).max())),',
      '"final_sway_deg": float(np.degrees(np.abs(X[-2, sway_idx]).max())),',
      "final sway read one node early"),
    M("obstacle_violation", "kbplan/ocp/constraints/obstacles.py",
      "or min_clearance >= self.d_safe - tol:", "or min_clearance >= -tol:",
      "obstacle violation ignores d_safe"),
    M("control_violation", "kbplan/ocp/constraints/bounds.py",
      "if z.min() < self.lo - tol * max(1, abs(self.lo)) or \\",
      "if z.min() < self.lo - tol * max(1, abs(self.lo)) and \\",
      "control bound violated only if both bounds are"),
    # (retargeted: its first snippet was in evaluate.segment_clearance, dead code since the
    # cable became a capsule of the coal verification, and removed)
    M("cable_samples", "kbplan/ocp/verify.py",
      "return np.where(cap, L, 0.0), R, centre",
      "return np.where(cap, L / 2, 0.0), R, centre",
      "the verification checks half of every capsule (the cable's too)",
      ("tests/test_metrics.py::test_cable_clearance_by_hand",)),
    # --- result file ----------------------------------------------------------------------
    M("metric_names_read", "kbplan/io/result.py",
      'metrics = {k[7:]: float(v) for k, v in ga.items() if k.startswith("metric_")}',
      'metrics = {k[6:]: float(v) for k, v in ga.items() if k.startswith("metric_")}',
      "metric names read back with a stray underscore"),
    M("gains_read", "kbplan/io/result.py",
      'gains=g["gains"][()] if "gains" in g else None, name=name,',
      'gains=None, name=name,',
      "feedback gains lost when the file is read"),
    # --- DDP ---------------------------------------------------------------------------------
    M("reg_increase_floor", "kbplan/solvers/rules.py",
      "return max(mu * 10, s.reg_init, s.reg_min)", "return max(mu * 10, s.reg_init)",
      "regularization may stay at 0 after a failure"),
    M("short_step_boundary", "kbplan/solvers/rules.py",
      "if alpha < s.short_step:", "if alpha <= s.short_step:",
      "a step of exactly short_step counts as short"),
    M("stage_tol_scale", "kbplan/solvers/rules.py",
      "return -expected < tol * max(1.0, abs(cost)) or (",
      "return -expected < tol * abs(cost) or (",
      "stage test relative to a tiny cost"),
    M("undamp_never", "kbplan/solvers/rules.py",
      "return mu_used / 10 if mu_used > s.reg_init else None", "return None",
      "a damped step may end a stage"),
    M("armijo_dropped", "kbplan/solvers/line_search.py",
      "return actual >= 0 and actual >= armijo * -(alpha * dv1 + alpha * alpha * dv2)",
      "return actual >= 0",
      "Armijo test dropped"),
    M("last_stage_omega", "kbplan/solvers/barrier.py",
      "return b.schedule != \"shrink\" or omega * b.shrink_factor < b.omega_min * (1 - 1e-9)",
      "return b.schedule != \"shrink\" or omega < b.omega_min * (1 - 1e-9)",
      "shrink schedule one stage too long"),
    M("delta_not_shrunk", "kbplan/solvers/barrier.py",
      "return omega * b.shrink_factor, max(delta * b.shrink_factor, 1e-6)",
      "return omega * b.shrink_factor, delta",
      "shrink schedule keeps delta"),
    M("value_gradient", "kbplan/solvers/backward.py",
      "Vx_n = Qx + K.T @ Quu @ d + K.T @ Qu + Qux.T @ d",
      "Vx_n = Qx + K.T @ Qu + Qux.T @ d",
      "compiled backward pass drops a term of V_x"),
    M("terminal_violation", "kbplan/solvers/ddp.py",
      "float(max(0.0, -gmin)),",
      "float(max(0.0, -info[:, 2].min())),",
      "logged violation ignores the terminal state"),
    M("gain_units", "kbplan/ocp/problem.py",
      "Kp = K * self.v_scale[None, :, None]", "Kp = K.copy()",
      "feedback gains stored in normalized units"),
    M("warm_iterations", "kbplan/solvers/ddp_run.py",
      "then.iterations += first.iterations", "then.iterations = then.iterations",
      "warm-start iterations not counted"),
    # --- Ipopt ---------------------------------------------------------------------------
    M("ipopt_inequality_bound", "kbplan/solvers/ipopt_nlp.py",
      "hi = np.where(np.arange(lo.size) < lo.size - n_in, 0.0, np.inf)",
      "hi = np.where(np.arange(lo.size) < lo.size - n_in - 1, 0.0, np.inf)",
      "an equality row of the stages loses its upper bound"),
    M("ipopt_terminal_bound", "kbplan/solvers/ipopt_nlp.py",
      "lo = np.zeros(n_term)", "lo = np.full(n_term, -np.inf)",
      "terminal inequality rows lose their lower bound"),
    M("ipopt_max_iter_status", "kbplan/solvers/ipopt.py",
      '"Maximum_Iterations_Exceeded": "max_iter",', '"Maximum_Iterations_Exceeded": "converged",',
      "Ipopt's iteration limit reported as converged"),
    # --- scenario validation -------------------------------------------------------------
    M("bounds_equal", "kbplan/ocp/scenario.py",
      "        if lo >= hi:", "        if lo > hi:",
      "equal stroke bounds accepted"),
    M("reg_order_rule", "kbplan/ocp/scenario.py",
      "    if not s.reg_min <= s.reg_max:", "    if False:",
      "reg_min <= reg_max not checked"),
    M("pose_payload_radius", "kbplan/ocp/constraints/obstacles.py",
      "return self.shape.distance(NP, self.shape.params(), t, a, part.radius)",
      "return self.shape.distance(NP, self.shape.params(), t, a, 0.0)",
      "start/goal check and part reports ignore a point part's radius"),
    M("u_contains_zero", "kbplan/ocp/scenario.py",
      "if b.u_min[j] > 0 or b.u_max[j] < 0:", "if b.u_min[j] > 0:",
      "an upper control bound below 0 accepted"),
    M("horizon_multiple", "kbplan/ocp/scenario.py",
      "elif abs(n - round(n)) > 1e-9 * max(1.0, n):",
      "elif abs(n - round(n)) > 1e-2 * max(1.0, n):",
      "a horizon that is not a multiple of dt accepted"),
    M("omega_min_rule", "kbplan/ocp/scenario.py",
      "if sc.barrier.omega_min > sc.barrier.omega:",
      "if sc.barrier.omega_min > 10 * sc.barrier.omega:",
      "omega_min above omega accepted"),
    # --- regression tolerances -----------------------------------------------------------
    M("tol_cost_loose", "kbplan/regress.py",
      '"cost": Tol(rel=1e-3, abs=1e-6),', '"cost": Tol(rel=1e-1, abs=1e-6),',
      "cost tolerance loosened 100-fold"),
    M("tol_clearance_loose", "kbplan/regress.py",
      '"min_clearance_m": Tol(abs=5e-3),', '"min_clearance_m": Tol(abs=5e-1),',
      "clearance tolerance loosened 100-fold"),
    M("tol_clearance_kind", "kbplan/regress.py",
      'return TOLERANCES["min_clearance_m"]', 'return TOLERANCES["max_phi_m"]',
      "clearances judged with a relative 25% tolerance"),
    M("tol_exact", "kbplan/regress.py",
      "            return base == new", "            return True",
      "exact metrics (status, feasible) never compared"),
    M("regress_all_ok", "kbplan/regress.py",
      "        all_ok &= ok", "        all_ok |= ok",
      "one regression does not fail the run"),
    # --- CLI -------------------------------------------------------------------------------
    M("exit_any_run", "kbplan/planner.py",
      "return all(verified(r, self.sims.get(r.name, [])) for r in self.result.runs)",
      "return any(verified(r, self.sims.get(r.name, [])) for r in self.result.runs)",
      "compare exits 0 when one of several runs failed"),
    M("exit_regress", "kbplan/cli/suite.py",
      "                            console=console)\n    except KbplanError as err:\n"
      "        raise fail(err) from None\n    raise typer.Exit(code=EXIT_OK if ok else "
      "EXIT_UNSOLVED)",
      "                            console=console)\n    except KbplanError as err:\n"
      "        raise fail(err) from None\n    raise typer.Exit(code=EXIT_OK)",
      "regress exits 0 on a regression"),
    M("exit_validate", "kbplan/cli/suite.py",
      "raise typer.Exit(code=EXIT_INPUT if bad else EXIT_OK)", "raise typer.Exit(code=EXIT_OK)",
      "validate exits 0 on a bad file"),
    # === second set (issue 20): simulation, MPC, verification, rates, shapes, foh, reduced
    # coordinates, export, animation, sweeps, status. Each names the direct tests judging it
    # --- MPC (kbplan/sim/mpc/) ----------------------------------------------------------
    M("mpc_path_time", "kbplan/sim/mpc/controller.py",
      "prob.set_obstacle(w, i, times=m.times - t_plan)",
      "prob.set_obstacle(w, i, times=m.times - t)",
      "a scenario obstacle's path seen at the measurement's time, not the plan's",
      ("tests/test_mpc.py::test_scenario_path_obstacle_is_planned_at_the_plans_own_time",)),
    M("mpc_margin_rows", "kbplan/ocp/parameters.py",
      'w[self._slot("d_plan")] += margin', 'w[self._slot("d_plan")] += 0.0',
      "the controller's clearance margin not added to the planner's obstacle rows",
      ("tests/test_mpc.py::test_clearance_margin_tightens_every_planned_obstacle_row",)),
    M("mpc_delay_short", "kbplan/sim/mpc/loop.py",
      "xs = est.ahead(xm, self.issued[i0:i0 + self.nd + 1])",
      "xs = est.ahead(xm, self.issued[i0:i0 + self.nd])",
      "the delay prediction one plant step short",
      ("tests/test_mpc.py::test_delay_prediction_is_the_plants_state_one_delay_ahead",)),
    M("mpc_sway_margin_sign", "kbplan/sim/mpc/controller.py",
      "tight_deg = c.phi_max_deg - c.margin_deg - settings.sway_margin_deg",
      "tight_deg = c.phi_max_deg - c.margin_deg + settings.sway_margin_deg",
      "the controller's sway margin widens the bound",
      ("tests/test_mpc.py::test_controller_sway_margin_is_inside_the_planning_bound",)),
    M("mpc_gust_time", "kbplan/sim/mpc/loop.py",
      "f = sum((g.at(i * self.h) for g in self.s.gusts), np.zeros(3))",
      "f = sum((g.at(i0 * self.h) for g in self.s.gusts), np.zeros(3))",
      "a gust's force sampled once per period",
      ("tests/test_mpc.py::test_gust_is_the_generalized_force_of_the_payload",
       "tests/test_mpc.py::test_a_gust_acts_on_the_plant_for_its_own_duration")),
    M("mpc_shift_off_by_one", "kbplan/solvers/iterate.py",
      "ix = np.minimum(np.arange(N + 1) + k, N)", "ix = np.minimum(np.arange(N + 1) + k - 1, N)",
      "the shift warm start's states one node behind its controls",
      ("tests/test_mpc.py::test_shift_plan_moves_nodes_and_repeats_the_tail",)),
    # --- execution on the continuous crane (kbplan/sim) --------------------------------------
    M("plant_cable_scale", "kbplan/sim/plant.py",
      'p[PARAM_INDEX["payload.cable_length"]] *= cable_scale',
      'p[PARAM_INDEX["payload.cable_length"]] *= 1.0',
      "the plant ignores cable_scale",
      ("tests/test_sim.py::test_mass_and_cable_scale_change_the_plant",)),
    M("goal_nominal_geometry", "kbplan/sim/execute.py",
      "payload_end=payload[-1], goal_tolerance=goal_tolerance)", "goal_tolerance=goal_tolerance)",
      "the executed goal judged on the nominal payload geometry",
      ("tests/test_sim.py::test_goal_is_judged_on_the_executed_payload_geometry",)),
    M("sim_delay_ignored", "kbplan/sim/execute.py",
      "shift = 0 if s.predict else nd", "shift = 0",
      "a control delay not applied",
      ("tests/test_sim.py::test_delay_shifts_the_applied_controls",)),
    M("sim_no_saturation", "kbplan/sim/execute.py",
      "ca_, cb_ = np.clip(ua, lo, hi), np.clip(ub_, lo, hi)", "ca_, cb_ = ua, ub_",
      "the applied controls not clipped to the bounds",
      ("tests/test_sim.py::test_saturation_clips_to_the_bounds",)),
    M("sim_rate_clip", "kbplan/sim/execute.py",
      "clip = np.clip(rate, -np.asarray(self.rmax), np.asarray(self.rmax))",
      "clip = np.clip(rate, -2 * np.asarray(self.rmax), 2 * np.asarray(self.rmax))",
      "rate feedback clipped at twice the rate bound",
      ("tests/test_rates.py::test_rate_feedback_keeps_the_rate_bound_and_prediction_undoes_the_delay",)),
    M("sim_foh_held", "kbplan/sim/execute.py",
      "seg = seg + frac * (Uref[k + 1] - Uref[k])[None]", "seg = seg + 0 * frac",
      "a foh plan executed with its controls held",
      ("tests/test_rates.py::test_foh_execution_matches_an_independent_integration",)),
    M("lqr_gain_sign", "kbplan/sim/lqr.py",
      "K[k] = -np.linalg.solve(H, PB.T @ Ak)", "K[k] = np.linalg.solve(H, PB.T @ Ak)",
      "TV-LQR gains of the wrong sign",
      ("tests/test_sim.py::test_tvlqr_gains_against_finite_differences_of_a_dense_lq_solve",)),
    M("lqr_riccati", "kbplan/sim/lqr.py",
      "P = np.diag(Q) + Ak.T @ P @ (Ak + Bk @ K[k])", "P = np.diag(Q) + Ak.T @ P @ Ak",
      "Riccati recursion without the closed loop",
      ("tests/test_sim.py::test_tvlqr_gains_against_finite_differences_of_a_dense_lq_solve",)),
    M("verified_ignores_cases", "kbplan/sim/verify.py",
      "return run.ok and all(s.feasible for s in sims)", "return run.ok",
      "a broken verify case does not fail the solve",
      ("tests/test_verify.py::test_verified_needs_the_plan_and_every_case",)),
    # --- status logic ------------------------------------------------------------------------
    M("ok_ignores_violations", "kbplan/ocp/evaluate.py",
      'return self.status == "converged" and self.feasible', 'return self.status == "converged"',
      "a converged plan that breaks a hard constraint counts as solved",
      ("tests/test_verify.py::test_a_converged_plan_that_breaks_a_hard_constraint_is_not_solved",
       "tests/test_exit_codes.py")),
    # --- force rates -------------------------------------------------------------------------
    M("rate_report_signed", "kbplan/ocp/constraints/bounds.py",
      "return float(np.nanmax(np.abs(np.diff(traj.U[:, self.index]) / dt)))",
      "return float(np.nanmax(np.diff(traj.U[:, self.index]) / dt))",
      "the force-rate report takes the signed rate",
      ("tests/test_rates.py::test_rate_report_takes_the_magnitude_of_a_falling_force",)),
    M("rate_margin_sign", "kbplan/ocp/constraints/bounds.py",
      "return np.array([self.limit * (1 - self.margin)])",
      "return np.array([self.limit * (1 + self.margin)])",
      "the planner's rate margin widens the bound",
      ("tests/test_rates.py::test_planner_keeps_the_rate_bound_shrunk_by_its_margin",)),
    M("valve_rate_formula", "kbplan/ocp/hydraulics.py",
      "return area * bulk_modulus * flow / volume", "return area * bulk_modulus * flow * volume",
      "the valve's force rate multiplied by the volume",
      ("tests/test_rates.py::test_valve_rate_is_the_pressure_build_up_of_the_default_cylinders",)),
    # --- first-order hold and reduced coordinates (kbplan/crane) -----------------------------
    M("foh_control_update", "kbplan/crane/model.py",
      "unn = un + dt * rs / us", "unn = un + rs / us",
      "foh: the next control misses the interval's length",
      ("tests/test_rates.py::test_foh_step_integrates_linear_controls",)),
    M("foh_jacobian", "kbplan/crane/model.py",
      "dun = ca.horzcat(ca.SX(nu, nx), ca.SX.eye(nu), ca.diag(dt / us))",
      "dun = ca.horzcat(ca.SX(nu, nx), ca.SX.eye(nu), ca.diag(1 / us))",
      "foh: the control rows of the step Jacobian miss dt",
      ("tests/test_rates.py::test_substeps_are_repeated_steps_with_exact_jacobians",
       "tests/test_reduced.py::test_reduced_foh_step_jacobian_against_finite_differences")),
    M("reduced_velocities", "kbplan/crane/symbolic.py",
      "X_INDEPENDENT = Q_INDEPENDENT + tuple(NQ + i for i in Q_INDEPENDENT)",
      "X_INDEPENDENT = Q_INDEPENDENT + tuple(NQ + i for i in range(NQR))",
      "the reduced state takes the wrong velocities",
      ("tests/test_reduced.py::test_closed_form_coordinates_close_both_loops",
       "tests/test_reduced.py::test_one_reduced_step_is_the_full_step_on_the_manifold")),
    # --- shapes (kbplan/ocp/constraints/shapes.py) -------------------------------------------
    M("box_yaw_sign", "kbplan/ocp/constraints/shapes.py",
      "q = [ops.fabs(c * dx + s * dy) - prm[3], ops.fabs(-s * dx + c * dy) - prm[4],",
      "q = [ops.fabs(c * dx - s * dy) - prm[3], ops.fabs(s * dx + c * dy) - prm[4],",
      "a yawed box turned the other way",
      ("tests/test_collision.py::test_ball_distances_equal_coal",)),
    M("capsule_sample_bound", "kbplan/ocp/constraints/shapes.py",
      "return [(f[i] + f[i + 1]) / 2 - L / (2 * m) for i in range(m)]",
      "return [(f[i] + f[i + 1]) / 2 - L / (4 * m) for i in range(m)]",
      "sampled capsule rows no longer a lower bound",
      ("tests/test_collision.py::test_capsule_rows_against_coal",)),
    M("path_before_start", "kbplan/ocp/constraints/shapes.py",
      "tau = ops.fmin(ops.fmax(t, T[i]), T[i + 1]) - T[i]", "tau = ops.fmin(t, T[i + 1]) - T[i]",
      "a path obstacle not held before its first waypoint",
      ("tests/test_collision.py::test_moving_obstacle_clearance_at_its_own_time",)),
    M("velocity_motion", "kbplan/ocp/constraints/shapes.py",
      "return ops.expand(anchor, t) + ops.stack([m[j] * t for j in range(3)])",
      "return ops.expand(anchor, t) + ops.stack([m[j] * 0.5 * t for j in range(3)])",
      "a moving obstacle at half its velocity",
      ("tests/test_collision.py::test_moving_obstacle_clearance_at_its_own_time",)),
    # --- coal verification -------------------------------------------------------------------
    M("verify_drops_end", "kbplan/ocp/verify.py",
      "    if ts[-1] < t[-1] - 1e-12:\n        ts = np.append(ts, t[-1])",
      "    if False:\n        ts = np.append(ts, t[-1])",
      "the verification's resampling drops the motion's end",
      ("tests/test_collision.py::test_resampling_keeps_both_ends_of_the_motion",)),
    M("coal_half_length", "kbplan/ocp/verify.py",
      "L[todo] / 2, R[todo], centre[todo], _r,", "L[todo], R[todo], centre[todo], _r,",
      "the compiled coal loop given the full length as the half length",
      ("tests/test_collision.py",)),
    M("coal_box_yaw", "kbplan/ocp/verify.py",
      "R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])",
      "R = np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]])",
      "coal's box turned the other way",
      ("tests/test_collision.py",)),
    M("ground_exempt_column", "kbplan/ocp/verify.py",
      "skip = [[o.is_ground and n in GROUND_EXEMPT and n not in o.kept for n in names]",
      "skip = [[False for n in names]",
      "the column's foot checked against the ground it stands on",
      ("tests/test_collision.py",)),
    M("outer_boom_short", "kbplan/crane/collision.py",
      '"outer_boom": ("knuckle", "tip"),', '"outer_boom": ("knuckle", "ext_base"),',
      "the outer boom's capsule without the extension",
      ("tests/test_collision.py::test_outer_boom_part_reaches_the_tip_through_the_extension",)),
    # --- export and animation ----------------------------------------------------------------
    M("export_hermite_dt", "kbplan/io/export.py",
      "q = h00 * q0 + h10 * dt * v0 + h01 * q1 + h11 * dt * v1",
      "q = h00 * q0 + h10 * v0 + h01 * q1 + h11 * v1",
      "export's positions between samples miss dt",
      ("tests/test_export_animate.py",)),
    M("export_foh_controls", "kbplan/io/export.py",
      "d11 * v1\n    if hold == \"foh\":\n"
      "        Uf = U if len(U) == N + 1 else np.vstack([U[:N], U[N - 1]])\n"
      "        u = (1 - tt) * Uf[k] + tt * Uf[k + 1]",
      "d11 * v1\n    if hold == \"foh\":\n"
      "        Uf = U if len(U) == N + 1 else np.vstack([U[:N], U[N - 1]])\n"
      "        u = Uf[k]",
      "foh controls exported held between samples",
      ("tests/test_export_animate.py",)),
    M("animate_top_xz", "kbplan/io/animate.py",
      "out += top.plot(X.T, Y.T, color=col, lw=0.6, alpha=0.5)\n"
      "        out += top.plot(X, Y, color=col",
      "out += top.plot(X.T, Z.T, color=col, lw=0.6, alpha=0.5)\n"
      "        out += top.plot(X, Z, color=col",
      "the top view draws obstacles at (x, z)",
      ("tests/test_export_animate.py::test_animate_top_view_draws_the_obstacles_at_x_y",)),
    M("animate_frames", "kbplan/io/animate.py",
      "n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1",
      "n = int(math.floor((t1 - t0) * fps + 1e-9))",
      "the animation one frame short",
      ("tests/test_export_animate.py::test_frame_times_are_evenly_spaced_and_end_at_the_plans_end",)),
    # --- sweeps ------------------------------------------------------------------------------
    M("resume_skips_interrupted", "kbplan/sweep/table.py",
      'def keys(self, exclude_classes: tuple[str, ...] = ("interrupted",))',
      "def keys(self, exclude_classes: tuple[str, ...] = ())",
      "--resume skips interrupted cases",
      ("tests/test_sweep.py::test_resume_reruns_interrupted_and_missing_cases_only",)),
    M("sweep_solved_ignores_verify", "kbplan/sweep/case.py",
      "solved = run.ok and feasible_exec", "solved = run.ok",
      "a sweep row solved though a verify case failed",
      ("tests/test_sweep.py::test_a_row_is_solved_only_when_every_verify_case_held",)),
    M("cache_lock_skipped", "kbplan/codegen.py",
      "        fcntl.flock(f, fcntl.LOCK_EX)\n", "",
      "two processes that need one missing library both compile it",
      ("tests/test_codegen_notice.py::test_two_processes_needing_one_library_compile_it_once",)),
]


def _copy_repo(dst: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():  # e.g. kbplan/scenarios -> ../scenarios: a link in the copy too
            os.symlink(os.readlink(src), dst / f)
        elif src.is_file():
            shutil.copy2(src, dst / f)


def _env(copy: Path) -> dict[str, str]:
    cache = os.environ.get("KBPLAN_CACHE", str(Path.home() / ".cache" / "kbplan"))
    return dict(os.environ, PYTHONPATH=str(copy), KBPLAN_CACHE=cache, MPLBACKEND="Agg",
                PYTHONDONTWRITEBYTECODE="1")


_ACTIVE: set[subprocess.Popen] = set()


def _stop_all(*_: object) -> None:
    """End every running pytest and whatever it started (its own session), then exit."""
    for p in list(_ACTIVE):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
    raise SystemExit(130)


def _pytest(copy: Path, timeout: float, tests: list[str]) -> tuple[str, float, str]:
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "pytest", *PYTEST_ARGS, *tests],
                         cwd=copy, env=_env(copy), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)
    _ACTIVE.add(p)
    try:
        out, _ = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        return "timeout", time.monotonic() - t0, ""
    finally:
        _ACTIVE.discard(p)
    tail = [ln for ln in out.splitlines() if ln.startswith("FAILED") or "passed" in ln
            or "failed" in ln or "error" in ln.lower()]
    return ("passed" if p.returncode == 0 else "failed"), time.monotonic() - t0, \
        (tail[-1] if tail else out[-200:])


def run_mutant(m: Mutant, copy: Path, timeout: float,
               tests: list[str]) -> tuple[str, float, str]:
    f = copy / m.file
    text = f.read_text()
    if text.count(m.old) != 1:
        return "STALE", 0.0, f"snippet found {text.count(m.old)} times"
    f.write_text(text.replace(m.old, m.new))
    try:
        outcome, secs, detail = _pytest(copy, timeout, tests)
    finally:
        f.write_text(text)
    result = {"passed": "SURVIVED", "failed": "caught", "timeout": "caught (timeout)"}[outcome]
    return result, secs, detail


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=1, help="mutants run in parallel")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant")
    ap.add_argument("--only", nargs="*", help="mutant ids to run")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--tests", nargs="+", help="run these tests (files or node ids) for "
                    "every mutant instead of its own selection")
    ap.add_argument("--full", action="store_true",
                    help="the whole suite for every mutant (ignore the mutants' own tests)")
    a = ap.parse_args(argv)
    todo = [m for m in MUTANTS if not a.only or m.id in a.only]
    unknown = sorted(set(a.only or ()) - {m.id for m in MUTANTS})
    if unknown:
        print(f"--only: no mutant {', '.join(unknown)}")
        return 2
    signal.signal(signal.SIGTERM, _stop_all)
    if a.list:
        for m in todo:
            print(f"{m.id:26s} {m.file:26s} {m.why}  [{' '.join(m.tests) or 'all tests'}]")
        return 0
    with tempfile.TemporaryDirectory(prefix="kbplan_mutation_") as tmp:
        copies = [Path(tmp) / f"copy{i}" for i in range(max(1, a.jobs))]
        for c in copies:
            _copy_repo(c)
        where = subprocess.run([sys.executable, "-c", "import kbplan; print(kbplan.__file__)"],
                               cwd=copies[0], env=_env(copies[0]), capture_output=True,
                               text=True).stdout.strip()
        if not where.startswith(str(copies[0])):
            print(f"the scratch copy does not import its own kbplan (got {where!r})")
            return 2
        print(f"{len(todo)} mutants; unmutated suite first ...", flush=True)
        # the unmutated run: every test any of these mutants is judged on (once each)
        base: list[str] = []
        for m in todo:
            base += [t for t in _selection(m, copies[0], a.tests, a.full) if t not in base]
        outcome, secs, detail = _pytest(copies[0], a.timeout, base)
        if outcome != "passed":
            print(f"the unmutated suite does not pass in the scratch copy ({outcome}, "
                  f"{secs:.0f} s): {detail}")
            print(f"(rerun there: cd {copies[0]} && PYTHONPATH=. {sys.executable} -m pytest "
                  f"{' '.join(PYTEST_ARGS)})")
            return 2
        print(f"unmutated suite: passed in {secs:.0f} s", flush=True)
        free = list(copies)
        results: dict[str, tuple[str, float, str]] = {}

        def job(m: Mutant) -> None:
            c = free.pop()
            try:
                results[m.id] = run_mutant(m, c, a.timeout, _selection(m, c, a.tests, a.full))
            finally:
                free.append(c)
            r, s, d = results[m.id]
            print(f"  {m.id:26s} {r:17s} {s:6.0f} s  {d}", flush=True)

        try:
            with ThreadPoolExecutor(max_workers=len(copies)) as ex:
                list(ex.map(job, todo))
        except KeyboardInterrupt:
            _stop_all()
    print()
    print("| mutant | file | bug | result | seconds |\n|---|---|---|---|---|")
    for m in todo:
        r, s, _ = results[m.id]
        print(f"| {m.id} | {m.file} | {m.why} | {r} | {s:.0f} |")
    caught = sum(results[m.id][0].startswith("caught") for m in todo)
    bad = [m.id for m in todo if not results[m.id][0].startswith("caught")]
    print(f"\nscore: {caught} / {len(todo)} caught" + (f"; not caught: {', '.join(bad)}"
                                                       if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
