"""Stacking public (batch-first, numpy) messages along a batch axis, for :class:`Result`'s
read-outs: many beliefs or fields of a chain's time steps as one array.

A stacked message has the stack axis as its last batch axis, just before the message's own
(core) axes: a Gaussian's mean ``(..., n, d)``, a categorical's log weights ``(..., n, S)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fgraph.categorical import Categorical
from fgraph.gaussian import CanonicalGaussian

__all__ = ["FIELD_CORE", "concat", "stack", "stack_fields", "take"]

#: the core ndim of each field of a message or clamp (see :meth:`Result.stacked`)
FIELD_CORE = {"mean": 1, "eta": 1, "log_p": 1, "cov": 2, "prec": 2, "index": 0}


def stack_fields(values: list[np.ndarray], field: str) -> np.ndarray:
    """Arrays of one field, broadcast to their common batch and stacked after it."""
    core = FIELD_CORE[field]
    lead = np.broadcast_shapes(*[v.shape[:v.ndim - core] for v in values])
    values = [np.broadcast_to(v, (*lead, *v.shape[v.ndim - core:])) for v in values]
    return np.stack(values, axis=len(lead))


def _stack_arrays(arrays: list[np.ndarray], core: int) -> np.ndarray:
    shape = arrays[0].shape
    if any(a.shape != shape for a in arrays):
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        arrays = [np.broadcast_to(a, shape) for a in arrays]
    out = np.array(arrays)  # (n, ..., core): one C-level copy
    return np.moveaxis(out, 0, out.ndim - 1 - core)


def stack(msgs: list[Any]) -> Any:
    """Stack same-type messages along a new last batch axis (..., n, ...)."""
    first = msgs[0]
    if isinstance(first, Categorical):
        return Categorical(first.support, _stack_arrays([m.log_p for m in msgs], 1))
    if isinstance(first, CanonicalGaussian):
        return CanonicalGaussian(_stack_arrays([m.eta for m in msgs], 1),
                                 _stack_arrays([m.prec for m in msgs], 2))
    return first.__class__(_stack_arrays([m.mean for m in msgs], 1),
                           _stack_arrays([m.cov for m in msgs], 2))


def _fields(m: Any) -> tuple[tuple[np.ndarray, int], ...]:
    """A message's arrays with their number of core (non-batch) axes."""
    if isinstance(m, Categorical):
        return ((m.log_p, 1),)
    if isinstance(m, CanonicalGaussian):
        return ((m.eta, 1), (m.prec, 2))
    return ((m.mean, 1), (m.cov, 2))


def _rebuild(like: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(like, Categorical):
        return Categorical(like.support, arrays[0])
    return like.__class__(*arrays)


def concat(parts: list[Any]) -> Any:
    """Concatenate stacked messages along their stack axis (the last batch axis)."""
    arrays = []
    for j, (_, core) in enumerate(_fields(parts[0])):
        items = [_fields(p)[j][0] for p in parts]
        shape = np.broadcast_shapes(*(a.shape[:-1 - core] for a in items))
        items = [np.broadcast_to(a, (*shape, *a.shape[-1 - core:])) for a in items]
        arrays.append(np.concatenate(items, axis=-1 - core))
    return _rebuild(parts[0], arrays)


def take(m: Any, index: np.ndarray) -> Any:
    """Reorder a stacked message along its stack axis."""
    return _rebuild(m, [np.take(a, index, axis=-1 - core) for a, core in _fields(m)])
