"""A sensor's locally measured error: its fixes at given positions over many noise draws.

At each position the sensor measures ``draws`` times with k (a ray-traced sensor traces the
channel once and draws the noise ``draws`` times, :meth:`RaytracedSensor.measure_draws`; any
other sensor measures the repeated positions). Per position:

- ``rmse``: sqrt of the mean over draws of ‖y − l‖² (metres);
- ``bias``: the error's mean over the draws, (x, y) — the part a filter cannot average out
  over consecutive steps at the same place;
- ``spread``: sqrt of the mean of ‖error − bias‖² (the noise-driven part);
- ``sigma``: sqrt of the mean reported variance per axis (what the sensor says of itself).

:func:`rank_correlation` is Spearman's ρ between two sequences (ties by average ranks), the
statistic the k trace reports between the chosen k and this error along the street.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LocalErrors", "local_errors", "rank_correlation"]


@dataclass(frozen=True)
class LocalErrors:
    """Per-position error statistics (see the module docstring); arrays over positions."""

    rmse: np.ndarray  # (n,)
    bias: np.ndarray  # (n, 2)
    spread: np.ndarray  # (n,)
    sigma: np.ndarray  # (n, 2)


def local_errors(sensor: Any, positions: np.ndarray, k: int | np.ndarray, draws: int,
                 rng: np.random.Generator) -> LocalErrors:
    """The sensor's error at ``positions (n, 2)`` with ``k`` (one value or ``(n,)``).

    Raises:
        ValueError: malformed positions, or ``draws`` not a positive integer.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or len(pos) == 0:
        raise ValueError(f"local_errors: positions must have shape (n, 2), got {pos.shape}")
    if int(draws) != draws or draws < 1:
        raise ValueError(f"local_errors: draws must be a positive integer, got {draws!r}")
    draws = int(draws)
    ks = np.broadcast_to(np.asarray(k, dtype=np.int64), (len(pos),)).copy()
    if hasattr(sensor, "measure_draws"):
        y, var = sensor.measure_draws(pos, ks, rng, draws)
    else:
        y, cov = sensor.measure(np.repeat(pos, draws, axis=0), np.repeat(ks, draws), rng)
        y = np.asarray(y).reshape(len(pos), draws, 2)
        var = np.diagonal(np.asarray(cov), axis1=-2, axis2=-1).reshape(len(pos), draws, 2)
    err = y - pos[:, None, :]
    bias = err.mean(axis=1)
    spread = err - bias[:, None, :]
    return LocalErrors(rmse=np.sqrt((err ** 2).sum(-1).mean(1)), bias=bias,
                       spread=np.sqrt((spread ** 2).sum(-1).mean(1)),
                       sigma=np.sqrt(np.asarray(var).mean(1)))


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's ρ of ``a`` and ``b`` (equal lengths ≥ 3); ``None`` where one is constant.

    Raises:
        ValueError: different lengths or fewer than 3 pairs.
    """
    from scipy.stats import rankdata

    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape or a.size < 3:
        raise ValueError(f"rank_correlation: needs two sequences of one length >= 3, got "
                         f"{a.size} and {b.size}")
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    ra, rb = rankdata(a) - (a.size + 1) / 2, rankdata(b) - (b.size + 1) / 2
    return float((ra * rb).sum() / np.sqrt((ra ** 2).sum() * (rb ** 2).sum()))
