# A sphere that crosses the payload's straight path during the motion (ours; kbplan issue 10).
name: moving_obstacle
description: >
  Slew the payload from 60 to 120 deg at radius 9.46 m while a sphere of radius 0.5 m moves
  radially outward at 1.2 m/s through the path, crossing it at t = 2.5 s; the whole crane keeps
  clear of it at every instant.
profile: paper                 # the schema defaults, no profile laid under (kbplan/ocp/profiles.py)
crane:
  preset: default
task:
  start: {payload: [4.7321, 8.1962, 3.0]}
  goal: {payload: [-4.7321, 8.1962, 3.0]}
  horizon: 5.0
  dt: 0.1
  integrator: euler
obstacles:
  d_safe: 0.1
  ground: {z: 0.0}
  spheres:
    - {name: moving sphere, center: [0.0, 6.46, 3.0], radius: 0.5, velocity: [0.0, 1.2, 0.0]}
bounds:                        # paper
  d4: [0.0, 5.0]
  d6: [0.0, 2.0]
  d8: [0.0, 1.6]
  phi_max_deg: 10.0
  u_min: [-1.0e6, -1.0e6, -1.0e6, -1.0e6]
  u_max: [1.0e6, 1.0e6, 1.0e6, 1.0e6]
weights:
  Q: 1.0                       # Q = I (paper)
  Qf: 10000.0                  # ours: a firmer terminal weight (the goal within 2 cm)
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
