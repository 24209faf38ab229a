"""The sensor contract of the closed loop: the protocol, its input checks, per-run random streams.

:class:`Sensor` is the protocol, :func:`check_measure_input` the input checks every sensor runs,
and :class:`RowStreams` the per-run random streams a sensor draws from.

A sensor maps the *true* positions of ``n`` simultaneous closed-loop runs and their subcarrier
counts to a position observation and its covariance, in one batched call::

    y, cov = sensor.measure(positions (n, 2), k (n,), rng)   # -> (n, 2), (n, 2, 2)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["RowStreams", "Sensor", "check_measure_input"]


@runtime_checkable
class Sensor(Protocol):
    """The contract of ``docs/architecture.md``: batched (true position, k) → (y, Σ^loc)."""

    def measure(
        self, positions: np.ndarray, k: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observe ``positions (n, 2)`` with ``k (n,)`` → ``y (n, 2)``, ``cov (n, 2, 2)``."""
        ...


def check_measure_input(
    positions: Any, k: Any, support: np.ndarray, who: str
) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``positions (n, 2)`` (finite) and ``k (n,)`` (each in ``support``).

    Raises ``ValueError`` naming ``who`` and the argument; returns float64 positions and
    int64 k.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"{who}: positions must have shape (n, 2), got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        row = int(np.argmax(~np.isfinite(pos).all(axis=1)))
        raise ValueError(f"{who}: positions contain NaN or inf (row {row})")
    k_arr = np.asarray(k)
    if k_arr.shape != (pos.shape[0],):
        raise ValueError(f"{who}: k must have shape ({pos.shape[0]},) to match positions, "
                         f"got {k_arr.shape}")
    k_float = k_arr.astype(np.float64)
    if not np.all(np.isfinite(k_float)):
        raise ValueError(f"{who}: k contains NaN or inf")
    inside = np.isin(k_float, support.astype(np.float64))
    if not inside.all():
        bad = int(np.argmax(~inside))
        raise ValueError(f"{who}: k = {k_arr[bad]} (entry {bad}) is outside the support "
                         f"K = {tuple(int(v) for v in support)}")
    return pos, k_float.astype(np.int64)


class RowStreams:
    """One ``numpy.random.Generator`` per run, answering batched draws row by row.

    The closed loop passes a ``RowStreams`` of ``n`` generators where a sensor expects ``rng``:
    a draw whose leading dimension is ``n`` takes row ``i`` from generator ``i``, so each run's
    randomness does not depend on which other runs share its batch (shards merge exactly).
    It offers the subset of the ``Generator`` API that batched sensors and policies use:
    ``standard_normal``, ``normal``, ``random`` and ``uniform``.
    """

    def __init__(self, generators: list[np.random.Generator]) -> None:
        if not all(isinstance(g, np.random.Generator) for g in generators):
            raise ValueError("RowStreams: every stream must be a numpy.random.Generator")
        self.generators = list(generators)

    def __len__(self) -> int:
        return len(self.generators)

    def subset(self, rows: np.ndarray) -> RowStreams:
        """The streams of ``rows`` (the same generator objects, not copies)."""
        return RowStreams([self.generators[int(i)] for i in np.asarray(rows).reshape(-1)])

    def _rows(self, size: Any, draw: Callable[[np.random.Generator, tuple], np.ndarray]):
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        if not shape or shape[0] != len(self.generators):
            raise ValueError(f"RowStreams: a draw must have leading dimension {len(self)} "
                             f"(one row per run), got size {size}")
        rest = shape[1:]
        out = np.empty(shape)
        for i, gen in enumerate(self.generators):
            out[i] = draw(gen, rest)
        return out

    def standard_normal(self, size: Any) -> np.ndarray:
        return self._rows(size, lambda g, rest: g.standard_normal(rest))

    def normal(self, loc: float = 0.0, scale: float = 1.0, size: Any = None) -> np.ndarray:
        return loc + scale * self.standard_normal(size)

    def random(self, size: Any) -> np.ndarray:
        return self._rows(size, lambda g, rest: g.random(rest))

    def uniform(self, low: float = 0.0, high: float = 1.0, size: Any = None) -> np.ndarray:
        return low + (high - low) * self.random(size)
