site_name: marine-shield
site_description: A PettingZoo env of underactuated marine vehicles and a robust CBF-FxT-CLF QP safety shield (Garg & Panagou).
repo_url: https://github.com/marine-shield/marine-shield
edit_uri: ""
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - The shield: shield.md
  - RL behind the shield: rl.md
  - Benchmarks: benchmarks.md
  - Results: results.md
  - Code layout: layout.md
  - API reference:
      - marine_env: api/marine_env.md
      - shields: api/shields.md
      - agents: api/agents.md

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

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

hooks:
  - docs/hooks/roles.py

exclude_docs: |
  /hooks/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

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
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
