site_name: feh_jax
site_description: A differentiable JAX simulator of cantilever flow energy harvesters with C-shaped vibration inducers
repo_name: feh_jax
strict: true
# Broken links and anchors between pages fail the --strict build too.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      primary: teal
      toggle: { icon: material/weather-night, name: Dark mode }
    - scheme: slate
      primary: teal
      toggle: { icon: material/weather-sunny, name: Light mode }

hooks:
  - docs/_hooks.py

# The hook and the notebooks' jupytext sources are not pages.
exclude_docs: |
  _hooks.py
  notebooks/*.py
  notebooks/out_*/

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs
  - mkdocs-jupyter:
      # The stored .ipynb outputs are shown; `python3 quickstart.py notebooks` re-executes them.
      execute: false
      include: ["*.ipynb"]
      include_source: false
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are Markdown with **Arguments:** / **Returns:** (as diffrax's).
            docstring_style: null
            # [`Harvester`][] in a docstring resolves through the names its module imports.
            scoped_crossrefs: true
            show_root_heading: true
            show_root_full_path: true
            show_root_toc_entry: true
            show_source: false
            show_bases: true
            separate_signature: true
            show_signature_annotations: false
            members_order: source
            merge_init_into_class: true
            heading_level: 2
            show_symbol_type_heading: true
            show_symbol_type_toc: true

nav:
  - Home: index.md
  - Using feh_jax: usage.md
  - The model:
      - model/index.md
      - Beam and modes: model/beam.md
      - Force table and forcing: model/forcing.md
      - The modal equation and its effects: model/equation.md
      - Power balance: model/power.md
  - Default values: defaults.md
  - Calibration: calibration.md
  - Discrepancy workflow: diagnosis.md
  - An open model: open-model.md
  - Sweeps and rest stability: sweeps.md
  - Orbits and continuation: continuation.md
  - Electromechanics: piezo.md
  - Trust: trust.md
  - What survives what: faults.md
  - Compilation: compilation.md
  - Design decisions and limitations: design.md
  - Tests and notebooks: testing.md
  - Notebooks:
      - Reproducing the paper: notebooks/01_reproduce_paper.ipynb
      - Calibration: notebooks/02_calibration.ipynb
      - Sweeps: notebooks/03_sweeps.ipynb
      - Discrepancy workflow: notebooks/04_discrepancy_workflow.ipynb
      - Continuation: notebooks/05_continuation.ipynb
      - Piezoelectric design: notebooks/06_piezo_design.ipynb
      - Voltage calibration and load sweeps: notebooks/07_voltage_calibration.ipynb
  - API reference:
      - api/model.md
      - api/effects.md
      - api/forcing.md
      - api/simulation.md
      - api/data.md
      - api/calibration.md
      - api/diagnosis.md
      - api/trust.md
      - api/sweeps.md
      - api/orbits.md
      - api/piezo.md
      - api/compilation.md
      - api/plots.md
      - api/internals.md
