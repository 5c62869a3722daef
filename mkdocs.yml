# The documentation site: pip install -e ".[docs]" && mkdocs build --strict
# (docs/developer/documentation.md says why mkdocs-material and how the reference is generated).
site_name: deto_lammps
site_description: Discrete Element Topology Optimisation (DETO) driven by LAMMPS
docs_dir: docs
site_dir: build/site          # /build/ is ignored by git
use_directory_urls: false   # page.html, not page/: links work from file:// (no server)
strict: true

theme:
  name: material
  font: false                 # no web-font download: the system's fonts
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - search.suggest
    - search.highlight
    - content.code.copy

plugins:
  - search                    # material's search: the index is built here, searched in the browser
  - offline                   # material's: the search index inlined as a script, so search works from file://

extra:
  polyfills:                  # the offline plugin's iframe-worker shim from the repository, not a CDN
    - javascripts/iframe-worker-shim.js

extra_css:
  - stylesheets/reference.css # the reference tables' first column: key names never broken mid-word

hooks:
  - docs/gen_reference.py     # generates reference/case-file.md and reference/cli.md from the code

exclude_docs: |
  *.py
  __pycache__/

markdown_extensions:
  - tables
  - attr_list
  - md_in_html                # the <div class="reference-keys" markdown> around generated tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Guides:
      - Getting started: guides/getting-started.md
      - Cases and selectors: guides/cases-and-selectors.md
      - Outputs and OVITO: guides/outputs.md
      - Parameter sweeps: guides/sweeps.md
      - MPI and clusters: guides/mpi-and-clusters.md
      - LAMMPS versions and site builds: guides/site-lammps.md
      - Stopping and continuing runs: guides/stopping-and-continuing.md
      - Load cases and passive regions: guides/load-cases-and-passive-regions.md
      - Displacement control and curves: guides/displacement-control.md
      - Fracture of a design (BPM): guides/fracture.md
      - Three dimensions: guides/three-dimensions.md
      - Design domains and symmetry: guides/domains-and-symmetry.md
      - Bond laws: guides/bond-laws.md
      - Objectives, mechanisms, MMA and projection: guides/objectives.md
      - Export to plain LAMMPS: guides/export.md
  - Reference:
      - Case file: reference/case-file.md
      - Command line: reference/cli.md
      - JSON Schema for editors: reference/schema.md
  - Validation:
      - Overview: validation/index.md
      - The paper's results: validation/paper.md
      - "Part 2: bond laws under displacement control": validation/part2.md
      - Extremes matrix: validation/extremes.md
      - Load cases and passive regions: validation/load_cases.md
      - Three dimensions: validation/three_d.md
      - Bond laws: validation/bond_laws.md
      - Model only what a scene requires: validation/scene_trade.md
      - "Strength: a strain-constrained L-bracket": validation/strength.md
  - Performance: performance.md
  - Developer notes:
      - Architecture: developer/architecture.md
      - Adding a response: developer/adding-a-response.md
      - Driving LAMMPS from Python: developer/lammps.md
      - Design notes: developer/design-notes.md
      - Documentation: developer/documentation.md
      - Testing: developer/testing.md
