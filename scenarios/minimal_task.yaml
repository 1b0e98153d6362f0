# The smallest scenario: the crane and its payload, where from, where to, how long, what to
# avoid. Every other setting is the default profile's, executable (kbplan/ocp/profiles.py).
name: minimal_task
description: The starting point - the task alone; every other setting from the default profile.
crane: {preset: default, overrides: {payload: {mass: 4000.0}}}
task:
  start: {payload: [4.7321, 8.1962, 3.0]}
  goal: {payload: [-4.7321, 8.1962, 3.0]}
  horizon: 5.0
obstacles:
  spheres:
    - {name: obstacle 1, center: [0.0, 10.0, 3.0], radius: 0.9}
    - {name: obstacle 2, center: [-2.0, 8.5, 3.0], radius: 0.7}
    - {name: obstacle 3, center: [2.0, 9.3, 4.0], radius: 0.7}
