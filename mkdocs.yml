site_name: stiffopt
site_description: Spatio-temporal optimal control of hybrid robots with variable stiffness actuation, in JAX
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: indigo

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
      dedent_subsections: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true

not_in_nav: |
  report.html

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Architecture: design.md
  - Tutorials:
      - "Your own robot: a pendulum swing-up": tutorials/pendulum.md
      - A hop with an impact: tutorials/hopping.md
      - Validating a plan: tutorials/validation.md
      - "Re-planning with MPC": tutorials/mpc.md
      - "A sweep on Dask, then co-design": tutorials/sweep.md
  - How-to:
      - "Task files: every key": howto/task-files.md
      - Choose N and the integrator: howto/discretization.md
      - Initial guesses and multi-start: howto/initial-guesses.md
      - "Infeasible starts: a state guess (multiple shooting)": howto/infeasible-starts.md
      - Calibrating unstated weights: howto/calibration.md
      - Bounds: howto/bounds.md
      - Export to a robot at 1 kHz: howto/export.md
      - Save and load: howto/save-load.md
      - "Sweeps on Dask: choices and measurements": sweep.md
      - Co-design and the design study: codesign.md
  - The paper:
      - Experiments, paper vs ours: paper.md
      - Findings: findings.md
      - Collected report: report.md
      - Euler vs RK4 study: discretization.md
      - Modelling and numerical choices: choices.md
  - API reference: api.md
