# The documentation site: `make docs` builds it into build/site (strict: any
# warning fails the build). The reference pages and the results are made at
# build time by docs/hooks.py; nothing generated is committed.
site_name: wmrslip
site_description: From paper to firmware for an observer-based adaptive WMR controller under wheel slip
docs_dir: docs
site_dir: build/site
strict: true
use_directory_urls: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py

exclude_docs: |
  hooks.py
  __pycache__/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Configuration files: configuration.md
  - Design:
      - Verification: design/verification.md
      - The paper's errata: design/errata.md
      - The composite law: design/composite-law.md
      - Gyro bias: design/gyro-bias.md
      - Choices where the paper is silent: design/choices.md
      - Limits: design/limits.md
  - Simulation: simulation.md
  - Sweeps and tuning: sweeps-and-tuning.md
  - Replay of recorded logs: replay.md
  - Embedding the C: embedding.md
  - Checks: checks.md
  - Internals: internals.md
  - Results: results.md
  - Reference:
      - CLI: reference/cli.md
      - Configuration: reference/configuration.md
