# The documentation site: `make docs` builds it into site/ (mkdocs build --strict).
site_name: dereps
site_description: Multi-arm robot skills from demonstrations (ProMP), improved by policy search
repo_name: dereps
docs_dir: docs
site_dir: site
strict: true
# The benchmark records under results/ are not in the navigation: they are built and
# reached from the links of results.md.
not_in_nav: |
  /results/**
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_if_no_docstring: false
            merge_init_into_class: true
nav:
  - Home: index.md
  - Usage: usage.md
  - Frames and limits: frames.md
  - Export: export.md
  - Demonstrations: demonstrations.md
  - Figures: figures.md
  - Method: method.md
  - How the paper is read: paper-notes.md
  - Results: results.md
  - Space robots: space.md
  - Arms: arms.md
  - Speed: speed.md
  - Reliability: reliability.md
  - Development: development.md
  - API reference: reference.md
