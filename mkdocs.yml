site_name: fgraph
site_description: Factor-graph message passing, and an active-inference agent for closed-loop ISAC
repo_name: fgraph
docs_dir: docs
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - Messages: concepts/messages.md
      - Factors: concepts/factors.md
      - Schedules and decisions: concepts/schedules.md
      - The compiled core: concepts/core.md
      - Loopy graphs and free energy: concepts/loopy.md
  - Declaring a model: declaring-a-model.md
  - Nonlinear and learned factors: nonlinear.md
  - Variational message passing: variational.md
  - Testing a rule: testing-rules.md
  - Rendering: rendering.md
  - Active inference (EFE planning): active-inference.md
  - The ISAC agent:
      - Generative model and schedules: isac/model.md
      - Expected free energy: isac/efe.md
      - Closed loop and baselines: isac/closed-loop.md
      - Analytic sensor: isac/analytic-sensor.md
      - Results (analytic sensor): isac/results-analytic.md
      - Scene and channels: isac/scene-and-channels.md
      - Learned models: isac/learned-models.md
  - Reproduce the paper: reproduce.md
  - Extending the experiment: extending.md
  - Scale-out with Dask: scale-out.md
  - Architecture: architecture.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
