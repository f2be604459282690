# The documentation site: `mkdocs build --strict` (CI runs it; needs the `docs` extra).
site_name: geosuction
site_description: Training-free suction grasp detection on RGB-D frames
repo_url: https://github.com/geosuction/geosuction
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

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
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]

validation:
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# No explicit nav: every docs/*.md is a page (index first, then by file name), so a
# new page can never be left out of the site.
