"""Lane-blocked versions of the linear-Gaussian kernels, for large batches (numba; see
:mod:`fgraph.kernels` for the flat layout and :mod:`fgraph.kernels_linear` for the algebra).

The kernels of :mod:`fgraph.kernels_linear` run one batch element at a time, scalar code at
about one flop per cycle. Here the batch is cut into blocks of :data:`LANES` elements; each
block's inputs are transposed into one scratch buffer ``buf[slot, lane]`` (every matrix entry
a row of ``LANES`` consecutive values), the rule's algebra runs once per entry over the
lanes (unit-stride loops that the compiler turns into SIMD instructions, the small loops over
matrix entries unrolled at compile time), and the results are transposed back. Inputs shared
by the batch (the model's A, Q, a shared offset) are loaded into their rows once.

The arithmetic is the scalar kernels' operation for operation (same order of summation), so
the two agree to rounding; each is tested against the other and the numpy path
(``tests/fgraph/test_kernels.py``). The rules call these for batches of at least
:data:`MIN_BATCH` elements (a few elements would waste most of a block's lanes).
"""

from __future__ import annotations

import numpy as np

from fgraph._numba import inline, jit

__all__ = ["LANES", "MIN_BATCH", "affine", "fuse", "pull_back"]

#: batch elements per block: each vectorised loop runs over this many lanes
LANES = 16
#: the smallest batch for which the rules use these kernels instead of the scalar ones
MIN_BATCH = 64


@inline
def _load1(src, i0, w, buf, at, first):  # pragma: no cover - compiled
    """buf[at + k, l] ← src[i0 + l, k] (rows past the batch's end repeat its last element);
    a shared ``src`` (one row) only for the first block."""
    size = src.shape[1]
    if src.shape[0] > 1:
        if w == LANES:
            for k in range(size):
                for l in range(LANES):
                    buf[at + k, l] = src[i0 + l, k]
        else:
            for l in range(LANES):
                s = i0 + min(l, w - 1)
                for k in range(size):
                    buf[at + k, l] = src[s, k]
    elif first:
        for k in range(size):
            for l in range(LANES):
                buf[at + k, l] = src[0, k]


@inline
def _load2(src, i0, w, buf, at, first):  # pragma: no cover - compiled
    """:func:`_load1` for matrices ``src (n, r, c)``: buf[at + r·c₀ + c, l] ← src[i0 + l, r, c]."""
    nr, nc = src.shape[1], src.shape[2]
    if src.shape[0] > 1:
        if w == LANES:
            for r in range(nr):
                for c in range(nc):
                    for l in range(LANES):
                        buf[at + r * nc + c, l] = src[i0 + l, r, c]
        else:
            for l in range(LANES):
                s = i0 + min(l, w - 1)
                for r in range(nr):
                    for c in range(nc):
                        buf[at + r * nc + c, l] = src[s, r, c]
    elif first:
        for r in range(nr):
            for c in range(nc):
                for l in range(LANES):
                    buf[at + r * nc + c, l] = src[0, r, c]


@inline
def _store1(buf, at, out, i0, w):  # pragma: no cover - compiled
    size = out.shape[1]
    for l in range(w):
        for k in range(size):
            out[i0 + l, k] = buf[at + k, l]


@inline
def _store2(buf, at, out, i0, w):  # pragma: no cover - compiled
    nr, nc = out.shape[1], out.shape[2]
    for l in range(w):
        for r in range(nr):
            for c in range(nc):
                out[i0 + l, r, c] = buf[at + r * nc + c, l]


@inline
def _inverse4(buf, oM, oX):  # pragma: no cover - compiled
    """X ← M⁻¹ on every lane, the adjugate of :func:`fgraph.kernels_linear._inverse4`."""
    for l in range(LANES):
        a00, a01, a02, a03 = buf[oM + 0, l], buf[oM + 1, l], buf[oM + 2, l], buf[oM + 3, l]
        a10, a11, a12, a13 = buf[oM + 4, l], buf[oM + 5, l], buf[oM + 6, l], buf[oM + 7, l]
        a20, a21, a22, a23 = buf[oM + 8, l], buf[oM + 9, l], buf[oM + 10, l], buf[oM + 11, l]
        a30, a31, a32, a33 = buf[oM + 12, l], buf[oM + 13, l], buf[oM + 14, l], buf[oM + 15, l]
        s0 = a00 * a11 - a10 * a01
        s1 = a00 * a12 - a10 * a02
        s2 = a00 * a13 - a10 * a03
        s3 = a01 * a12 - a11 * a02
        s4 = a01 * a13 - a11 * a03
        s5 = a02 * a13 - a12 * a03
        c5 = a22 * a33 - a32 * a23
        c4 = a21 * a33 - a31 * a23
        c3 = a21 * a32 - a31 * a22
        c2 = a20 * a33 - a30 * a23
        c1 = a20 * a32 - a30 * a22
        c0 = a20 * a31 - a30 * a21
        r = 1.0 / (s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0)
        buf[oX + 0, l] = (a11 * c5 - a12 * c4 + a13 * c3) * r
        buf[oX + 1, l] = (a02 * c4 - a01 * c5 - a03 * c3) * r
        buf[oX + 2, l] = (a31 * s5 - a32 * s4 + a33 * s3) * r
        buf[oX + 3, l] = (a22 * s4 - a21 * s5 - a23 * s3) * r
        buf[oX + 4, l] = (a12 * c2 - a10 * c5 - a13 * c1) * r
        buf[oX + 5, l] = (a00 * c5 - a02 * c2 + a03 * c1) * r
        buf[oX + 6, l] = (a32 * s2 - a30 * s5 - a33 * s1) * r
        buf[oX + 7, l] = (a20 * s5 - a22 * s2 + a23 * s1) * r
        buf[oX + 8, l] = (a10 * c4 - a11 * c2 + a13 * c0) * r
        buf[oX + 9, l] = (a01 * c2 - a00 * c4 - a03 * c0) * r
        buf[oX + 10, l] = (a30 * s4 - a31 * s2 + a33 * s0) * r
        buf[oX + 11, l] = (a21 * s2 - a20 * s4 - a23 * s0) * r
        buf[oX + 12, l] = (a11 * c1 - a10 * c3 - a12 * c0) * r
        buf[oX + 13, l] = (a00 * c3 - a01 * c1 + a02 * c0) * r
        buf[oX + 14, l] = (a31 * s1 - a30 * s3 - a32 * s0) * r
        buf[oX + 15, l] = (a20 * s3 - a21 * s1 + a22 * s0) * r


# --------------------------------------------------------------------------- pull-back


@inline
def _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, dx, dj):  # pragma: no cover
    """:func:`fgraph.kernels_linear.pull_back` (d = 4) on blocks of lanes; dx, dj fixed."""
    d = 4
    n = max(lam.shape[0], eta.shape[0], noise.shape[0], offset.shape[0], A.shape[0],
            Aj.shape[0], mj.shape[0], Pj.shape[0])
    oL, oE, oN, oB0, oA = 0, 16, 20, 36, 40
    oBJ = oA + d * dx
    oM2 = oBJ + d * dj
    oP2 = oM2 + dj
    oAP = oP2 + dj * dj
    oS = oAP + d * dj
    oB = oS + 16
    oV = oB + 4
    oM = oV + 4
    oX = oM + 16
    oW = oX + 16
    oC = oW + 16
    oWA = oC + 4
    oOE = oWA + d * dx
    oOP = oOE + dx
    buf = np.empty((oOP + dx * dx, LANES))
    out_eta = np.empty((n, dx))
    out_prec = np.empty((n, dx, dx))
    for i0 in range(0, n, LANES):
        w = min(LANES, n - i0)
        first = i0 == 0
        _load2(lam, i0, w, buf, oL, first)
        _load1(eta, i0, w, buf, oE, first)
        _load2(noise, i0, w, buf, oN, first)
        _load1(offset, i0, w, buf, oB0, first)
        _load2(A, i0, w, buf, oA, first)
        _load2(Aj, i0, w, buf, oBJ, first)
        _load1(mj, i0, w, buf, oM2, first)
        _load2(Pj, i0, w, buf, oP2, first)
        for r in range(d):  # the other input absorbed: S = Σ + Aⱼ Pⱼ Aⱼᵀ, b = b₀ + Aⱼ mⱼ
            for q in range(dj):
                for l in range(LANES):
                    u = 0.0
                    for c in range(dj):
                        u += buf[oBJ + r * dj + c, l] * buf[oP2 + c * dj + q, l]
                    buf[oAP + r * dj + q, l] = u
            for l in range(LANES):
                t = buf[oB0 + r, l]
                for q in range(dj):
                    t += buf[oBJ + r * dj + q, l] * buf[oM2 + q, l]
                buf[oB + r, l] = t
        for r in range(d):
            for c in range(r, d):
                for l in range(LANES):
                    t = 0.0
                    for q in range(dj):
                        t += buf[oAP + r * dj + q, l] * buf[oBJ + c * dj + q, l]
                    buf[oS + r * d + c, l] = buf[oN + r * d + c, l] + t
                    buf[oS + c * d + r, l] = buf[oN + c * d + r, l] + t
        for r in range(d):
            for l in range(LANES):
                s = 0.0
                for c in range(d):
                    s += buf[oL + r * d + c, l] * buf[oB + c, l]
                buf[oV + r, l] = buf[oE + r, l] - s
            for c in range(d):
                for l in range(LANES):
                    t = 1.0 if r == c else 0.0
                    for q in range(d):
                        t += buf[oL + r * d + q, l] * buf[oS + q * d + c, l]
                    buf[oM + r * d + c, l] = t
        _inverse4(buf, oM, oX)
        for r in range(d):  # W = M⁻¹ Λ (its upper triangle, mirrored), M⁻¹ (η − Λ b)
            for l in range(LANES):
                t = 0.0
                for q in range(d):
                    t += buf[oX + r * d + q, l] * buf[oV + q, l]
                buf[oC + r, l] = t
            for c in range(r, d):
                for l in range(LANES):
                    t = 0.0
                    for q in range(d):
                        t += buf[oX + r * d + q, l] * buf[oL + q * d + c, l]
                    buf[oW + r * d + c, l] = t
                    buf[oW + c * d + r, l] = t
        for r in range(d):
            for q in range(dx):
                for l in range(LANES):
                    t = 0.0
                    for c in range(d):
                        t += buf[oW + r * d + c, l] * buf[oA + c * dx + q, l]
                    buf[oWA + r * dx + q, l] = t
        for p in range(dx):  # Aᵀ W A: the upper triangle, mirrored (exactly symmetric)
            for l in range(LANES):
                t = 0.0
                for r in range(d):
                    t += buf[oA + r * dx + p, l] * buf[oC + r, l]
                buf[oOE + p, l] = t
            for q in range(p, dx):
                for l in range(LANES):
                    t = 0.0
                    for r in range(d):
                        t += buf[oA + r * dx + p, l] * buf[oWA + r * dx + q, l]
                    buf[oOP + p * dx + q, l] = t
                    buf[oOP + q * dx + p, l] = t
        _store1(buf, oOE, out_eta, i0, w)
        _store2(buf, oOP, out_prec, i0, w)
    return out_eta, out_prec


@jit
def _pull_back_4x4(lam, eta, noise, offset, A, Aj, mj, Pj):  # pragma: no cover - compiled
    return _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, 4, 0)


@jit
def _pull_back_4x2(lam, eta, noise, offset, A, Aj, mj, Pj):  # pragma: no cover - compiled
    return _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, 2, 4)


def pull_back(lam, eta, noise, offset, A, Aj, mj, Pj):
    """:func:`fgraph.kernels_linear.pull_back` (y of dimension 4) for the two shapes of a
    transition: toward the state (x of dimension 4, nothing absorbed) and toward the control
    (x of dimension 2, the state's message absorbed); ``None`` for any other shape."""
    dx, dj = A.shape[2], Aj.shape[2]
    if dx == 4 and dj == 0:
        return _pull_back_4x4(lam, eta, noise, offset, A, Aj, mj, Pj)
    if dx == 2 and dj == 4:
        return _pull_back_4x2(lam, eta, noise, offset, A, Aj, mj, Pj)
    return None


# --------------------------------------------------------------------------- product


@jit
def _fuse4(m, P, eta, prec):  # pragma: no cover - compiled
    """:func:`fgraph.kernels_linear.fuse` (d = 4) on blocks of lanes."""
    d = 4
    n = max(m.shape[0], P.shape[0], eta.shape[0], prec.shape[0])
    oM0, oP, oE, oL, oV, oM, oX, oOM, oOP = 0, 4, 20, 24, 40, 44, 60, 76, 80
    buf = np.empty((96, LANES))
    out_m = np.empty((n, d))
    out_P = np.empty((n, d, d))
    for i0 in range(0, n, LANES):
        w = min(LANES, n - i0)
        first = i0 == 0
        _load1(m, i0, w, buf, oM0, first)
        _load2(P, i0, w, buf, oP, first)
        _load1(eta, i0, w, buf, oE, first)
        _load2(prec, i0, w, buf, oL, first)
        for r in range(d):  # M = I + P Λ, v = m + P η
            for l in range(LANES):
                s = buf[oM0 + r, l]
                for c in range(d):
                    s += buf[oP + r * d + c, l] * buf[oE + c, l]
                buf[oV + r, l] = s
            for c in range(d):
                for l in range(LANES):
                    t = 1.0 if r == c else 0.0
                    for q in range(d):
                        t += buf[oP + r * d + q, l] * buf[oL + q * d + c, l]
                    buf[oM + r * d + c, l] = t
        _inverse4(buf, oM, oX)
        for r in range(d):  # M⁻¹ v and M⁻¹ P (its upper triangle, mirrored)
            for l in range(LANES):
                t = 0.0
                for q in range(d):
                    t += buf[oX + r * d + q, l] * buf[oV + q, l]
                buf[oOM + r, l] = t
            for c in range(r, d):
                for l in range(LANES):
                    t = 0.0
                    for q in range(d):
                        t += buf[oX + r * d + q, l] * buf[oP + q * d + c, l]
                    buf[oOP + r * d + c, l] = t
                    buf[oOP + c * d + r, l] = t
        _store1(buf, oOM, out_m, i0, w)
        _store2(buf, oOP, out_P, i0, w)
    return out_m, out_P


def fuse(m, P, eta, prec):
    """:func:`fgraph.kernels_linear.fuse` for d = 4 (``None`` for another dimension)."""
    return _fuse4(m, P, eta, prec) if P.shape[-1] == 4 else None


# --------------------------------------------------------------------------- push


@jit
def _affine4(A, m, P, offset, noise):  # pragma: no cover - compiled
    """:func:`fgraph.kernels_linear.affine` (x and y of dimension 4) on blocks of lanes."""
    d = 4
    n = max(A.shape[0], m.shape[0], P.shape[0], offset.shape[0], noise.shape[0])
    oA, oM0, oP, oB, oN, oAP, oOM, oOP = 0, 16, 20, 36, 40, 56, 72, 76
    buf = np.empty((92, LANES))
    out_m = np.empty((n, d))
    out_P = np.empty((n, d, d))
    for i0 in range(0, n, LANES):
        w = min(LANES, n - i0)
        first = i0 == 0
        _load2(A, i0, w, buf, oA, first)
        _load1(m, i0, w, buf, oM0, first)
        _load2(P, i0, w, buf, oP, first)
        _load1(offset, i0, w, buf, oB, first)
        _load2(noise, i0, w, buf, oN, first)
        for r in range(d):  # A m + b and A P
            for l in range(LANES):
                s = buf[oB + r, l]
                for c in range(d):
                    s += buf[oA + r * d + c, l] * buf[oM0 + c, l]
                buf[oOM + r, l] = s
            for c in range(d):
                for l in range(LANES):
                    t = 0.0
                    for q in range(d):
                        t += buf[oA + r * d + q, l] * buf[oP + q * d + c, l]
                    buf[oAP + r * d + c, l] = t
        for r in range(d):  # A P Aᵀ + Σ: the upper triangle, mirrored (exactly symmetric)
            for c in range(r, d):
                for l in range(LANES):
                    t = 0.0
                    for q in range(d):
                        t += buf[oAP + r * d + q, l] * buf[oA + c * d + q, l]
                    t += 0.5 * (buf[oN + r * d + c, l] + buf[oN + c * d + r, l])
                    buf[oOP + r * d + c, l] = t
                    buf[oOP + c * d + r, l] = t
        _store1(buf, oOM, out_m, i0, w)
        _store2(buf, oOP, out_P, i0, w)
    return out_m, out_P


def affine(A, m, P, offset, noise):
    """:func:`fgraph.kernels_linear.affine` for x and y of dimension 4 (``None`` otherwise)."""
    return _affine4(A, m, P, offset, noise) if A.shape[2] == 4 and A.shape[1] == 4 else None
