# The documentation site: `make docs` (mkdocs build --strict) writes it to site/.
# README.md, CONTRIBUTING.md and CHANGELOG.md stay at the top of the repository, where GitHub
# shows them; tools/mkdocs_hooks.py adds them to the site as index, contributing and
# changelog pages, their links rewritten for it.
site_name: kbplan
site_description: Trajectory planning for hydraulic knuckle boom cranes
docs_dir: docs
site_dir: site
strict: true
hooks:
  - tools/mkdocs_hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - toc.follow
    - content.code.copy
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - md_in_html
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - Guide:
      - Scenario format: scenario.md
      - Result file: result-file.md
      - Executing plans: execution.md
      - Robust plans: robust.md
      - Replanning in the loop: mpc.md
      - Batch sweeps: sweeps.md
      - Across the workspace: workspace.md
      - Sharing a plan: report.md
      - Command line conventions: cli.md
  - Background:
      - The crane model: model.md
      - The planning problem: problem.md
      - The constrained optimum: optimum.md
      - The paper and our results: paper.md
      - The shipped cranes: default-crane.md
      - Speed: speed.md
      - Compiled code: compile.md
  - API reference: api.md
  - Development:
      - Contributing: contributing.md
      - Testing: testing.md
      - Mutation testing: mutation.md
      - Changelog: changelog.md
