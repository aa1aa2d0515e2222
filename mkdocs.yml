site_name: codesign
site_description: Control co-design through solutions of the Hamilton–Jacobi–Bellman equation
repo_url: ""
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]
hooks:
  - docs/hooks.py
nav:
  - Getting started: index.md
  - Writing a problem: problems.md
  - Choosing a solver: solvers.md
  - The checks behind a result: checks.md
  - The result folder: result-folder.md
  - Deploying the controller: export.md
  - Command line: cli.md
  - API reference: api.md
  - Results: results.md
  - How the code is laid out: architecture.md
  - Design notes:
      - The PINN's defaults: notes/pinn-defaults.md
      - Nested PINN runs and the polish: notes/nested-pinn.md
      - Speed: notes/speed.md
      - The self-check: notes/self-check.md
      - References: notes/references.md
      - Bounded inputs: notes/bounded.md
  - Changelog: changelog.md
