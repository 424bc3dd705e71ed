site_name: mdann
site_description: Learn, simulate and control constrained mechanical systems in Cartesian coordinates
repo_name: mdann
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Tutorial: tutorial.ipynb
  - The method: method.md
  - Systems: systems.md
  - Command line: cli.md
  - File formats: formats.md
  - Reproducing the paper: reproduction.md
  - API reference: api.md
  - Architecture: architecture.md
hooks:
  - docs/hooks/cli_help.py
plugins:
  - search
  - mkdocs-jupyter:
      execute: false  # tests/test_docs.py executes the notebook; the site shows it as written
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
exclude_docs: |
  hooks/
