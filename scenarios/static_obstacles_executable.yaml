# The Sec. 4.2 task (same start, goal and three spheres) planned so that the real crane can
# execute it: an accurate planning model, forces a valve-fed cylinder can deliver, a gentle
# cost, margins for execution, and verification on the continuous crane (docs/execution.md).
name: static_obstacles_executable
description: >
  Sec. 4.2 (three spheres) with RK4 substeps, first-order hold and the valve's force-rate
  bound, planned in the independent coordinates, the smooth cost, planning margins, verified
  on the continuous crane at payload mass x0.9 / x1.0 / x1.1 with tracking feedback.
profile: executable            # the default; every setting below is the profile's own
crane:
  preset: default
  # the rated load with room for +10 % mass: 6.0 t instead of 7.2 t. At 7.2 t x1.1 the outer
  # cylinder would need nearly its whole 1 MN bound only to hold the payload at the start,
  # leaving no force to move it
  overrides: {payload: {mass: 6000.0}}
task:
  start: {payload: [4.7321, 8.1962, 3.0]}     # as paper_static_obstacles
  goal: {payload: [-4.7321, 8.1962, 3.0]}
  horizon: 5.0
  dt: 0.1
  integrator: rk4              # ours: one Euler step of 0.1 s is too coarse a model here
  substeps: 1                  # one RK4 step per interval is accurate enough here; more
                               # substeps cost solve time (docs/execution.md)
  hold: foh                    # forces linear between nodes, their rates the decisions
  coordinates: reduced         # plan in theta1, theta2, theta3, d4, phi1, phi2 (state 16
                               # instead of 24, exact loop closures): a faster solve
  goal_constraint: true        # the plan ends at the goal and at rest, whatever the weights
                               # (an augmented Lagrangian on the terminal state)
obstacles:
  d_safe: 0.1
  spheres:
    - {name: obstacle 1, center: [0.0, 10.0, 3.0], radius: 0.9}
    - {name: obstacle 2, center: [-2.0, 8.5, 3.0], radius: 0.7}
    - {name: obstacle 3, center: [2.0, 9.3, 4.0], radius: 0.7}
bounds:
  d4: [0.0, 5.0]
  d6: [0.0, 2.0]
  d8: [0.0, 1.6]
  phi_max_deg: 10.0
  u_min: [-1.0e6, -1.0e6, -1.0e6, -1.0e6]
  u_max: [1.0e6, 1.0e6, 1.0e6, 1.0e6]
  u_rate_max: valve            # 2 MN/s (N m/s): pressure build-up of the valve,
                               # kbplan/ocp/hydraulics.py
  keep_branch: true            # theta2, theta3 kept where d6, d8 are in bounds on the
                               # start's side of the dead points (docs/robust.md)
margins:                       # planning only; execution is judged against the bounds above
  clearance_m: 0.05            # the path between nodes and the tracking error
  sway_deg: 1.0
  force_fraction: 0.1          # headroom for the feedback at +10 % payload
  rate_fraction: 0.25          # the plan uses up to 1.5 MN/s, the feedback the rest
  stroke_m: 0.02               # inside both ends of d4, d6, d8: room for the tracking error
weights:
  preset: smooth               # stage terms as time integrals, goal at the end
  # per second: inner/outer boom angle and extension 10 (they start and end alike, so the
  # payload keeps its height), sway angles 20 /rad^2, boom rates 0.1, sway rates 1; the slew
  # angle is free until the end
  Q: [0, 10, 10, 10, 0, 0, 0, 0, 20, 20, 0.1, 0.1, 0.1, 0.1, 0, 0, 0, 0, 1, 1]
  Qf: 10000.0
  Qf_u: 1000.0                 # end on the goal's holding forces (at rest)
  R: 0.1                       # forces above the goal's holding forces, normalized
  R_rate: 0.01                 # rates normalized by u_rate_max
baumgarte: {xi1: 10.0, xi2: 20.0}
barrier:
  omega: 0.1
  delta: 0.01
  schedule: shrink
  omega_min: 1.0e-3
  hold: true                   # end with every row in the log region: the margins kept
solver:
  # the stages before the last converge to 3e-2 only (they only start the next one), and
  # full steps that beat the model's decrease are lengthened up to 4x (the Gauss-Newton
  # model is too curved here): fewer iterations to the same final cost. The whole crane is
  # planned from the start: here the payload-only warm start costs more than it saves
  ddp: {max_iter: 2000, tol: 1.0e-6, line_search: backtracking, reg_init: 1.0e-5,
        tol_stage: 3.0e-2, max_alpha: 4.0, warm_start: false, threads: 2}
  # threads: the stages' derivatives on both cores (the same numbers on any count; figures
  # in docs/speed.md). MPC cycles and sweep workers use one
  ipopt: {formulation: baumgarte, tol: 1.0e-6}
# a plan whose verify cases fail is replanned with the margins of what failed widened, at
# most 3 times; a kept plan whose tracking law still fails a case is executed again with the
# closed loop of kbplan mpc, which then stands for it when it keeps every case (docs/robust.md)
robust: {method: tighten, rounds: 3, fallback: mpc}
verify:                        # tracking TV-LQR on the rates (kbplan/sim/lqr.py), 1 ms RK4
  - {name: mass0.9, feedback: track, mass_scale: 0.9}
  - {name: nominal, feedback: track}
  - {name: mass1.1, feedback: track, mass_scale: 1.1}
  # a 0.1 s control delay: the law feeds back the state predicted one delay ahead (without
  # the prediction the closed loop diverges)
  - {name: delay0.1_predict, feedback: track, delay_s: 0.1, predict: true}
  # with the delay and 10 % more payload: a stability case, allowed 5 cm
  - {name: delay0.1_predict_mass1.1, feedback: track, delay_s: 0.1, predict: true,
     mass_scale: 1.1, goal_tolerance: 0.05}
