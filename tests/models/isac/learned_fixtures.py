"""Shared tiny datasets and trained models for the learned-model tests (built once per process)."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from fgraph_models.isac.learning.training import TrainConfig, train
from tests.models.isac.synthetic_channels import write_dataset

TINY_SIZES = {"stage1": 24, "stage2": 12, "test": 10}


def tiny_config(**overrides) -> TrainConfig:
    # one thread: on a busy shared host two OpenMP threads wait on each other (≈10× slower)
    return TrainConfig.preset("tiny", n_delay=64, ckm_positions=16, num_threads=1, **overrides)


@functools.cache
def tiny_dataset() -> Path:
    """A synthetic ``channels.h5`` with 24/12/10 positions."""
    root = Path(tempfile.mkdtemp(prefix="fgraph_learned_data_"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    write_dataset(root, TINY_SIZES, seed=3)
    return root


@functools.cache
def tiny_models() -> Path:
    """A models folder trained on :func:`tiny_dataset` with the tiny preset."""
    out = Path(tempfile.mkdtemp(prefix="fgraph_learned_models_"))
    atexit.register(shutil.rmtree, out, ignore_errors=True)
    return train(tiny_dataset(), out, tiny_config())
