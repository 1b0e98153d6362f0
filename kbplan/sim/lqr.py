"""Time-varying LQR gains about a trajectory of the discrete model.

For plans without feedback gains of their own (Ipopt), the gains of the problem's cost
linearized about the plan: A_k, B_k from the scenario's discrete model, Q and Qf from the
scenario's weights, R on physical controls (the problem weighs controls normalized by their
bound scale, R_phys = R / u_scale^2). Backward Riccati recursion::

    P_N = Qf,  K_k = -(R + B^T P B)^-1 B^T P A,  P_k = Q + A^T P (A + B K_k)

The law is u = u_k + K_k (x - x_k), the same convention as DDP's gains in ``Run.gains``.
"""

from __future__ import annotations

import numpy as np

from kbplan.crane import symbolic as sym
from kbplan.ocp.problem import Problem


def lqr_weights(problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q (20,), Qf (20,), R (4,)) diagonals, R for physical controls."""
    w, s = problem.w, problem.layout.slots
    R = w[s["R"]] / problem.u_scale**2
    return w[s["Q"]].copy(), w[s["Qf"]].copy(), R


def riccati_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, Qf: np.ndarray,
                  R: np.ndarray) -> np.ndarray:
    """Gains K (N, nu, nx) of the finite-horizon LQ problem with dynamics dx+ = A_k dx + B_k du
    and diagonal weights Q (stage), Qf (terminal), R (controls)."""
    N, nx, nu = B.shape
    P = np.diag(Qf)
    K = np.empty((N, nu, nx))
    Rm = np.diag(R)
    for k in reversed(range(N)):
        Ak, Bk = A[k], B[k]
        PB = P @ Bk
        H = Rm + Bk.T @ PB
        H = 0.5 * (H + H.T)
        K[k] = -np.linalg.solve(H, PB.T @ Ak)
        P = np.diag(Q) + Ak.T @ P @ (Ak + Bk @ K[k])
        P = 0.5 * (P + P.T)
    return K


def linearize(problem: Problem, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A_k (N, 20, 20) and B_k (N, 20, 4) of the scenario's discrete model about (X, U)."""
    m = problem.model
    AB = [m.step_jacobians(X[k], U[k])[1:] for k in range(len(U))]
    return np.array([a for a, _ in AB]), np.array([b for _, b in AB])


#: weights of the tracking law (``feedback: track``): per unit of the planner's normalized
#: coordinates (rad, m; rad/s, m/s; forces / u_scale), rates / rate_scale; chosen in
#: docs/robust.md (higher position weights diverge against the valve's rate bound)
TRACK_Q_POS, TRACK_Q_VEL, TRACK_Q_U, TRACK_R = 3e4, 1e3, 1.0, 1.0
TRACK_TERMINAL = 30.0
#: the tracking law's integral action (first-order hold): the weight of the time integral of
#: the actuated coordinates' error (theta1, theta2, theta3, d4; rad s, m s); 0: none
TRACK_Q_I = 1e6
#: the actuated coordinates: the first four of q, in full and in reduced coordinates alike
ACTUATED = (0, 1, 2, 3)


def tracking_weights(problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, Qf, R) diagonals of the tracking law, on the planner's normalized coordinates."""
    n = problem.n_state // 2  # the planner's coordinates: 10, or 6 in reduced coordinates
    q = np.concatenate([np.full(n, TRACK_Q_POS), np.full(n, TRACK_Q_VEL)])
    if problem.foh:
        q = np.concatenate([q, np.full(sym.NU, TRACK_Q_U)])
    return q, TRACK_TERMINAL * q, np.full(sym.NU, TRACK_R)


def tvlqr_gains(problem: Problem, X: np.ndarray, U: np.ndarray,
                track: bool = False) -> np.ndarray:
    """TV-LQR feedback gains about the trajectory (X, U), physical units: (N, 4, 20) on the
    controls; with first-order hold (N, 4, 24) on the rates, the state (x, u) (the planner's
    augmented model, stage weights Q on x and R on u, R_rate (at least 1e-6) on the rates,
    everything normalized as the planner has it). ``track``: the tracking weights
    (``tracking_weights``) instead of the plan's cost."""
    if not problem.foh:
        A, B = linearize(problem, X, U)
        Q, Qf, R = lqr_weights(problem)
        if track:
            Q, Qf, R = tracking_weights(problem)
            R = R / problem.u_scale**2
        return riccati_gains(A, B, Q, Qf, R)
    Z, V = problem.decisions(X, U)
    f, p, c = problem.step_jac_function, problem.model.p, problem.step_c
    AB = [f(Z[k], V[k] * problem.v_scale, p, c)[1:] for k in range(len(V))]
    A = np.array([np.asarray(a) for a, _ in AB])
    B = np.array([np.asarray(b) * problem.v_scale[None, :] for _, b in AB])  # per normalized
    w, s = problem.w, problem.layout.slots
    # the plan's weights on the planner's coordinates (reduced: those of q_r and q_r')
    Q = np.concatenate([problem.planner_states(w[None, s["Q"]])[0], w[s["R"]]])
    Qf = np.concatenate([problem.planner_states(w[None, s["Qf"]])[0], w[s["R"]]])
    R = np.maximum(w[s["R_rate"]], 1e-6)
    if track:
        Q, Qf, R = tracking_weights(problem)
    return problem.physical_gains(riccati_gains(A, B, Q, Qf, R))


def tracking_law(problem: Problem, X: np.ndarray, U: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """The tracking law's gains about the plan (X, U): (K, KI). K as ``tvlqr_gains(...,
    track=True)``; with first-order hold and ``TRACK_Q_I`` > 0 the law also feeds back the
    integral xi of the actuated coordinates' error (``ACTUATED``), r = r_k + K (x, u) + KI xi
    (KI (N, 4, 4), N/s per rad s or m s), designed by the same Riccati recursion on the
    planner's model augmented with xi_(k+1) = xi_k + dt e_k. The integral removes the offset a
    payload mass other than the planned one leaves under a proportional law (the holding
    forces differ by the mass error), so the position gains need not be high: high gains
    against a rate-limited valve make the loop oscillate once the rates saturate."""
    if not problem.foh or TRACK_Q_I <= 0:
        return tvlqr_gains(problem, X, U, track=True), None
    Z, V = problem.decisions(X, U)
    f, p, c = problem.step_jac_function, problem.model.p, problem.step_c
    AB = [f(Z[k], V[k] * problem.v_scale, p, c)[1:] for k in range(len(V))]
    A = np.array([np.asarray(a) for a, _ in AB])
    B = np.array([np.asarray(b) * problem.v_scale[None, :] for _, b in AB])
    N, nx, nu = B.shape
    ni = len(ACTUATED)
    Aa = np.zeros((N, nx + ni, nx + ni))
    Aa[:, :nx, :nx] = A
    Aa[:, nx:, nx:] = np.eye(ni)
    Aa[:, nx + np.arange(ni), list(ACTUATED)] = problem.dt
    Ba = np.concatenate([B, np.zeros((N, ni, nu))], axis=1)
    Q, Qf, R = tracking_weights(problem)
    Q = np.concatenate([Q, np.full(ni, TRACK_Q_I)])
    Qf = np.concatenate([Qf, np.full(ni, TRACK_TERMINAL * TRACK_Q_I)])
    Ka = riccati_gains(Aa, Ba, Q, Qf, R)
    K = problem.physical_gains(Ka[:, :, :nx])
    KI = Ka[:, :, nx:] * problem.v_scale[None, :, None]
    return K, KI
