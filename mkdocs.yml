# The documentation site: `mkdocs build --strict` (the docs extra; .ci/run builds it), `mkdocs serve` to preview.
site_name: nfarm
site_description: Neuro-fuzzy control of a three-link robotic arm past an obstacle (Kelly, Challoo et al., 1996), reproduced and extended
docs_dir: docs
site_dir: site
# results tables rendered from benchmarks/results/*.json at build time: <!-- results-table: NAME PATH --> markers
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
watch:
  - benchmarks/results
theme:
  name: material
  features:
    - navigation.footer
    - navigation.top
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]  # the repository root: docs/changelog.md includes CHANGELOG.md
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]  # read statically by griffe: nothing is imported
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 4
            members_order: source
            docstring_style: google
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
# data-flow order: the task, what was found, how, what is built on it, how it is made
nav:
  - Home: index.md
  - The task: task.md
  - Results and the paper's claims: results.md
  - The flagship and its ablations: flagship.md
  - Readable rules: rules.md
  - What you would use instead (peers): peers.md
  - Studies (samples, grids, Ray): studies.md
  - The studio: studio.md
  - The ecosystem: ecosystem.md
  - Demonstrations as Minari datasets: datasets.md
  - Performance: performance.md
  - Reliability and safety: reliability.md
  - Sensor noise and clearance: noise.md
  - Worlds beyond the paper: worlds.md
  - Architecture and layout: architecture.md
  - Python API: api.md
  - Changelog: changelog.md
