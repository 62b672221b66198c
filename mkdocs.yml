site_name: vizcraft
site_description: Data-driven content creation - reshape people in photos and video, augment pose datasets, blend 3D models, assign materials.
docs_dir: docs
theme:
  name: mkdocs
hooks:
  - scripts/mkdocs_hooks.py
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Command line: cli.md
  - Tools:
      - Reshape: reshape.md
      - Augment: augment.md
      - Blend: blend.md
      - Materials: materials.md
      - Corpus and analysis: corpus.md
      - Web app: ui.md
      - Live mirror: live.md
      - Export to glTF: export.md
      - Blender add-on: addon.md
      - Dask cluster: cluster.md
  - Reference:
      - Python API: api.md
      - File formats: file-formats.md
      - Benchmarks: benchmarks.md
      - Architecture: architecture.md
