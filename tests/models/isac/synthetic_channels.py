"""A small synthetic street-canyon channel generator for the learned-model tests (no ray tracing).

Image-method multipath in a straight street (walls at ``y = ±15`` m, ground at ``z = 0``): LOS,
one reflection off each wall and the ground reflection, each with its absolute delay and its angle
at a 16-element half-wavelength ULA along x at the BS (-32, 12, 35), over 400 subcarriers at
250 kHz around 3 GHz. The LOS is attenuated by 20 dB for ``x > 20`` (a blocked zone), so the
localization variance depends on position. Amplitudes are dimensionless path gains, and the noise
variance per subcarrier (23 dBm over 400 subcarriers, −174 dBm/Hz) is returned beside them, which
is the layout of the ray-traced dataset (``data/*/channels.h5``).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from fgraph_models.isac.radio.dataset import FORMAT

C_LIGHT = 299_792_458.0
F_C = 3e9
SPACING = 250e3
BS = np.array([-32.0, 12.0, 35.0])
WALL_Y = 15.0
ME_HEIGHT = 1.5


def noise_variance_per_subcarrier() -> float:
    """Noise variance over transmit power per subcarrier (23 dBm / 400, −174 dBm/Hz · 250 kHz)."""
    p_sc = 10 ** ((23 - 30) / 10) / 400
    n_sc = 10 ** ((-174 - 30) / 10) * SPACING
    return n_sc / p_sc


def synthetic_cfr(positions: np.ndarray) -> np.ndarray:
    """Noiseless CFR ``(n, 16, 400)`` complex64 at ME positions ``(n, 2)``."""
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[0]
    me = np.column_stack([positions, np.full(n, ME_HEIGHT)])
    images = [me]  # LOS and image sources of the ME (mirror the receiver)
    for wall in (WALL_Y, -WALL_Y):
        img = me.copy()
        img[:, 1] = 2 * wall - img[:, 1]
        images.append(img)
    ground = me.copy()
    ground[:, 2] = -ground[:, 2]
    images.append(ground)
    gamma = np.array([1.0, 0.5, 0.5, 0.3])
    lam = C_LIGHT / F_C
    freqs = F_C + (np.arange(400) - 200) * SPACING
    antenna = np.arange(16)
    cfr = np.zeros((n, 16, 400), dtype=np.complex128)
    for p, img in enumerate(images):
        vec = img - BS
        dist = np.linalg.norm(vec, axis=1)
        tau = dist / C_LIGHT
        amp = gamma[p] * lam / (4 * np.pi * dist)
        if p == 0:
            amp = np.where(positions[:, 0] > 20, amp * 0.1, amp)
        cos_axis = vec[:, 0] / dist  # direction cosine along the array axis (x)
        steer = np.exp(-1j * np.pi * antenna[None, :] * cos_axis[:, None])
        phase = np.exp(-2j * np.pi * freqs[None, :] * tau[:, None])
        cfr += amp[:, None, None] * steer[:, :, None] * phase[:, None, :]
    return cfr.astype(np.complex64)


def sample_positions(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform positions on the street: x in [-55, 55], y in [-10, 10]."""
    return np.column_stack([rng.uniform(-55, 55, n), rng.uniform(-10, 10, n)])


def write_dataset(path: Path, sizes: dict[str, int], seed: int = 0) -> Path:
    """Write ``channels.h5`` with groups of the given sizes, laid out like the real dataset."""
    rng = np.random.default_rng(seed)
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    with h5py.File(path / "channels.h5", "w") as f:
        f.attrs["format"] = FORMAT  # what the dataset loader checks first
        f.attrs["noise_variance_per_subcarrier"] = noise_variance_per_subcarrier()
        f.attrs["subcarrier_spacing_hz"] = SPACING
        f.attrs["num_subcarriers"] = 400
        for name, size in sizes.items():
            pos = sample_positions(size, rng)
            g = f.create_group(name)
            g.create_dataset("positions", data=pos)
            g.create_dataset("cfr", data=synthetic_cfr(pos))
    return path / "channels.h5"
