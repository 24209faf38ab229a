"""The fixed text of the generated lane module (:mod:`fgraph.fusion_vm_lanes`), which
:func:`fgraph.fusion_lanes.generate` fills in: its header, its interpreter loop :data:`RUN`
(the dispatch of the ops goes into ``{once}`` and ``{each}``) and the per-lane copies
(:func:`copies`)."""

from __future__ import annotations

__all__ = ["HEADER", "RUN", "copies"]

HEADER = '''"""GENERATED from :mod:`fgraph.fusion_vm` by ``python3 -m fgraph.fusion_lanes``: do not
edit (a test checks that this file is up to date).

The fused-program interpreter in lane form (see :mod:`fgraph.fusion_lanes`): {lanes} batch
elements per block, the workspace laid out lane-fastest (float ``j`` of lane ``l`` at
``j * {lanes} + l``), each op's statements written out once per lane.
"""

# ruff: noqa

from __future__ import annotations

import math

import numpy as np

from fgraph._numba import bits_float, float_bits, inline, jit

#: batch elements per lane block
LANES = {lanes}

_u = np.uint64  # workspace indices (see fgraph.fusion_lanes)

'''

RUN = '''

@jit
def run(once, each, template, shared, shared_loads, batched, batched_loads, keep,
        out):  # pragma: no cover - compiled
    """:func:`fgraph.fusion_vm.run` with {lanes} batch elements per pass of the ops (the last
    block padded with copies of the last element). Returns (element, op) of the first op that
    met a matrix not positive definite in some lane (the block's first element), or (−1, −1)."""
    n = out.shape[0]
    size = template.shape[0]
    w = np.empty(size * {lanes})
    for j in range(size):
        for lane in range({lanes}):
            w[j * {lanes} + lane] = template[j]
    for t in range(shared_loads.shape[0]):
        src, dst, m = shared_loads[t, 0], shared_loads[t, 1], shared_loads[t, 2]
        for j in range(m):
            for lane in range({lanes}):
                w[(dst + j) * {lanes} + lane] = shared[src + j]
    for t in range(once.shape[0]):
{once}
        if not ok:
            return 0, t
    for first in range(0, n, {lanes}):
{rows}
        for t in range(batched_loads.shape[0]):
            src, dst, m = batched_loads[t, 0], batched_loads[t, 1], batched_loads[t, 2]
            for j in range(m):
                at = _u((dst + j) * {lanes})
                col = _u(src + j)
{load}
        for t in range(each.shape[0]):
{each}
            if not ok:
                return first, once.shape[0] + t
        if first + {lanes} <= n:  # a full block: every lane's element, written out per lane
            for t in range(keep.shape[0]):
                src, dst, m = keep[t, 0], keep[t, 1], keep[t, 2]
                for j in range(m):
                    at = _u((src + j) * {lanes})
                    col = _u(dst + j)
{keep}
        else:
            for lane in range(n - first):
                i = first + lane
                for t in range(keep.shape[0]):
                    src, dst, m = keep[t, 0], keep[t, 1], keep[t, 2]
                    for j in range(m):
                        out[i, dst + j] = w[(src + j) * {lanes} + lane]
    return -1, -1
'''


def copies(lanes: int) -> dict[str, str]:
    """The lane interpreter's per-element copies written out once per lane (no loop over the
    lanes, unsigned indices): each element's row of the batched parameters into its lane of
    the workspace, and the kept rows of a full block back to the elements' rows of ``out``."""
    rows = [f"        i{lane} = _u(min(first + {lane}, n - 1))" for lane in range(lanes)]
    load = [f"                v{lane} = batched[i{lane}, col]" for lane in range(lanes)]
    load += [f"                w[at + {lane}] = v{lane}" for lane in range(lanes)]
    keep = [f"                    v{lane} = w[at + {lane}]" for lane in range(lanes)]
    keep += [f"                    out[i{lane}, col] = v{lane}" for lane in range(lanes)]
    return {"rows": "\n".join(rows), "load": "\n".join(load), "keep": "\n".join(keep)}
