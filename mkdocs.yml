site_name: slamkit
site_description: RGB-D mapping without odometry, as a plugin-based SLAM frontend
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
nav:
  - Home: index.md
  - User guide:
      - Running slamkit: guide/running.md
      - Your own data: guide/own-data.md
      - RGB-D cameras: guide/sensors.md
      - Configuration: guide/configuration.md
      - Comparing variants: guide/comparing.md
      - Watching a run: guide/viewing.md
      - Streaming to a server: guide/streaming.md
      - Maps that last: guide/maps.md
      - The surface (a mesh): guide/surface.md
      - From Python: guide/python.md
      - Commands: guide/commands.md
  - Writing a plugin: plugins.md
  - Architecture: architecture.md
  - Calibration: calibration.md
  - Recording format: recording_format.md
  - Map file format: map_format.md
  - Reliability: reliability.md
  - Benchmarks:
      - Overview: benchmarks/index.md
      - Pipeline: benchmarks/pipeline.md
      - Depth latency: benchmarks/depth_latency.md
      - Accuracy (bundle adjustment): benchmarks/accuracy.md
      - Deterministic mapping: benchmarks/determinism.md
      - Four start frames: benchmarks/starts.md
      - Sensor models: benchmarks/sensor_models.md
      - Faster motion: benchmarks/stride.md
      - Long runs: benchmarks/scaling.md
      - Keyframe memory: benchmarks/keyframe_memory.md
      - Registration: benchmarks/registration.md
      - Recording: benchmarks/recording.md
      - The thesis's ICP study: benchmarks/thesis_study.md
      - Comparisons on Ray: benchmarks/ray.md
      - A recording played as a live sensor: benchmarks/playback.md
      - Streaming to a server: benchmarks/network.md
      - What a live view costs: benchmarks/view.md
      - Place recognition: benchmarks/place_recognition.md
      - Maps across sessions: benchmarks/maps.md
      - The surface: benchmarks/surface.md
      - RealSense depth to colour: benchmarks/realsense_align.md
  - Research notes: research.md
  - API reference:
      - slamkit: reference/slamkit.md
      - slamkit.plugin: reference/plugin.md
      - Sessions and runs: reference/session.md
      - Plugin contract: reference/contract.md
      - Core values: reference/core.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - griffe_pydantic:
                  schema: false
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
exclude_docs: |
  examples/**/__pycache__/
