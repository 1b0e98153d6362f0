# Lower the payload into a truck bed: floor and four walls (boxes), kept clear of the payload and
# the cable (ours; kbplan issue 10).
name: truck_bed
description: >
  Slew the payload from 60 to 120 deg at radius 9.46 m and lower it into a truck bed (floor top
  at 0.8 m, walls up to 1.6 m): payload and cable clear the walls, nothing below the ground.
profile: paper                 # the schema defaults, no profile laid under (kbplan/ocp/profiles.py)
crane:
  preset: default
task:
  start: {payload: [4.7321, 8.1962, 3.0]}
  goal: {payload: [-4.7321, 8.1962, 1.2], outer_boom_angle_deg: -20.0}  # reachable at rest within the force bounds
  horizon: 6.0
  dt: 0.1
  integrator: euler
obstacles:
  d_safe: 0.1
  parts: [payload, cable]      # the bed is kept from the payload and the cable; the booms, far
                               # above it, are reported (clearance_parts)
  ground: {z: 0.0}
  boxes:                       # the bed, 2.6 m x 2.6 m outside, turned with the goal's bearing
    - {name: bed floor, center: [-4.7321, 8.1962, 0.4], size: [2.6, 2.6, 0.8], yaw_deg: 30.0}
    - {name: front wall, center: [-5.3571, 9.2787, 1.2], size: [2.6, 0.1, 0.8], yaw_deg: 30.0}
    - {name: back wall, center: [-4.1071, 7.1137, 1.2], size: [2.6, 0.1, 0.8], yaw_deg: 30.0}
    - {name: left wall, center: [-5.8146, 7.5712, 1.2], size: [0.1, 2.6, 0.8], yaw_deg: 30.0}
    - {name: right wall, center: [-3.6496, 8.8212, 1.2], size: [0.1, 2.6, 0.8], yaw_deg: 30.0}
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
