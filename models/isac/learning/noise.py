"""Measurement noise for training and evaluation: a fresh complex Gaussian draw per call.

The dataset stores the CFR noiseless (:mod:`fgraph_models.isac.radio.dataset`, which also reads
the noise variance per subcarrier), so every epoch and every closed-loop step sees a fresh draw:
circularly symmetric complex Gaussian, variance ``noise_var`` per entry.
"""

from __future__ import annotations

import numpy as np


def add_noise(cfr: np.ndarray, noise_var: float, rng: np.random.Generator) -> np.ndarray:
    """``cfr + w``, ``w ~ CN(0, noise_var)`` i.i.d. per antenna and subcarrier (complex64)."""
    scale = np.float32(np.sqrt(noise_var / 2.0))
    noise = rng.standard_normal((*cfr.shape, 2), dtype=np.float32) * scale
    return (cfr + (noise[..., 0] + 1j * noise[..., 1])).astype(np.complex64)
