"""The compiled interpreter of fused programs (numba; see :mod:`fgraph.fusion`).

A fused program is a table of ops, one row each: ``[code, out, a, b, c, d, e, f]``, every
operand an offset into one flat float64 workspace per batch element. The workspace holds the
loaded parameters (the factors' matrices and tables, the prior messages), every message of the
schedule in its layout, and a scratch area at offset 0 (:data:`SCRATCH` floats) that the ops
(:mod:`fgraph.fusion_ops`) use for their temporaries, so an op allocates nothing:

- moment Gaussian of dimension d: mean (d), then covariance (d × d, row-major);
- canonical Gaussian: information vector η (d), then precision Λ (d × d);
- point mass: its value (d); categorical over K labels: log weights (K); one-hot: the index;
- matrices row-major; the switching observation's table: the diagonals of Σₖ, (K, 2).

:func:`run` loads the shared parameters and runs the ops that read only shared values once
(e.g. the whole backward pass when a batch of agents shares one desired window), then, for each
batch element, loads its own parameters, runs the other ops and copies the kept messages out.
The ops are the closed-form rules of :mod:`fgraph.kernels_linear` and
:mod:`fgraph.kernels_switching` for one element (the same algebra; tested against the engine's
run of the same schedule). An op that meets a matrix that is not positive definite stops the
run and reports (element, op); the caller then re-runs the engine, whose rules raise the named
error.
"""

from __future__ import annotations

from fgraph import fusion_ops as ops
from fgraph._numba import inline, jit

__all__ = ["OPS", "SCRATCH", "WIDTH", "run"]

#: floats of scratch at the start of the workspace (the ops' temporaries)
SCRATCH = 160
#: columns of an op row: the code, the output offset and up to six operands
WIDTH = 8

#: op codes by name (the order of the dispatch in :func:`_dispatch`)
OPS = {
    "add": 0,  # out[k] = a[k] + b[k], k < c: canonical × canonical, categorical × categorical
    "fuse2": 1,  # moment a × canonical b → moment (d = 2)
    "fuse4": 2,  # the same, d = 4
    "to_moment2": 3,  # canonical a → moment (d = 2, closed form)
    "to_canonical4": 4,  # moment a → canonical (d = 4, Cholesky)
    "mode_canonical2": 5,  # canonical a → its mean (a point mass, d = 2)
    "mode_moment": 6,  # moment a → its mean (d = b)
    "argmax": 7,  # categorical a over b labels → the index of the first maximum
    "pull_back_c442": 8,  # linear Gaussian to an input from a canonical y (ops.pull_back_c)
    "pull_back_c424": 9,
    "pull_back_m442": 10,  # the same from a moment y (ops.pull_back_m)
    "pull_back_m424": 11,
    "push_point": 12,  # linear Gaussian to y: moment input a, point-mass input b
    "lift_weights": 13,  # switching observation to x, b the normalised weights on k
    "lift_index": 14,  # the same under a decided k (one-hot)
    "evidence": 15,  # switching observation to k: per-k evidence
    "softmax": 16,  # categorical a over b labels → its normalised weights
}


@inline
def _dispatch(w, op):  # pragma: no cover - compiled
    """Run one op; False where a matrix is not positive definite."""
    code, out, a, b, c, d, e, f = op[0], op[1], op[2], op[3], op[4], op[5], op[6], op[7]
    if code == 0:
        for j in range(c):
            w[out + j] = w[a + j] + w[b + j]
    elif code == 1:
        ops.fuse(w, out, a, b, 2)
    elif code == 2:
        ops.fuse(w, out, a, b, 4)
    elif code == 3:
        return ops.to_moment2(w, out, a, False)
    elif code == 4:
        return ops.to_canonical4(w, out, a)
    elif code == 5:
        return ops.to_moment2(w, out, a, True)
    elif code == 6:
        for j in range(b):
            w[out + j] = w[a + j]
    elif code == 7:
        best = 0
        for j in range(1, b):
            if w[a + j] > w[a + best]:
                best = j
        w[out] = best
    elif code == 8:
        ops.pull_back_c(w, out, a, b, c, d, e, f, 4, 4, 2)
    elif code == 9:
        ops.pull_back_c(w, out, a, b, c, d, e, f, 4, 2, 4)
    elif code == 10:
        return ops.pull_back_m(w, out, a, b, c, d, e, f, 4, 4, 2)
    elif code == 11:
        return ops.pull_back_m(w, out, a, b, c, d, e, f, 4, 2, 4)
    elif code == 12:
        ops.push_point(w, out, a, b, c, d, e, f, 4, 2)
    elif code == 13:
        return ops.lift(w, out, a, b, c, d, e, f, False, 4)
    elif code == 14:
        return ops.lift(w, out, a, b, c, d, e, f, True, 4)
    elif code == 16:
        ops.softmax(w, out, a, b)
    elif code == 15:
        return ops.evidence(w, out, a, b, c, d, e, 4)
    return True


@jit
def run(once, each, template, shared, shared_loads, batched, batched_loads, keep,
        out):  # pragma: no cover - compiled
    """Run a fused program on a copy of the workspace ``template`` (the static parameters in
    place): load ``shared`` (S,) by ``shared_loads`` rows (source, workspace offset, length)
    and run the ops ``once`` (those reading shared values only), then, for each batch element,
    load its row of ``batched`` (n, B) by ``batched_loads``, run the ops ``each`` and copy the
    ``keep`` rows (workspace offset, column of ``out``, length) to ``out`` (n, ·). Returns
    (element, op) of the first op that met a matrix not positive definite (op indices past
    ``once`` count in ``each``), or (−1, −1)."""
    n = out.shape[0]
    w = template.copy()
    for t in range(shared_loads.shape[0]):
        src, dst, m = shared_loads[t, 0], shared_loads[t, 1], shared_loads[t, 2]
        for j in range(m):
            w[dst + j] = shared[src + j]
    for t in range(once.shape[0]):
        if not _dispatch(w, once[t]):
            return 0, t
    for i in range(n):
        for t in range(batched_loads.shape[0]):
            src, dst, m = batched_loads[t, 0], batched_loads[t, 1], batched_loads[t, 2]
            for j in range(m):
                w[dst + j] = batched[i, src + j]
        for t in range(each.shape[0]):
            if not _dispatch(w, each[t]):
                return i, once.shape[0] + t
        for t in range(keep.shape[0]):
            src, dst, m = keep[t, 0], keep[t, 1], keep[t, 2]
            for j in range(m):
                out[i, dst + j] = w[src + j]
    return -1, -1
