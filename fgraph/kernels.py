"""Compiled kernels (numba) for the Gaussian rules: one call per rule, a loop over the batch.

A rule written with numpy spends one call (~1 µs of Python and dispatch, plus a pass over the
batch) per operation; a rule on a 4 × 4 message is ten to twenty of them. These kernels do a
rule's whole sequence in one compiled loop over the batch, with the small matrices in
registers or cache: for one agent the call overhead of one numpy operation, for 1000 agents a
single pass over the messages.

The kernels live in :mod:`fgraph.kernels_linear` (linear-Gaussian rules, the Gaussian
product) and :mod:`fgraph.kernels_switching` (the switching observation); this module holds
the switch and the layout, and re-exports them (the rules call ``kernels.<name>``).

Conventions: matrices are ``(n, r, c)``, vectors ``(n, r)``, C-contiguous float64, where each
input's leading ``n`` is the batch or 1 (shared by the whole batch, e.g. the model's A, B, Q).
:func:`flat` brings arrays with any leading batch dimensions to that layout and
:func:`unflat` back. Every kernel is tested against the numpy path it replaces
(``tests/fgraph/test_kernels.py``); the rules use the numpy path when numba is missing or when
``FGRAPH_NUMBA=0`` is set, and to raise their named errors (a kernel reports the first
element that is not positive definite; the rule then re-runs the numpy path, which names it).

The algebra (each kernel's docstring names the rule and the paper's equation): closed-form
inverses of matrices non-singular by construction (``I + Λ Σ``, ``I + P Λ`` with Λ, Σ, P ⪰ 0:
every eigenvalue ≥ 1, so exact for zero-precision directions), a Cholesky factorisation where
the matrix is a covariance, and closed-form 2 × 2 inverses and determinants. numba compiles
each kernel once per machine (~1 s each) and caches it on disk (``__pycache__``).
"""

from __future__ import annotations

import os

import numpy as np

from fgraph._numba import AVAILABLE, jit
from fgraph.kernels_linear import affine, fuse, pull_back, pull_back_moment
from fgraph.kernels_switching import obs_evidence2, obs_lift2

__all__ = [
    "DIMS",
    "ENABLED",
    "FUSE_DIMS",
    "affine",
    "batch_of",
    "flat",
    "fuse",
    "inputs",
    "jit",
    "kernel_batch",
    "obs_evidence2",
    "obs_lift2",
    "plain",
    "pull_back",
    "pull_back_moment",
    "unflat",
]

#: whether the rules use these kernels (numba importable and not disabled by FGRAPH_NUMBA=0)
ENABLED = AVAILABLE and os.environ.get("FGRAPH_NUMBA", "1") != "0"

#: the dimension d of y the pull-back and push kernels are compiled for (a 4-D state; other
#: dimensions take the numpy path). Each compiled dimension costs ~1 s of compile time once
#: per machine (the compiled code is cached on disk).
DIMS = (4,)
#: the dimensions the product kernel :func:`fuse` is compiled for (a state and a 2-D control)
FUSE_DIMS = (2, 4)


# --------------------------------------------------------------------------- layout


def batch_of(*items: tuple[np.ndarray, int]) -> tuple[int, ...]:
    """The broadcast batch shape of ``(array, core_ndim)`` pairs."""
    return _batch(items, ())


def _batch(items, batch: tuple[int, ...]) -> tuple[int, ...]:
    for a, core in items:  # the common cases (equal or absent batches) without broadcasting
        if a.ndim != core:
            b = a.shape[:a.ndim - core]
            if b != batch:
                if batch:
                    return np.broadcast_shapes(batch, *(x.shape[:x.ndim - c] for x, c in items))
                batch = b
    return batch


def kernel_batch(shaping: tuple[tuple[np.ndarray, int], ...],
                 others: tuple[tuple[np.ndarray, int], ...] = ()) -> tuple[int, ...] | None:
    """The batch of a kernel call on ``shaping`` and ``others`` (``(array, core_ndim)``
    pairs), or ``None`` where the inputs that shape a message's covariance (``shaping``) do
    not span it: a kernel broadcasts every output to the whole batch, so where the covariance
    is shared by a batch of means (a chain's covariance recursion does not see the data) the
    rules keep their numpy path, which keeps it shared."""
    inner = _batch(shaping, ())
    if not others:
        return inner
    full = _batch(others, inner)
    return full if full == inner else None


_F64 = np.dtype(np.float64)


def inputs(shaping: tuple[tuple[np.ndarray, int], ...],
           others: tuple[tuple[np.ndarray, int], ...] = ()
           ) -> tuple[tuple[int, ...], list[np.ndarray]] | None:
    """:func:`kernel_batch` and :func:`flat` in one call: ``(batch, arrays)`` with every
    input of ``shaping`` then ``others`` in the flat layout, or ``None`` as
    :func:`kernel_batch`. Messages without batch dimensions (one agent) take a short path."""
    single = True
    for a, core in shaping:
        if a.ndim != core:
            single = False
            break
    if single:
        for a, core in others:
            if a.ndim != core:
                single = False
                break
    if single:
        out = []
        for a, _ in shaping + others:
            f = a.flags  # plain(a), inlined for the common case of a kernel-ready array
            out.append(a[None] if f.c_contiguous and f.writeable and a.dtype is _F64
                       else plain(a)[None])  # (an identity test: plain() decides the rest)
        return (), out
    fast = _one_batch_axis(shaping, others)
    if fast is not None:
        return fast
    batch = kernel_batch(shaping, others)
    if batch is None:
        return None
    return batch, [flat(a, core, batch) for a, core in shaping + others]


def _one_batch_axis(shaping, others):
    """:func:`inputs` for the common case of a batch of ``n`` messages: every input is one
    element or ``(n, *core)``, and the inputs that shape the covariance span the batch; else
    ``None`` (the general path decides)."""
    n = 0
    for a, core in shaping:
        if a.ndim != core:
            if a.ndim != core + 1 or (n and a.shape[0] != n) or a.shape[0] < 2:
                return None
            n = a.shape[0]
    if not n:
        return None
    for a, core in others:
        if a.ndim != core and (a.ndim != core + 1 or a.shape[0] != n):
            return None
    out = []
    for a, core in shaping + others:
        f = a.flags
        if not (f.c_contiguous and f.writeable and a.dtype is _F64):
            out.append(flat(a, core, (n,)))
        elif a.ndim == core:
            out.append(a[None])
        else:
            out.append(a)
    return (n,), out


def flat(a: np.ndarray, core: int, batch: tuple[int, ...]) -> np.ndarray:
    """``a`` (..., *core) as ``(n or 1, *core)``, C-contiguous, writeable float64;
    ``n = prod(batch)``. An input without batch dimensions, or broadcast from one element,
    stays one element."""
    if a.ndim == core:  # one message (the common case of a single agent)
        return plain(a)[None]
    lead = a.ndim - core
    if not any(a.strides[:lead]):  # a broadcast view of one element: shared, not copied
        return plain(a[(0,) * lead])[None]
    if a.shape[:lead] == batch:
        out = a.reshape((-1, *a.shape[lead:]))
    elif all(s == 1 for s in a.shape[:lead]):
        out = a.reshape((1, *a.shape[lead:]))
    else:
        out = np.broadcast_to(a, (*batch, *a.shape[lead:])).reshape((-1, *a.shape[lead:]))
    return plain(out)


_CONSTANTS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def plain(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous, writeable float64 array: the one array type the kernels are
    compiled for (numba compiles a kernel again, ~1 s, for every other array type it meets,
    e.g. a read-only one). Small read-only constants (the rules' cached zeros, the model's
    matrices) are copied once and the copy reused."""
    f = a.flags
    if f.c_contiguous and f.writeable and a.dtype == _F64:
        return a
    if not f.writeable and a.base is None and a.size <= 64:
        hit = _CONSTANTS.get(id(a))
        if hit is not None and hit[0] is a:  # the entry keeps ``a`` alive: ids stay unique
            return hit[1]
        if len(_CONSTANTS) >= 1024:
            _CONSTANTS.clear()
        copy = np.array(a, dtype=np.float64, order="C")
        _CONSTANTS[id(a)] = (a, copy)
        return copy
    return np.array(a, dtype=np.float64, order="C")


def unflat(a: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """A kernel's output ``(n, *core)`` as ``(*batch, *core)`` (a view)."""
    if not batch:
        return a[0]
    return a if len(batch) == 1 else a.reshape((*batch, *a.shape[1:]))
