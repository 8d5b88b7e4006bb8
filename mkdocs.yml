site_name: fpcontrol
site_description: Control design for docking across flux-pinned interfaces
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      include: ["examples/*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_root_heading: true
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
nav:
  - Getting started: index.md
  - Physics and conventions:
      - Conventions: conventions.md
      - Linearization and Table II: linearization.md
      - A free target: free_target.md
  - Campaigns on Dask: campaigns.md
  - Examples:
      - Table I modes: examples/01_table1_modes.ipynb
      - Lab set-up, design and verification: examples/02_lab_gravity_design_and_verify.ipynb
      - CubeSat docking: examples/03_cubesat_docking.ipynb
      - Free target: examples/04_free_target.ipynb
  - API reference:
      - Top level: api/index.md
      - Plant: api/plant.md
      - Design files: api/design.md
      - Controllers: api/controllers.md
      - Verification: api/verify.md
      - Reports and plots: api/report.md
