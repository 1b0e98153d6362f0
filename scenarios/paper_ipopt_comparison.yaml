# Wang et al. (SIMULTECH 2025), Sec. 4.3: constraint-violation suppression, DDP vs Ipopt.
name: paper_ipopt_comparison
description: >
  Slew the payload from 60 to 120 deg at radius 9.46 m past one sphere of radius 1 m (paper Sec. 4.3).
profile: paper                 # the schema defaults, no profile laid under (kbplan/ocp/profiles.py)
crane:
  preset: default              # the paper gives no crane; see kbplan/crane/presets/default.yaml
task:
  # reconstructed: the extraction printed both as (4.7321, 8.1962, 3); see docs/paper.md, sec. 6
  start: {payload: [4.7321, 8.1962, 3.0]}
  goal: {payload: [-4.7321, 8.1962, 3.0]}
  horizon: 5.0                 # s (paper)
  dt: 0.1                      # s (paper), N = 50
  integrator: euler            # paper
  goal_tolerance: 0.2           # ours: with the paper's weights the default crane ends
                               # farther from the goal than the default 0.02 m (docs/paper.md)
obstacles:
  d_safe: 0.1                  # m; chosen: the paper gives no value
  parts: [payload]             # the paper keeps the payload clear; the cable and the booms
                               # are reported (clearance_parts), not avoided
  ground: {z: 0.0}             # ours: no part below the ground (the column stands on it)
  spheres:
    - {name: obstacle, center: [0.0, 10.0, 3.0], radius: 1.0}      # paper
bounds:                        # paper
  d4: [0.0, 5.0]
  d6: [0.0, 2.0]
  d8: [0.0, 1.6]
  phi_max_deg: 10.0
  u_min: [-1.0e6, -1.0e6, -1.0e6, -1.0e6]
  u_max: [1.0e6, 1.0e6, 1.0e6, 1.0e6]
weights:
  Q: 1.0                       # Q = I (paper)
  Qf: 1000.0                   # Qf = 1e3 I (paper)
  R: 1.0e-5                    # R = 1e-5 I (paper), on controls normalized by u_max (ours)
baumgarte: {xi1: 10.0, xi2: 20.0}   # paper
barrier:
  omega: 0.1                   # paper
  delta: 0.01                  # paper
  schedule: shrink             # ours: omega, delta shrink x0.2 per stage down to 1e-3;
                               # the paper keeps them fixed (backend ddp:fixed), docs/problem.md
  omega_min: 1.0e-3
solver:
  ddp: {max_iter: 2000, tol: 1.0e-6, line_search: backtracking, reg_init: 1.0e-5}
  ipopt: {formulation: dae, tol: 1.0e-6}
