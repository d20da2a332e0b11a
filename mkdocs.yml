site_name: auvjax
site_description: Brute-force, proof-carrying evaluation of a backstepping AUV tracking controller (Yang & Li, IJCA 2016) in JAX
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false                  # no web fonts fetched: the site reads offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# docs/_ext holds the build's own code; docs/results is a link to the repository's results/, of
# which the pages show the figures only
exclude_docs: |
  /_ext/
  /results/**/*.*
  !/results/**/*.png

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            docstring_options:
              # types live in the signatures; "x0, k:" documents two parameters at once
              warn_missing_types: false
              warn_unknown_params: false
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Command line: cli.md
  - Sweep specs: spec.md
  - Studies:
      - The paper, reproduced: reproduce.md
      - Sweeps: sweep.md
      - "The explorer: click a cell, see its cases": explore.md
      - Comparing controllers: compare.md
      - Does it converge? One diagnosis: stability.md
      - Theorem 1, checked: check.md
      - ISS bounds: iss.md
      - Validity regions: regions.md
      - Rare failures: estimate.md
      - Worst cases by gradient: falsify.md
      - Certified error tubes: certify.md
      - Designing gains: tune.md
      - Robustness: robustness.md
      - The design model against REMUS 100: remus.md
      - "Missions: lines, lawnmowers, waypoints": missions.md
  - The model: model.md
  - REMUS 100: remus100.md
  - REMUS 100 speed: remus_speed.md
  - Your own controller: controller.md
  - The library: library.md
  - Performance: performance.md
  - Testing: testing.md
  - API reference: api.md
  - Changelog: changelog.md
