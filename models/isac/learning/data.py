"""Reading the ray-traced dataset for training and evaluation, and drawing measurement noise.

The dataset layout is the contract of ``docs/architecture.md``: ``DIR/channels.h5`` with groups
``stage1``, ``stage2``, ``test``, each holding ``positions (n, 2) float64`` and the noiseless
``cfr (n, 16, 400) complex64``; the root attributes carry the noise power per subcarrier. The CFR
is stored noiseless so every epoch (and every closed-loop step) sees a fresh noise draw
(:func:`add_noise`): circularly symmetric complex Gaussian, variance ``noise_var`` per entry.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgraph_models.isac.radio.features import check_cfr

SPLITS = ("stage1", "stage2", "test")
#: Root attributes that may hold the noise variance per subcarrier, relative to the CFR's units.
NOISE_ATTRS = (
    "noise_variance_per_subcarrier",
    "noise_var_per_subcarrier",
    "noise_variance",
    "noise_var",
)


@dataclass(frozen=True)
class ChannelSplit:
    """One split of the dataset: positions ``(n, 2)`` and noiseless CFRs ``(n, 16, 400)``."""

    name: str
    positions: np.ndarray
    cfr: np.ndarray

    def __len__(self) -> int:
        return self.positions.shape[0]


def dataset_file(data_dir: Path | str) -> Path:
    """``DIR/channels.h5``; ``ValueError`` if it does not exist."""
    path = Path(data_dir) / "channels.h5"
    if not path.is_file():
        raise ValueError(f"dataset file {path} does not exist (expected DIR/channels.h5)")
    return path


def _open(path: Path):
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"dataset file {path} cannot be read as HDF5: {err}") from err


def noise_variance(data_dir: Path | str) -> float:
    """The noise variance per subcarrier (in the CFR's squared units) from the root attributes."""
    path = dataset_file(data_dir)
    with _open(path) as f:
        for key in NOISE_ATTRS:
            if key in f.attrs:
                value = float(np.asarray(f.attrs[key]).reshape(-1)[0])
                if not (np.isfinite(value) and value > 0):
                    raise ValueError(f"dataset file {path}: attribute {key}={value} must be > 0")
                return value
        raise ValueError(
            f"dataset file {path} has none of the noise attributes {NOISE_ATTRS}; "
            f"found {sorted(f.attrs)}"
        )


def load_split(data_dir: Path | str, name: str, limit: int | None = None) -> ChannelSplit:
    """Read split ``name`` (first ``limit`` samples if given), validated: shapes, finite values."""
    if name not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {name!r}")
    path = dataset_file(data_dir)
    with _open(path) as f:
        if name not in f:
            raise ValueError(f"dataset file {path} has no group {name!r} (found {sorted(f)})")
        group = f[name]
        for key in ("positions", "cfr"):
            if key not in group:
                raise ValueError(f"dataset file {path}: group {name!r} has no dataset {key!r}")
        stop = None if limit is None else int(limit)
        positions = np.asarray(group["positions"][:stop], dtype=np.float64)
        cfr = np.asarray(group["cfr"][:stop])
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"{path}:{name}/positions must have shape (n, 2), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError(f"{path}:{name}/positions has NaN or infinite entries")
    cfr = check_cfr(cfr, f"{path}:{name}/cfr")
    if cfr.shape[0] != positions.shape[0]:
        raise ValueError(
            f"{path}:{name}: cfr has {cfr.shape[0]} samples but positions has {positions.shape[0]}"
        )
    if positions.shape[0] == 0:
        raise ValueError(f"{path}:{name} is empty")
    return ChannelSplit(name, positions, cfr)


def add_noise(cfr: np.ndarray, noise_var: float, rng: np.random.Generator) -> np.ndarray:
    """``cfr + w``, ``w ~ CN(0, noise_var)`` i.i.d. per antenna and subcarrier (complex64)."""
    scale = np.float32(np.sqrt(noise_var / 2.0))
    noise = rng.standard_normal((*cfr.shape, 2), dtype=np.float32) * scale
    return (cfr + (noise[..., 0] + 1j * noise[..., 1])).astype(np.complex64)
