"""Packing a fused run's parameters (see :mod:`fgraph.fusion`): the shared ones into one
vector, the batched ones into one block ``(n, width)``, each with its loads (source offset,
workspace row, width) for the interpreter."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["pack_batched", "pack_shared"]


def pack_shared(shared: list) -> tuple[np.ndarray, np.ndarray]:
    """The shared parameters ``(array, row)`` as one vector and their loads."""
    if not shared:
        return np.zeros(0), np.zeros((0, 3), dtype=np.int64)
    vec = np.concatenate([a.reshape(-1) for a, _ in shared]).astype(np.float64, copy=False)
    loads = np.empty((len(shared), 3), dtype=np.int64)
    src = 0
    for t, (a, row) in enumerate(shared):
        loads[t] = src, row, a.size
        src += a.size
    return vec, loads


def pack_batched(batched: list, batch: tuple | None, n: int
                 ) -> tuple[np.ndarray | None, np.ndarray]:
    """The batched parameters ``(array, row, core)`` copied into one block ``(n, width)``, each
    in the batch's element order, and their loads."""
    if not batched:
        return np.zeros((n, 0)), np.zeros((0, 3), dtype=np.int64)
    loads, src = np.empty((len(batched), 3), dtype=np.int64), 0
    for t, (a, row, core) in enumerate(batched):
        width = math.prod(a.shape[a.ndim - core:])
        loads[t] = src, row, width
        src += width
    out = np.empty((n, src))  # each parameter copied in once, in the batch's element order
    for (a, _, core), (start, _, width) in zip(batched, loads, strict=True):
        lead = a.shape[:a.ndim - core]
        if lead == batch:  # the whole batch: one 2-D copy (a reshape of ``a``, a view if it can)
            out[:, start:start + width] = a.reshape(n, width)
            continue
        dst = out[:, start:start + width].reshape(*batch, *a.shape[a.ndim - core:])
        assert np.may_share_memory(dst, out)  # a view (the batch axes only split axis 0)
        dst[...] = a  # broadcast over the batch axes it lacks
    return out, loads
