site_name: voi-sweep
site_description: Value-of-information scheduling for networked control, swept on Dask
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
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
  - Model: model.md
  - Method: method.md
  - Accuracy: accuracy.md
  - The sweep file: sweep-file.md
  - The dataset: dataset.md
  - The service: service.md
  - Deployment: deployment.md
  - Configuration: configuration.md
  - Performance: performance.md
  - Development: development.md
