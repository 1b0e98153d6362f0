# Monte Carlo robustness of the executable plan (seeded: the same 60 cases every time): the
# spheres' placement varies the plan, the payload's true mass varies its execution with the
# tracking law on the continuous crane.
#   kbplan sweep scenarios/sweeps/executable_monte_carlo.yaml  # results/sweeps/executable_monte_carlo/
name: executable_monte_carlo
description: >
  Each sphere's centre moved by up to +-0.3 m in x and y from
  scenarios/static_obstacles_executable.yaml (planned with DDP in reduced coordinates), and the
  plan executed with the tracking law (TV-LQR on the force rates) on the continuous crane (RK4
  at 1 ms) with the payload's mass 0.9 .. 1.1 times the planned one; 60 seeded samples.
base: ../static_obstacles_executable.yaml
backends: [ddp]
set:
  - "verify=[{name: executed, feedback: track}]"          # one execution case per plan
sample:
  count: 60
  seed: 2026
  fields:
    verify[0].mass_scale: [0.9, 1.1]                      # true payload mass / planned
    obstacles.spheres[0].center[0]: {offset: [-0.3, 0.3]} # m, added to the base centre
    obstacles.spheres[0].center[1]: {offset: [-0.3, 0.3]}
    obstacles.spheres[1].center[0]: {offset: [-0.3, 0.3]}
    obstacles.spheres[1].center[1]: {offset: [-0.3, 0.3]}
    obstacles.spheres[2].center[0]: {offset: [-0.3, 0.3]}
    obstacles.spheres[2].center[1]: {offset: [-0.3, 0.3]}
invalid: record
