site_name: probgrasp
site_description: Sensor-based grasp planning under object-pose uncertainty
repo_name: probgrasp
docs_dir: docs
strict: true
exclude_docs: |
  _ext/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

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
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_css:
  - stylesheets/extra.css

extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/_ext/griffe_doctest.py:DoctestFences
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/index.md
      - Writing priors: tutorials/priors.md
      - Updating a belief by hand: tutorials/belief-by-hand.md
      - Your own object from a mesh: tutorials/own-object.md
      - Running and reading a study: tutorials/study.md
      - Viewing and querying a recording: tutorials/recordings.md
      - Sweeps on Ray: tutorials/ray.md
  - Concepts:
      - The generative model: concepts/model.md
      - Inference: concepts/inference.md
      - Planners: concepts/planners.md
      - Calibration: concepts/calibration.md
      - Glossary: concepts/glossary.md
  - User guide:
      - Simulating a grasp: guide/simulation.md
      - Learned models: guide/models.md
      - Installing elsewhere, and your own objects: guide/own-objects.md
      - Priors: guide/priors.md
      - Episodes and studies: guide/studies.md
      - Which object is it?: guide/identity.md
      - "Worlds: PyBullet, MuJoCo, replays": guide/worlds.md
      - Connecting a real hand: guide/real-hand.md
      - What is validated: guide/validation.md
      - Repository layout: guide/layout.md
  - API reference:
      - api/index.md
      - The front door: api/front-door.md
      - Poses and grasps: api/pose.md
      - Priors: api/priors.md
      - The Pyro model: api/model.md
      - The belief: api/belief.md
      - Planning: api/planning.md
      - Episodes and recordings: api/episode.md
      - Worlds and the simulator: api/sim.md
      - Learned models: api/gp.md
      - Identity: api/identity.md
      - Sweeps and studies: api/runtime.md
  - Results:
      - results/index.md
      - Model accuracy: results/accuracy.md
      - Belief against the grid: results/belief.md
      - Calibration: results/calibration.md
      - The study: results/study.md
      - Identity: results/identity.md
      - Benchmarks: results/benchmarks.md
  - Notes:
      - notes/index.md
      - "2026-12-13: the sensor model's structure (steps 1-5)": notes/2026-12-13-sensor-structure.md
      - "2026-12-13: a pose error shared by an attempt (step 6)": notes/2026-12-13-pose-offset.md
      - "2026-12-14: the model, not the sampler (steps 7-10)": notes/2026-12-14-model-not-sampler.md
      - "2026-12-14: bridging against the grid": notes/2026-12-14-bridging-grid.md
      - "2026-12-17: stretching the likelihood (steps 11-14)": notes/2026-12-17-stretch.md
      - "2026-12-17: the identity's learning rate": notes/2026-12-17-identity-rate.md
      - "2026-12-18: off-centre peaks and a far rate (steps 15-18)": notes/2026-12-18-offsets-and-rates.md
      - "2026-12-19: bridged beliefs and a third seed (steps 19-21)": notes/2026-12-19-bridging.md
      - "2026-12-19: what the study showed": notes/2026-12-19-study.md
      - "2026-12-19: where the time goes": notes/2026-12-19-performance.md
      - "2026-12-19: how the current checkpoints were built": notes/2026-12-19-checkpoint-recipe.md
      - "2026-12-23: one likelihood with the error it has": notes/2026-12-23-joint-likelihood.md
      - "2026-12-23: room for information, against an oracle": notes/2026-12-23-oracle.md
      - "2026-12-23: where information pays, a regime sweep": notes/2026-12-23-regime-sweep.md
      - "2026-12-23: the fair options one by one, and why no planner takes the room": notes/2026-12-23-fair-options.md
      - "2026-12-24: does the belief know how likely its grasps are to hold?": notes/2026-12-24-belief-rates-its-grasps.md
      - "2026-12-23: without PyBullet, and the box in MuJoCo": notes/2026-12-23-without-pybullet.md
  - Changelog: changelog.md
