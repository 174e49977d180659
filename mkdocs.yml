site_name: snake-stickslip
site_description: >-
  The wheeled three-link snake with Coulomb stick-slip (Yona & Or): the paper's hybrid model, a MuJoCo
  physics model, and the studies that hold them against each other.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce-paper.md
      - Your own gait through every command: tutorials/own-gait.md
      - A chain of N links: tutorials/chains.md
      - A map on a dask cluster: tutorials/dask-map.md
      - Reading the report and its verdicts: tutorials/reading-report.md
  - Findings against the paper: findings.md
  - Reference:
      - Gaits: gaits.md
      - Engines, slip %, floors, error bars: engines.md
      - Command line: cli.md
      - Scripting in Python: api.md
      - Python API: reference.md
      - JSON and CSV schema: schema.md
      - The geometric view: geometry.md
  - Design notes: design.md
  - Performance: performance.md

hooks:
  - docs/hooks/cli_reference.py

exclude_docs: |
  hooks/

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
