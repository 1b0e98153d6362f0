# The regression suite CI runs (through `make test`). `slow: true` cases run only with
# `kbplan regress --all` (`make regress`). A case: scenario, backend, optional `set`
# (overrides, as `kbplan solve --set`) and `name` (the baseline's file name).
cases:
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: ddp}
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: "ddp:fixed"}
  # the interior-point mode (the hard-constrained optimum, docs/optimum.md) and the goal as a
  # constraint with the paper's weights (its own cost library: a first compile of ~1 min)
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: "ddp:interior"}
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: ddp,
     set: [task.goal_constraint=true, task.goal_tolerance=0.02],
     name: paper_static_obstacles__ddp_goal, slow: true}
  - {scenario: scenarios/paper_no_obstacles.yaml, backend: ddp}
  - {scenario: scenarios/static_obstacles_cable.yaml, backend: ddp}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: ddp}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: ipopt}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: "ipopt:dae_index1"}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: "ipopt:baumgarte"}
  # RK4: the first compile of its derivatives is long, so it is kept out of CI
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: ddp, set: [task.integrator=rk4],
     name: paper_static_obstacles__ddp_rk4, slow: true}
  # the whole crane kept clear (column, booms, cylinders, cable, payload, ground)
  - {scenario: scenarios/paper_static_obstacles_whole_crane.yaml, backend: ddp}
  - {scenario: scenarios/moving_obstacle.yaml, backend: ddp}
  - {scenario: scenarios/wall_and_ground.yaml, backend: ddp, slow: true}
  - {scenario: scenarios/truck_bed.yaml, backend: ddp, slow: true}
  # the executable settings (RK4, first-order hold, rate bounds, smooth cost, margins); its
  # first compile takes minutes, so it is kept out of CI like the RK4 case
  - {scenario: scenarios/static_obstacles_executable.yaml, backend: ddp, slow: true}
