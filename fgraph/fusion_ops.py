"""The ops of fused programs for one batch element (numba; see :mod:`fgraph.fusion_vm` for the
workspace layout and :mod:`fgraph.fusion` for the lowering).

Each op is one rule's closed form, reading its operands from the flat workspace ``w`` at the
offsets it is given and writing its result there; its temporaries live in the workspace's
scratch area at fixed offsets, so an op allocates nothing. The algebra is that of the compiled
kernels of :mod:`fgraph.kernels_linear` and :mod:`fgraph.kernels_switching` for one element
(tested against the engine's run of the same schedule, ``tests/fgraph/test_fusion.py``). The
ops that can meet a matrix that is not positive definite return ``False`` there.
"""

from __future__ import annotations

import math

import numpy as np

from fgraph._numba import inline
from fgraph.kernels_linear import _inverse4

__all__ = ["evidence", "fuse", "inverse", "lift", "pull_back_c", "pull_back_m", "push_point",
           "softmax", "to_canonical4", "to_moment2"]

_LOG_2PI = math.log(2.0 * math.pi)

# scratch offsets of the temporaries
_S, _B, _AP, _M, _X, _V, _COL, _W, _WA = 0, 16, 20, 36, 52, 68, 72, 76, 92  # up to 108
_L, _Z = 108, 124  # Cholesky factor (16) and L⁻¹ [A | m − b] (4 × 5 = 20), up to 144


@inline
def inverse(w, m, x, d):  # pragma: no cover - compiled
    """w[x:] ← (w[m:])⁻¹ for d = 4 or 2 (closed form; d a compile-time constant)."""
    if d == 4:  # the adjugate of the kernels, on views of the workspace
        _inverse4(w[m:m + 16].reshape((4, 4)), w[x:x + 16].reshape((4, 4)))
    else:
        r = 1.0 / (w[m] * w[m + 3] - w[m + 1] * w[m + 2])
        w[x], w[x + 1] = w[m + 3] * r, -w[m + 1] * r
        w[x + 2], w[x + 3] = -w[m + 2] * r, w[m] * r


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
        for c in range(d):
            t = 1.0 if r == c else 0.0
            for q in range(d):
                t += w[L + r * d + q] * w[_S + q * d + c]
            w[_M + r * d + c] = t
    inverse(w, _M, _X, d)
    for r in range(d):
        t = 0.0
        for q in range(d):
            t += w[_X + r * d + q] * w[_V + q]
        w[_COL + r] = t
        for c in range(r, d):
            t = 0.0
            for q in range(d):
                t += w[_X + r * d + q] * w[L + q * d + c]
            w[_W + r * d + c] = t
            w[_W + c * d + r] = t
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
            t = 1.0 if r == c else 0.0
            for q in range(d):
                t += w[P + r * d + q] * w[L + q * d + c]
            w[_M + r * d + c] = t
        w[_V + r] = s
    inverse(w, _M, _X, d)
    cov = out + d
    for r in range(d):
        t = 0.0
        for q in range(d):
            t += w[_X + r * d + q] * w[_V + q]
        w[out + r] = t
        for c in range(r, d):
            t = 0.0
            for q in range(d):
                t += w[_X + r * d + q] * w[P + q * d + c]
            w[cov + r * d + c] = t
            w[cov + c * d + r] = t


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
        q = (dd * xx - b * xy + a * yy) / det
        w[out + j] = -0.5 * (q + math.log(det)) - _LOG_2PI
    return True
