"""Packing a fused run's parameters (see :mod:`fgraph.fusion`): the shared ones into one
vector, the batched ones into one block ``(n, width)``, each with its loads (source offset,
workspace row, width) for the interpreter."""

from __future__ import annotations

import itertools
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
    """The batched parameters copied into one block ``(n, width)``, each in the batch's element
    order, and their loads (block column, workspace row, width). Parameters that are evenly
    spaced views of one array (an unrolled model's per-step parameters, e.g. step j of a
    ``(..., T, K, 2)`` table) are laid out next to each other and copied in one assignment."""
    if not batched:
        return np.zeros((n, 0)), np.zeros((0, 3), dtype=np.int64)
    loads, src, copies = np.empty((len(batched), 3), dtype=np.int64), 0, []
    for group in _strided_groups(batched):
        a, _, core = batched[group[0]]
        width = math.prod(a.shape[a.ndim - core:])
        for g, t in enumerate(group):
            loads[t] = src + g * width, batched[t][1], width
        copies.append((group, src, width))
        src += len(group) * width
    out = np.empty((n, src))  # each parameter copied in once, in the batch's element order
    for group, start, width in copies:
        a, _, core = batched[group[0]]
        lead, core_shape = a.shape[:a.ndim - core], a.shape[a.ndim - core:]
        if len(group) == 1:
            dst = out[:, start:start + width].reshape(*batch, *core_shape)
            value = a
        else:  # the views of the group as one strided view: (lead, G, *core)
            step = _address(batched[group[1]][0]) - _address(a)
            value = np.lib.stride_tricks.as_strided(
                a, (*lead, len(group), *core_shape),
                (*a.strides[:len(lead)], step, *a.strides[len(lead):]), writeable=False)
            dst = out[:, start:start + len(group) * width].reshape(*batch, len(group),
                                                                   *core_shape)
        assert np.may_share_memory(dst, out)  # a view (the batch axes only split axis 0)
        dst[...] = value
    return out, loads


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def _strided_groups(batched: list) -> list[list[int]]:
    """The batched parameters (indices into ``batched``) grouped into runs of views with one
    shape, strides and core that lie at evenly spaced addresses (a nonzero step), in address
    order; every other parameter alone."""
    buckets: dict[tuple, list[int]] = {}
    for t, (a, _, core) in enumerate(batched):
        key = (a.shape, a.strides, core, a.dtype.str)
        buckets.setdefault(key, []).append(t)
    groups = []
    for members in buckets.values():
        members.sort(key=lambda t: _address(batched[t][0]))
        addr = [_address(batched[t][0]) for t in members]
        steps = {y - x for x, y in itertools.pairwise(addr)}
        if len(members) > 1 and len(steps) == 1 and 0 not in steps:
            groups.append(members)
        else:
            groups.extend([t] for t in members)
    return groups
