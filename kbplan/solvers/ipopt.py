"""The Ipopt backend (paper Sec. 4.3): the NLP of ``kbplan.solvers.ipopt_nlp`` (the same problem
as DDP in one of three transcriptions: ``dae``, ``dae_index1``, ``baumgarte``) solved by
CasADi's nlpsol, with a monitor that keeps the latest iterate (Ctrl-C keeps it too) and the
iteration history, and the Run every backend returns.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable, Iterator

import casadi as ca
import numpy as np

from kbplan.errors import KbplanError
from kbplan.ocp.evaluate import Run, make_run
from kbplan.ocp.problem import Problem
from kbplan.ocp.scenario import IpoptSettings, Scenario
from kbplan.solvers.ipopt_nlp import FORMULATIONS, build_nlp, foh_refused

__all__ = ["FORMULATIONS", "build_nlp", "check", "solve"]

_STATUS = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged",
    "Maximum_Iterations_Exceeded": "max_iter",
    "User_Requested_Stop": "interrupted",
}


def check(scenario: Scenario, variant: str | None = None) -> None:
    """Refuse, before anything is built or solved, a transcription the scenario cannot be given
    to: the DAE transcriptions hold the controls, so not with first-order hold."""
    formulation = variant or scenario.solver.ipopt.formulation
    if scenario.task.hold == "foh" and formulation != "baumgarte":
        raise KbplanError(f"{scenario.source}: {foh_refused(formulation)}")


class _Monitor(ca.Callback):
    """Ipopt's intermediate callback: keeps the latest iterate and its (objective, worst
    constraint violation), reports progress, and turns a KeyboardInterrupt raised meanwhile
    (Ctrl-C lands here, the next time Python runs) into a clean stop."""

    def __init__(self, nz: int, lbg: np.ndarray, ubg: np.ndarray,
                 progress: Callable[[dict], None] | None) -> None:
        ca.Callback.__init__(self)
        self.nz, self.lbg, self.ubg = nz, lbg, ubg
        self.progress = progress
        self.z: np.ndarray | None = None
        self.cost: list[float] = []
        self.violation: list[float] = []
        self.interrupted = False
        names = ca.nlpsol_out()
        self._ix, self._if, self._ig = names.index("x"), names.index("f"), names.index("g")
        self.construct("ipopt_monitor", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nz)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.lbg.size)
        return ca.Sparsity(0, 0)

    def eval(self, arg: list) -> list:
        try:
            self.z = np.asarray(arg[self._ix]).ravel().copy()
            gv = np.asarray(arg[self._ig]).ravel()
            viol = float(max(0.0, np.max(self.lbg - gv), np.max(gv - self.ubg)))
            self.cost.append(float(arg[self._if]))
            self.violation.append(viol)
            if self.progress is not None:
                self.progress({"iter": len(self.cost) - 1, "cost": self.cost[-1],
                               "max_violation": viol})
        except KeyboardInterrupt:
            self.interrupted = True
        return [1 if self.interrupted else 0]


def _history(stats: dict, monitor: _Monitor) -> dict[str, list[float]]:
    """Per iteration (iterations + 1 entries): Ipopt's objective and inf_pr (its unscaled
    primal infeasibility), dual infeasibility, barrier parameter and step; the monitor's
    record when Ipopt's is missing (a solve cut short)."""
    it = stats.get("iterations") or {}
    if not it.get("obj"):
        return {"cost": monitor.cost, "max_violation": monitor.violation}
    hist = {"cost": [float(v) for v in it["obj"]],
            "max_violation": [float(v) for v in it["inf_pr"]]}
    for key, name in (("inf_du", "dual_infeasibility"), ("mu", "mu"), ("alpha_pr", "alpha")):
        if key in it:
            hist[name] = [float(v) for v in it[key]]
    return hist


def ipopt_options(settings: IpoptSettings, monitor: ca.Callback | None = None) -> dict:
    """nlpsol options from the scenario's ``solver.ipopt`` settings."""
    opts = {
        "ipopt.tol": float(settings.tol),
        "ipopt.constr_viol_tol": float(settings.tol),  # unscaled: hard constraints to tol
        "ipopt.max_iter": int(settings.max_iter),
        "ipopt.print_level": int(settings.print_level),
        "ipopt.sb": "yes",
        "ipopt.linear_solver": settings.linear_solver,
        "print_time": False,
    }
    if monitor is not None:
        opts["iteration_callback"] = monitor
    return opts


def solve(problem: Problem, variant: str | None = None,
          progress: Callable[[dict], None] | None = None) -> Run:
    """Solve the problem with Ipopt in the transcription ``variant`` (default: the scenario's
    ``solver.ipopt.formulation``); ``progress`` gets {"iter", "cost", "max_violation"} after
    every iteration. Ctrl-C stops the solve and keeps the last iterate (status "interrupted").

    ``setup_time_s`` counts building the problem, the NLP and the solver; ``solve_time_s`` the
    Ipopt call alone.
    """
    s = problem.ipopt_settings
    formulation = variant or s.formulation
    t0 = time.perf_counter()
    nlp = build_nlp(problem, formulation)
    monitor = _Monitor(nlp.z0.size, nlp.lbg, nlp.ubg, progress)
    solver = ca.nlpsol("ipopt_" + formulation, "ipopt", nlp.nlp,
                       {**ipopt_options(s, monitor), **nlp.derivatives})
    setup = problem.setup_time_s + time.perf_counter() - t0

    t1 = time.perf_counter()
    z, raw, error = None, "", ""
    try:
        with _sigint_to(monitor):
            sol = solver(x0=nlp.z0, lbg=nlp.lbg, ubg=nlp.ubg)
        z = np.asarray(sol["x"]).ravel()
        raw = str(solver.stats().get("return_status", ""))
    except KeyboardInterrupt:
        monitor.interrupted = True
    except RuntimeError as err:  # an evaluation error, or a Ctrl-C casadi caught itself
        text = str(err).strip()
        if "KeyboardInterrupt" in text:
            monitor.interrupted = True
        else:
            error = text.splitlines()[-1] if text else repr(err)
    solve_time = time.perf_counter() - t1
    stats = _safe_stats(solver)

    iterations = int(stats.get("iter_count", max(len(monitor.cost) - 1, 0)))
    if monitor.interrupted or raw == "User_Requested_Stop":
        status = "interrupted"
        message = f"interrupted by the user after {iterations} iterations"
    elif error:
        status, message = "failed", f"Ipopt failed: {error}"
    else:
        status = _STATUS.get(raw, "failed")
        message = {"converged": f"converged: Ipopt {raw}",
                   "max_iter": f"reached max_iter = {s.max_iter} (Ipopt {raw})"}.get(
            status, f"Ipopt failed: {raw}")
    if z is None:  # cut short: the last iterate Ipopt reported, else the initial guess
        z = monitor.z if monitor.z is not None else nlp.z0
    X, V, _ = nlp.unpack(z)
    X, U = problem.controls(X, V)
    return make_run(problem, "ipopt", formulation, X, U, status=status,
                    message=message, iterations=iterations, solve_time_s=solve_time,
                    setup_time_s=setup, history=_history(stats, monitor))


@contextlib.contextmanager
def _sigint_to(monitor: _Monitor) -> Iterator[None]:
    """During the solve, Ctrl-C only sets ``monitor.interrupted``; the monitor then asks Ipopt
    to stop at the end of the iteration. (Left to casadi, Ctrl-C aborts Ipopt with
    NonIpopt_Exception_Thrown.) A second Ctrl-C acts as usual. Outside the main thread, where
    no handler can be set, nothing changes."""
    def handler(signum: int, frame: object) -> None:
        monitor.interrupted = True
        signal.signal(signal.SIGINT, previous)

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        yield
        return
    if previous is None:  # a handler not set from Python
        previous = signal.default_int_handler
    try:
        yield
    finally:
        if signal.getsignal(signal.SIGINT) is handler:
            signal.signal(signal.SIGINT, previous)


def _safe_stats(solver: ca.Function) -> dict:
    try:
        return solver.stats()
    except RuntimeError:
        return {}
