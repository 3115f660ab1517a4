# Documentation site: `make docs` builds it into site/; tests/test_docs.py runs `mkdocs build --strict`.
site_name: mamihoi
site_description: MaMi-HOI adapters (GAPA, KHA) and a CHOIS-style diffusion pipeline for 3D human-object interaction, on PyTorch Lightning
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false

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
  - pymdownx.highlight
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
            docstring_style: google
            # The docstrings document several parameters on one line ("a, b: ..."); the signature carries the types.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            merge_init_into_class: true
            separate_signature: false
            show_signature_annotations: true
            heading_level: 2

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
  - Install: install.md
  - Quickstart: quickstart.md
  - Tutorials:
      - Adapters on your DiT: tutorials/adapters-on-your-dit.md
      - Train on FullBodyManipulation: tutorials/train-fullbody.md
      - Fine-tune adapters on a baseline: tutorials/finetune-adapters.md
      - Generate and view: tutorials/generate-and-view.md
  - Concepts:
      - Representation and data flow: concepts/representation.md
      - Data, windows and caches: concepts/data.md
      - Adapters: concepts/adapters.md
      - Denoiser: concepts/denoiser.md
      - Diffusion and samplers: concepts/diffusion.md
      - Feature probe: concepts/feature-probe.md
      - Body and geometry: concepts/body-geometry.md
      - Configs and CLI: concepts/configs-cli.md
      - Outputs and run folders: concepts/outputs.md
      - Contracts between packages: internals.md
      - Layers: concepts/layout.md
      - Viewer: concepts/viewer.md
  - Benchmarks:
      - Cost, GAPA, data, metrics: benchmarks.md
      - Samplers, training, long sequences: benchmarks-sampling.md
      - Ablation study (synthetic): benchmarks-ablation.md
      - Samplers and probe on the study's models: benchmarks-study-models.md
  - Metrics: metrics.md
  - Perceptual metrics: metrics-perceptual.md
  - Differences from the release: differences-from-release.md
  - Glossary: glossary.md
  - API reference:
      - adapters: reference/adapters.md
      - body: reference/body.md
      - format: reference/format.md
      - data: reference/data.md
      - synthetic: reference/synthetic.md
      - models: reference/models.md
      - diffusion: reference/diffusion.md
      - metrics: reference/metrics.md
      - analysis: reference/analysis.md
      - viz: reference/viz.md
      - lightning: reference/lightning.md
      - pipeline: reference/pipeline.md
