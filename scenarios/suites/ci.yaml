# The regression suite CI runs (through `make test`). `slow: true` cases run only with
# `kbplan regress --all` (`make regress`).
cases:
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: ddp}
  - {scenario: scenarios/paper_static_obstacles.yaml, backend: "ddp:fixed"}
  - {scenario: scenarios/paper_no_obstacles.yaml, backend: ddp}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: ddp}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: ipopt, slow: true}
  - {scenario: scenarios/paper_ipopt_comparison.yaml, backend: "ipopt:baumgarte", slow: true}
