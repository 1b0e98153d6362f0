"""The receding-horizon iteration (kbplan.solvers.iterate.receding), on scripted steps.

``receding`` only sequences the steps a solver makes: which regularization each one gets,
when it stops and what it reports. A scripted ``step`` function (a list of outcomes, no
compiled code) makes each path explicit: a failed backward pass raises mu by the
Levenberg-Marquardt rule and retries, a failed line search ends a real-time iteration at once
but not a converging one, a deadline cuts a converging one short, a step budget ends it.
"""

from __future__ import annotations

import numpy as np
import pytest

from kbplan.ocp.scenario import DDPSettings
from kbplan.solvers.iterate import Budget, Iterate, Step, receding, shift_plan
from kbplan.solvers.rules import reg_after_step, reg_increase

S = DDPSettings()


def it(cost: float) -> Iterate:
    return Iterate(np.zeros((3, 2)), np.zeros((2, 1)), (cost, cost, 0.0, 0.0))


def K(tag: float) -> np.ndarray:
    return np.full((2, 2), tag)


class Script:
    """``step(cur, mu)`` returning the scripted outcomes in turn, noting each mu it got."""

    def __init__(self, *outcomes: Step) -> None:
        self.outcomes = list(outcomes)
        self.mus: list[float] = []

    def __call__(self, cur: Iterate, mu: float) -> Step:
        self.mus.append(mu)
        return self.outcomes.pop(0)


def accepted(cost: float, tag: float, alpha: float = 1.0, dv1: float = -1.0) -> Step:
    return Step(K(tag), np.zeros((2, 1)), dv1, 0.0, alpha, it(cost), 1)


def test_indefinite_passes_raise_mu_until_a_step_is_taken() -> None:
    step = Script(Step(None), Step(None), accepted(9.0, 1.0))
    out = receding(step, it(10.0), K(0.0), 0.0, S, Budget(1, converge=False))
    mu1 = reg_increase(0.0, S)
    mu2 = reg_increase(mu1, S)
    assert step.mus == [0.0, mu1, mu2]
    assert out.steps == 1 and out.status == "step" and out.cur.cost == 9.0
    assert out.mu == reg_after_step(mu2, 1.0, S)
    np.testing.assert_array_equal(out.K, K(1.0))


def test_a_failed_line_search_ends_rti_but_not_converge() -> None:
    no_step = Step(K(2.0), np.zeros((2, 1)), -1.0, 0.0, 0.0, None, 10)
    rti = receding(Script(no_step), it(10.0), K(0.0), 0.0, S, Budget(1, converge=False))
    assert rti.steps == 0 and rti.status == "no_step" and rti.cur.cost == 10.0
    np.testing.assert_array_equal(rti.K, K(2.0))  # the new gains are kept
    assert rti.mu == reg_increase(0.0, S)
    step = Script(no_step, accepted(9.0, 3.0, dv1=-100.0))
    conv = receding(step, it(10.0), K(0.0), 0.0, S, Budget(1))
    assert step.mus == [0.0, reg_increase(0.0, S)]  # retried with more regularization
    assert conv.steps == 1 and conv.cur.cost == 9.0 and conv.status == "max_iter"


def test_converge_stops_on_an_undamped_converged_step_and_on_its_budgets() -> None:
    tiny = -1e-12  # an expected decrease below tol: the stage has converged
    out = receding(Script(accepted(9.0, 1.0, dv1=tiny)), it(10.0), K(0.0), 0.0, S,
                   Budget(5))
    assert out.status == "converged" and out.steps == 1
    calls = []

    def late() -> bool:
        calls.append(1)
        return len(calls) >= 2

    step = Script(*[accepted(10.0 - k, float(k), dv1=-100.0) for k in range(1, 6)])
    cut = receding(step, it(10.0), K(0.0), 0.0, S, Budget(5, deadline=late))
    assert cut.status == "budget" and cut.steps == 2 and cut.cur.cost == 8.0
    step = Script(*[accepted(10.0 - k, float(k), dv1=-100.0) for k in range(1, 6)])
    full = receding(step, it(10.0), K(0.0), 0.0, S, Budget(3))
    assert full.status == "max_iter" and full.steps == 3 and full.cur.cost == 7.0


def test_mu_is_capped_at_reg_max_when_it_gives_up() -> None:
    s = DDPSettings(reg_max=1e-3)
    step = Script(*[Step(None)] * 10)
    out = receding(step, it(1.0), K(0.0), 0.0, s, Budget(1))
    assert out.status == "indefinite" and out.steps == 0
    assert out.mu == pytest.approx(s.reg_max) and len(step.mus) < 10


def test_shift_plan_keeps_the_horizon_length() -> None:
    X, V, Kf = np.arange(8.0).reshape(4, 2), np.arange(3.0)[:, None], np.arange(6.0).reshape(3, 2)
    Xs, Vs, Ks = shift_plan(X, V, Kf, 5)  # past the end: every node the last one
    assert Xs.shape == X.shape and (Xs == X[-1]).all() and (Vs == V[-1]).all()
    assert (Ks == Kf[-1]).all()
