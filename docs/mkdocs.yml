site_name: subdiv_jax
site_description: Exact, differentiable evaluation of subdivision curves and surfaces in JAX
docs_dir: src
strict: true
hooks:
  - hooks/maths.py
  - hooks/roles.py
extra_css:
  - stylesheets/extra.css
theme:
  name: material
  font: false  # system fonts: the site loads nothing from the network
  features:
    - content.code.copy
    - toc.integrate  # the contents in the left column: room for code lines
markdown_extensions:
  - admonition
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
nav:
  - Home: index.md
  - The method: method.md
  - Curves: curves.md
  - Surface tables: surfaces.md
  - Surfaces in JAX: evaluation.md
  - Boundaries and sharp features: sharp.md
  - Adaptive tessellation: tessellation.md
  - Fitting cages to scans: fitting.md
  - Conventions: conventions.md
  - Benchmarks: benchmarks.md
  - API reference: api.md
