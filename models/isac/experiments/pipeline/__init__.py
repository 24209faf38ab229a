"""``isac reproduce``: the paper's experiment as a resumable pipeline of content-keyed stages.

dataset → training → evaluation → table → horizon → trajectory → report. See
:mod:`fgraph_models.isac.experiments.pipeline.runner` for keys, skipping and resuming,
:mod:`fgraph_models.isac.experiments.pipeline.stages` for the stages, and
:mod:`fgraph_models.isac.experiments.pipeline.presets` for the ``tiny`` / ``quick`` / ``paper``
configurations and ``CONFIG.toml`` files.
"""

from fgraph_models.isac.experiments.pipeline.hashing import config_hash
from fgraph_models.isac.experiments.pipeline.presets import PRESETS, load, preset
from fgraph_models.isac.experiments.pipeline.runner import (
    PipelineResult,
    Stage,
    StageContext,
    read_manifest,
    run_pipeline,
    stage_keys,
)

__all__ = ["PRESETS", "PipelineResult", "Stage", "StageContext", "config_hash", "load",
           "preset", "read_manifest", "run_pipeline", "stage_keys"]
