"""The compiled interpreter of fused programs (numba; see :mod:`fgraph.fusion`).

A fused program is a table of ops, one row each: ``[code, out, a, b, c, d, e, f]``, every
operand an offset into one flat float64 workspace per batch element. The workspace holds the
loaded parameters (the factors' matrices and tables, the prior messages), every message of the
schedule in its layout, and a scratch area at offset 0 (:data:`SCRATCH` floats) that the ops
use for their temporaries, so an op allocates nothing:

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

import math

import numpy as np

from fgraph._numba import bits_float, float_bits, inline, jit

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
    "pull_back_c442": 8,  # linear Gaussian to an input from a canonical y (pull_back_c)
    "pull_back_c424": 9,
    "pull_back_m442": 10,  # the same from a moment y (pull_back_m)
    "pull_back_m424": 11,
    "push_point": 12,  # linear Gaussian to y: moment input a, point-mass input b
    "lift_weights": 13,  # switching observation to x, b the normalised weights on k
    "lift_index": 14,  # the same under a decided k (one-hot)
    "evidence": 15,  # switching observation to k: per-k evidence
    "softmax": 16,  # categorical a over b labels → its normalised weights
}


# The ops. numba's on-disk cache of `run` tracks only this file: every function that `run`
# inlines lives here (an op imported from another module would not recompile when that module
# changes), which is why the 4 × 4 adjugate is written out again rather than imported from
# fgraph.kernels_linear.

_LOG_2PI = math.log(2.0 * math.pi)

# fdlibm's e_log.c (Sun Microsystems, 1993): ln 2 in two parts and the minimax coefficients of
# its kernel R(z) ≈ log((1 + s)/(1 − s))/s − 2, z = s²
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LG1, _LG2, _LG3 = 6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01
_LG4, _LG5 = 2.222219843214978396e-01, 1.818357216161805012e-01
_LG6, _LG7 = 1.531383769920937332e-01, 1.479819860511658591e-01
_TWO54, _MIN_NORMAL = 1.80143985094819840000e16, 2.2250738585072014e-308

# scratch offsets of the temporaries
_S, _B, _AP, _M, _X, _V, _COL, _W, _WA = 0, 16, 20, 36, 52, 68, 72, 76, 92  # up to 108
_L, _Z = 108, 124  # Cholesky factor (16) and L⁻¹ [A | m − b] (4 × 5 = 20), up to 144


@inline
def _inv4(w, m, x):  # pragma: no cover - compiled
    """w[x:x+16] ← (w[m:m+16])⁻¹, the adjugate of :func:`fgraph.kernels_linear._inverse4`."""
    a00, a01, a02, a03 = w[m + 0], w[m + 1], w[m + 2], w[m + 3]
    a10, a11, a12, a13 = w[m + 4], w[m + 5], w[m + 6], w[m + 7]
    a20, a21, a22, a23 = w[m + 8], w[m + 9], w[m + 10], w[m + 11]
    a30, a31, a32, a33 = w[m + 12], w[m + 13], w[m + 14], w[m + 15]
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
    w[x + 0] = (a11 * c5 - a12 * c4 + a13 * c3) * r
    w[x + 1] = (a02 * c4 - a01 * c5 - a03 * c3) * r
    w[x + 2] = (a31 * s5 - a32 * s4 + a33 * s3) * r
    w[x + 3] = (a22 * s4 - a21 * s5 - a23 * s3) * r
    w[x + 4] = (a12 * c2 - a10 * c5 - a13 * c1) * r
    w[x + 5] = (a00 * c5 - a02 * c2 + a03 * c1) * r
    w[x + 6] = (a32 * s2 - a30 * s5 - a33 * s1) * r
    w[x + 7] = (a20 * s5 - a22 * s2 + a23 * s1) * r
    w[x + 8] = (a10 * c4 - a11 * c2 + a13 * c0) * r
    w[x + 9] = (a01 * c2 - a00 * c4 - a03 * c0) * r
    w[x + 10] = (a30 * s4 - a31 * s2 + a33 * s0) * r
    w[x + 11] = (a21 * s2 - a20 * s4 - a23 * s0) * r
    w[x + 12] = (a11 * c1 - a10 * c3 - a12 * c0) * r
    w[x + 13] = (a00 * c3 - a01 * c1 + a02 * c0) * r
    w[x + 14] = (a31 * s1 - a30 * s3 - a32 * s0) * r
    w[x + 15] = (a20 * s3 - a21 * s1 + a22 * s0) * r


@inline
def log_positive(x):  # pragma: no cover - compiled
    """log x for a positive finite float64 x, without branches (so that LLVM vectorizes the
    lane form's copies; libm's ``log`` is a call per lane). fdlibm's algorithm (e_log.c): x =
    2ᵏ (1 + f) with √2/2 ≤ 1 + f < √2, s = f/(2 + f), log(1 + f) = f − (f²/2 − s (f²/2 + R))
    with R its degree-14 minimax kernel, plus k ln 2 in two parts; subnormal x scaled by 2⁵⁴
    first. Where fdlibm picks between two roundings of the same expression by f, this keeps
    the first; within 1 ulp of ``math.log`` (tested on random and edge values)."""
    tiny = x < _MIN_NORMAL
    y = x * _TWO54 if tiny else x
    bits = float_bits(y)
    hx = bits >> 32
    k = (hx >> 20) - (1077 if tiny else 1023)
    hx = hx & 0x000FFFFF
    i = (hx + 0x95F64) & 0x100000
    y = bits_float((bits & 0xFFFFFFFF) | ((hx | (i ^ 0x3FF00000)) << 32))  # 1 + f
    k = k + (i >> 20)
    f = y - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    dk = float(k)
    z = s * s
    z2 = z * z
    t1 = z2 * (_LG2 + z2 * (_LG4 + z2 * _LG6))
    t2 = z * (_LG1 + z2 * (_LG3 + z2 * (_LG5 + z2 * _LG7)))
    return dk * _LN2_HI - ((hfsq - (s * (hfsq + (t2 + t1)) + dk * _LN2_LO)) - f)


@inline
def inverse(w, m, x, d):  # pragma: no cover - compiled
    """w[x:] ← (w[m:])⁻¹ for d = 4 or 2 (closed form; d a compile-time constant)."""
    if d == 4:
        _inv4(w, m, x)
    else:
        r = 1.0 / (w[m] * w[m + 3] - w[m + 1] * w[m + 2])
        w[x], w[x + 1] = w[m + 3] * r, -w[m + 1] * r
        w[x + 2], w[x + 3] = -w[m + 2] * r, w[m] * r


@inline
def _eye_plus_product(w, A, B, d):  # pragma: no cover - compiled
    """Scratch M = I + A B for the d × d matrices at ``A`` and ``B``."""
    for r in range(d):
        for c in range(d):
            t = 1.0 if r == c else 0.0
            for q in range(d):
                t += w[A + r * d + q] * w[B + q * d + c]
            w[_M + r * d + c] = t


@inline
def _apply_inverse(w, v, B, vec, mat, d):  # pragma: no cover - compiled
    """With M⁻¹ in the scratch: ``vec`` ← M⁻¹ v and ``mat`` ← M⁻¹ B, symmetric by
    construction here (its upper triangle, mirrored: exactly symmetric)."""
    for r in range(d):
        t = 0.0
        for q in range(d):
            t += w[_X + r * d + q] * w[v + q]
        w[vec + r] = t
        for c in range(r, d):
            t = 0.0
            for q in range(d):
                t += w[_X + r * d + q] * w[B + q * d + c]
            w[mat + r * d + c] = t
            w[mat + c * d + r] = t


@inline
def _absorb(w, oth, Aj, N0, b0, d, dj):  # pragma: no cover - compiled
    """Scratch S = Σ + Aⱼ Pⱼ Aⱼᵀ and b = b₀ + Aⱼ mⱼ: the other input's moment message
    (mean at ``oth``, covariance after it) integrated into the noise and the offset."""
    P2 = oth + dj
    for r in range(d):
        t = w[b0 + r]
        for q in range(dj):
            t += w[Aj + r * dj + q] * w[oth + q]
            u = 0.0
            for c in range(dj):
                u += w[Aj + r * dj + c] * w[P2 + c * dj + q]
            w[_AP + r * dj + q] = u
        w[_B + r] = t
    for r in range(d):
        for c in range(r, d):
            t = 0.0
            for q in range(dj):
                t += w[_AP + r * dj + q] * w[Aj + c * dj + q]
            w[_S + r * d + c] = w[N0 + r * d + c] + t
            w[_S + c * d + r] = w[N0 + c * d + r] + t


@inline
def pull_back_c(w, out, y, oth, Ai, Aj, N0, b0, d, dx, dj):  # pragma: no cover - compiled
    """Message to input i of N(y; Aᵢ xᵢ + Aⱼ xⱼ + b, Σ) from the canonical message (η, Λ) on y
    at ``y`` and the moment message on xⱼ at ``oth``: with S, b from :func:`_absorb`,
    M = I + Λ S, W = M⁻¹ Λ, e = M⁻¹ (η − Λ b): precision Aᵢᵀ W Aᵢ, information Aᵢᵀ e
    (:func:`fgraph.kernels_linear.pull_back` with ``absorb``)."""
    _absorb(w, oth, Aj, N0, b0, d, dj)
    L = y + d
    for r in range(d):
        s = 0.0
        for c in range(d):
            s += w[L + r * d + c] * w[_B + c]
        w[_V + r] = w[y + r] - s
    _eye_plus_product(w, L, _S, d)
    inverse(w, _M, _X, d)
    _apply_inverse(w, _V, L, _COL, _W, d)  # e = M⁻¹ (η − Λ b), W = M⁻¹ Λ
    for r in range(d):
        for q in range(dx):
            t = 0.0
            for c in range(d):
                t += w[_W + r * d + c] * w[Ai + c * dx + q]
            w[_WA + r * dx + q] = t
    prec = out + dx
    for p in range(dx):
        t = 0.0
        for r in range(d):
            t += w[Ai + r * dx + p] * w[_COL + r]
        w[out + p] = t
        for q in range(p, dx):
            t = 0.0
            for r in range(d):
                t += w[Ai + r * dx + p] * w[_WA + r * dx + q]
            w[prec + p * dx + q] = t
            w[prec + q * dx + p] = t


@inline
def pull_back_m(w, out, y, oth, Ai, Aj, N0, b0, d, dx, dj):  # pragma: no cover - compiled
    """:func:`_pull_back_c` for a moment message N(m_y, P_y) on y: V = P_y + S = L Lᵀ,
    Z = L⁻¹ [Aᵢ | m_y − b], precision Zᵀ Z, information (its last column)
    (:func:`fgraph.kernels_linear.pull_back_moment` after the absorption). False if V is
    not positive definite."""
    _absorb(w, oth, Aj, N0, b0, d, dj)
    Py = y + d
    for c in range(d):
        s = w[Py + c * d + c] + w[_S + c * d + c]
        for q in range(c):
            s -= w[_L + c * d + q] * w[_L + c * d + q]
        if not (s > 0.0 and s < np.inf):
            return False
        w[_L + c * d + c] = math.sqrt(s)
        for r in range(c + 1, d):
            t = w[Py + r * d + c] + w[_S + r * d + c]
            for q in range(c):
                t -= w[_L + r * d + q] * w[_L + c * d + q]
            w[_L + r * d + c] = t / w[_L + c * d + c]
    n1 = dx + 1
    for r in range(d):
        for j in range(n1):
            t = w[Ai + r * dx + j] if j < dx else w[y + r] - w[_B + r]
            for q in range(r):
                t -= w[_L + r * d + q] * w[_Z + q * n1 + j]
            w[_Z + r * n1 + j] = t / w[_L + r * d + r]
    prec = out + dx
    for p in range(dx):
        for q in range(p, n1):
            t = 0.0
            for r in range(d):
                t += w[_Z + r * n1 + p] * w[_Z + r * n1 + q]
            if q == dx:
                w[out + p] = t
            else:
                w[prec + p * dx + q] = t
                w[prec + q * dx + p] = t
    return True


@inline
def fuse(w, out, mo, ca, d):  # pragma: no cover - compiled
    """N(m, P) (at ``mo``) · exp(−½ xᵀΛx + ηᵀx) (at ``ca``) in moment form: M = I + P Λ,
    covariance M⁻¹ P, mean M⁻¹ (m + P η) (:func:`fgraph.kernels_linear.fuse`)."""
    P, L = mo + d, ca + d
    for r in range(d):
        s = w[mo + r]
        for c in range(d):
            s += w[P + r * d + c] * w[ca + c]
        w[_V + r] = s
    _eye_plus_product(w, P, L, d)
    inverse(w, _M, _X, d)
    _apply_inverse(w, _V, P, out, out + d, d)  # mean M⁻¹ (m + P η), covariance M⁻¹ P


@inline
def to_moment2(w, out, a, mean_only):  # pragma: no cover - compiled
    """A 2-D canonical message to moment form (or only its mean), the inverse in closed form;
    False if the precision is not positive definite."""
    p00, p01, p11 = w[a + 2], 0.5 * (w[a + 3] + w[a + 4]), w[a + 5]
    det = p00 * p11 - p01 * p01
    if not (0.0 < p00 < np.inf and 0.0 < det < np.inf):
        return False
    r = 1.0 / det
    c00, c01, c11 = p11 * r, -p01 * r, p00 * r
    e0, e1 = w[a], w[a + 1]
    w[out] = c00 * e0 + c01 * e1
    w[out + 1] = c01 * e0 + c11 * e1
    if not mean_only:
        w[out + 2], w[out + 3], w[out + 4], w[out + 5] = c00, c01, c01, c11
    return True


@inline
def to_canonical4(w, out, a):  # pragma: no cover - compiled
    """A 4-D moment message to canonical form: P = L Lᵀ, Λ = L⁻ᵀ L⁻¹, η = Λ m; False if P is
    not positive definite."""
    d = 4
    P = a + d
    for c in range(d):
        s = w[P + c * d + c]
        for q in range(c):
            s -= w[_L + c * d + q] * w[_L + c * d + q]
        if not (s > 0.0 and s < np.inf):
            return False
        w[_L + c * d + c] = math.sqrt(s)
        for r in range(c + 1, d):
            t = w[P + r * d + c]
            for q in range(c):
                t -= w[_L + r * d + q] * w[_L + c * d + q]
            w[_L + r * d + c] = t / w[_L + c * d + c]
    for c in range(d):  # X = L⁻¹ (lower triangular), column by column
        for r in range(d):
            if r < c:
                w[_X + r * d + c] = 0.0
                continue
            t = 1.0 if r == c else 0.0
            for q in range(c, r):
                t -= w[_L + r * d + q] * w[_X + q * d + c]
            w[_X + r * d + c] = t / w[_L + r * d + r]
    prec = out + d
    for r in range(d):
        for c in range(r, d):
            t = 0.0
            for q in range(c, d):
                t += w[_X + q * d + r] * w[_X + q * d + c]
            w[prec + r * d + c] = t
            w[prec + c * d + r] = t
    for r in range(d):
        t = 0.0
        for c in range(d):
            t += w[prec + r * d + c] * w[a + c]
        w[out + r] = t
    return True


@inline
def push_point(w, out, x, u, A, B, N0, b0, d, du):  # pragma: no cover - compiled
    """Message to y of N(y; A x + B u + b, Σ) from a moment message on x and a point mass u:
    mean A m + (b + B u), covariance A P Aᵀ + Σ (:func:`fgraph.kernels_linear.affine`)."""
    P = x + d
    for r in range(d):
        s = w[b0 + r]
        for q in range(du):
            s += w[B + r * du + q] * w[u + q]
        for c in range(d):
            s += w[A + r * d + c] * w[x + c]
        w[out + r] = s
        for c in range(d):
            t = 0.0
            for q in range(d):
                t += w[A + r * d + q] * w[P + q * d + c]
            w[_AP + r * d + c] = t
    cov = out + d
    for r in range(d):
        for c in range(r, d):
            t = 0.0
            for q in range(d):
                t += w[_AP + r * d + q] * w[A + c * d + q]
            t += 0.5 * (w[N0 + r * d + c] + w[N0 + c * d + r])
            w[cov + r * d + c] = t
            w[cov + c * d + r] = t


@inline
def lift(w, out, y, k, table, C, null, K, use_index, dx):  # pragma: no cover - compiled
    """The switching observation's collapsed message to x (⑤, eq. ``obs_msg_sum``):
    Λ = P_y + Σₖ wₖ Σₖ (the normalised weights at ``k``, or Σ_{k*} for the index at ``k``),
    precision Cᵀ Λ⁻¹ C + the nullspace precision, information Cᵀ Λ⁻¹ m_y
    (:func:`fgraph.kernels_switching.obs_lift2`, diagonal Σₖ). False if Λ is not positive
    definite."""
    a, b, dd = w[y + 2], w[y + 4], w[y + 5]
    if use_index:
        kk = int(w[k])
        a += w[table + 2 * kk]
        dd += w[table + 2 * kk + 1]
    else:
        for j in range(K):  # the normalised weights of the mixture (see `softmax`)
            wj = w[k + j]
            a += wj * w[table + 2 * j]
            b += wj * 0.0
            dd += wj * w[table + 2 * j + 1]
    det = a * dd - b * b
    if not (0.0 < a < np.inf and 0.0 < det < np.inf):
        return False
    r = 1.0 / det
    i00, i01, i11 = dd * r, -b * r, a * r
    m0, m1 = w[y], w[y + 1]
    prec = out + dx
    for p in range(dx):
        c0p, c1p = w[C + p], w[C + dx + p]
        w[out + p] = (i00 * c0p + i01 * c1p) * m0 + (i01 * c0p + i11 * c1p) * m1
        for q in range(p, dx):
            c0q, c1q = w[C + q], w[C + dx + q]
            t = c0p * (i00 * c0q + i01 * c1q) + c1p * (i01 * c0q + i11 * c1q) + \
                w[null + p * dx + q]
            w[prec + p * dx + q] = t
            w[prec + q * dx + p] = t
    return True


@inline
def softmax(w, out, a, K):  # pragma: no cover - compiled
    """The normalised weights of the log weights at ``a``: exp(a − max a) / Σ (as fgraph's
    ``switching_observation._weights``)."""
    top = w[a]
    for j in range(1, K):
        top = max(top, w[a + j])
    total = 0.0
    for j in range(K):
        e = math.exp(w[a + j] - top)
        w[out + j] = e
        total += e
    for j in range(K):
        w[out + j] /= total


@inline
def evidence(w, out, x, y, table, C, K, dx):  # pragma: no cover - compiled
    """The switching observation's message to k (⑧): log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ)
    for every k (:func:`fgraph.kernels_switching.obs_evidence2`, diagonal Σₖ). False if a
    covariance is not positive definite."""
    Px = x + dx
    z0, z1 = -w[y], -w[y + 1]
    for q in range(dx):
        z0 += w[C + q] * w[x + q]
        z1 += w[C + dx + q] * w[x + q]
        t0 = 0.0
        t1 = 0.0
        for c in range(dx):
            t0 += w[Px + q * dx + c] * w[C + c]
            t1 += w[Px + q * dx + c] * w[C + dx + c]
        w[_AP + 2 * q] = t0
        w[_AP + 2 * q + 1] = t1
    s00, s10, s11 = w[y + 2], w[y + 4], w[y + 5]
    for q in range(dx):
        s00 += w[C + q] * w[_AP + 2 * q]
        s10 += 0.5 * (w[C + dx + q] * w[_AP + 2 * q] + w[C + q] * w[_AP + 2 * q + 1])
        s11 += w[C + dx + q] * w[_AP + 2 * q + 1]
    xx, xy, yy = z0 * z0, 2.0 * z0 * z1, z1 * z1
    for j in range(K):
        a, b, dd = s00 + w[table + 2 * j], s10, s11 + w[table + 2 * j + 1]
        det = a * dd - b * b
        if not (0.0 < a < np.inf and 0.0 < det < np.inf):
            return False
        quad = (dd * xx - b * xy + a * yy) / det
        w[out + j] = -0.5 * (quad + log_positive(det)) - _LOG_2PI
    return True


@inline
def _dispatch(w, op):  # pragma: no cover - compiled
    """Run one op; False where a matrix is not positive definite."""
    code, out, a, b, c, d, e, f = op[0], op[1], op[2], op[3], op[4], op[5], op[6], op[7]
    if code == 0:
        for j in range(c):
            w[out + j] = w[a + j] + w[b + j]
    elif code == 1:
        fuse(w, out, a, b, 2)
    elif code == 2:
        fuse(w, out, a, b, 4)
    elif code == 3:
        return to_moment2(w, out, a, False)
    elif code == 4:
        return to_canonical4(w, out, a)
    elif code == 5:
        return to_moment2(w, out, a, True)
    elif code == 6:
        for j in range(b):
            w[out + j] = w[a + j]
    elif code == 7:
        best = 0  # the first maximum, the running maximum kept in a register
        top = w[a]
        for j in range(1, b):
            v = w[a + j]
            best = j if v > top else best
            top = v if v > top else top
        w[out] = best
    elif code == 8:
        pull_back_c(w, out, a, b, c, d, e, f, 4, 4, 2)
    elif code == 9:
        pull_back_c(w, out, a, b, c, d, e, f, 4, 2, 4)
    elif code == 10:
        return pull_back_m(w, out, a, b, c, d, e, f, 4, 4, 2)
    elif code == 11:
        return pull_back_m(w, out, a, b, c, d, e, f, 4, 2, 4)
    elif code == 12:
        push_point(w, out, a, b, c, d, e, f, 4, 2)
    elif code == 13:
        return lift(w, out, a, b, c, d, e, f, False, 4)
    elif code == 14:
        return lift(w, out, a, b, c, d, e, f, True, 4)
    elif code == 16:
        softmax(w, out, a, b)
    elif code == 15:
        return evidence(w, out, a, b, c, d, e, 4)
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
