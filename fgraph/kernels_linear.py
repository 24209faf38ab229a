"""Compiled kernels of the linear-Gaussian rules and of the Gaussian product (numba; see
:mod:`fgraph.kernels` for the flat layout and how the rules use them).

:func:`pull_back` and :func:`pull_back_moment` are the messages of
:class:`~fgraph.LinearGaussian` toward an input, :func:`affine` its message toward the output,
:func:`fuse` the product of a moment and a canonical message (:func:`fgraph.products.multiply`).
The matrices inverted are non-singular by construction (``I + Λ Σ``, ``I + P Λ`` with
Λ, Σ, P ⪰ 0: every eigenvalue ≥ 1, so exact for zero-precision directions); they are
inverted in closed form (the 4 × 4 and 2 × 2 adjugates).
"""

from __future__ import annotations

import math

import numpy as np

from fgraph import kernels_lanes as lanes
from fgraph._numba import inline, jit

__all__ = ["affine", "fuse", "pull_back", "pull_back_moment"]


@inline
def _inverse4(M, X):  # pragma: no cover - compiled
    """X ← M⁻¹ for a 4 × 4 M by the adjugate (Laplace expansion in the 2 × 2 minors of rows
    (0, 1) and (2, 3), as :func:`fgraph.soa.inverse4`): branch-free, about twice as fast as
    elimination, and as accurate for these matrices (det M ≥ 1, eigenvalues ≥ 1)."""
    a00, a01, a02, a03 = M[0, 0], M[0, 1], M[0, 2], M[0, 3]
    a10, a11, a12, a13 = M[1, 0], M[1, 1], M[1, 2], M[1, 3]
    a20, a21, a22, a23 = M[2, 0], M[2, 1], M[2, 2], M[2, 3]
    a30, a31, a32, a33 = M[3, 0], M[3, 1], M[3, 2], M[3, 3]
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
    X[0, 0] = (a11 * c5 - a12 * c4 + a13 * c3) * r
    X[0, 1] = (a02 * c4 - a01 * c5 - a03 * c3) * r
    X[0, 2] = (a31 * s5 - a32 * s4 + a33 * s3) * r
    X[0, 3] = (a22 * s4 - a21 * s5 - a23 * s3) * r
    X[1, 0] = (a12 * c2 - a10 * c5 - a13 * c1) * r
    X[1, 1] = (a00 * c5 - a02 * c2 + a03 * c1) * r
    X[1, 2] = (a32 * s2 - a30 * s5 - a33 * s1) * r
    X[1, 3] = (a20 * s5 - a22 * s2 + a23 * s1) * r
    X[2, 0] = (a10 * c4 - a11 * c2 + a13 * c0) * r
    X[2, 1] = (a01 * c2 - a00 * c4 - a03 * c0) * r
    X[2, 2] = (a30 * s4 - a31 * s2 + a33 * s0) * r
    X[2, 3] = (a21 * s2 - a20 * s4 - a23 * s0) * r
    X[3, 0] = (a11 * c1 - a10 * c3 - a12 * c0) * r
    X[3, 1] = (a00 * c3 - a01 * c1 + a02 * c0) * r
    X[3, 2] = (a31 * s1 - a30 * s3 - a32 * s0) * r
    X[3, 3] = (a20 * s3 - a21 * s1 + a22 * s0) * r


@inline
def _inverse(M, X, d):  # pragma: no cover - compiled
    """X ← M⁻¹ for M non-singular by construction, in closed form (d = 4: :func:`_inverse4`;
    d = 2: the 2 × 2 adjugate; d is a compile-time constant)."""
    if d == 4:
        _inverse4(M, X)
    else:
        r = 1.0 / (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0])
        X[0, 0], X[0, 1] = M[1, 1] * r, -M[0, 1] * r
        X[1, 0], X[1, 1] = -M[1, 0] * r, M[0, 0] * r


@inline
def _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, d):  # pragma: no cover - compiled
    n = max(lam.shape[0], eta.shape[0], noise.shape[0], offset.shape[0], A.shape[0],
            Aj.shape[0], mj.shape[0], Pj.shape[0])
    dx, dj = A.shape[2], Aj.shape[2]
    sl, se, sn = lam.shape[0] > 1, eta.shape[0] > 1, noise.shape[0] > 1
    so, sa = offset.shape[0] > 1, A.shape[0] > 1
    saj, smj, spj = Aj.shape[0] > 1, mj.shape[0] > 1, Pj.shape[0] > 1
    out_eta = np.empty((n, dx))
    out_prec = np.empty((n, dx, dx))
    M = np.empty((d, d))
    v = np.empty(d)
    X = np.empty((d, d))
    W = np.empty((d, d))
    col = np.empty(d)
    WA = np.empty((d, dx))
    S = np.empty((d, d))
    b = np.empty(d)
    AP = np.empty((d, dj))
    for i in range(n):
        L, e, Ai = lam[i * sl], eta[i * se], A[i * sa]
        N0, b0, Bj, m2, P2 = noise[i * sn], offset[i * so], Aj[i * saj], mj[i * smj], Pj[i * spj]
        for r in range(d):  # the other input absorbed: S = Σ + Aⱼ Pⱼ Aⱼᵀ, b = b₀ + Aⱼ mⱼ
            t = b0[r]
            for q in range(dj):
                t += Bj[r, q] * m2[q]
                u = 0.0
                for c in range(dj):
                    u += Bj[r, c] * P2[c, q]
                AP[r, q] = u
            b[r] = t
        for r in range(d):
            for c in range(r, d):
                t = 0.0
                for q in range(dj):
                    t += AP[r, q] * Bj[c, q]
                S[r, c] = N0[r, c] + t
                S[c, r] = N0[c, r] + t
        for r in range(d):
            s = 0.0
            for c in range(d):
                s += L[r, c] * b[c]
            v[r] = e[r] - s
            for c in range(d):
                t = 1.0 if r == c else 0.0
                for q in range(d):
                    t += L[r, q] * S[q, c]
                M[r, c] = t
        _inverse(M, X, d)
        for r in range(d):  # W = M⁻¹ Λ (symmetric: its upper triangle, mirrored), M⁻¹ (η − Λ b)
            t = 0.0
            for q in range(d):
                t += X[r, q] * v[q]
            col[r] = t
            for c in range(r, d):
                t = 0.0
                for q in range(d):
                    t += X[r, q] * L[q, c]
                W[r, c] = W[c, r] = t
        for r in range(d):
            for q in range(dx):
                t = 0.0
                for c in range(d):
                    t += W[r, c] * Ai[c, q]
                WA[r, q] = t
        for p in range(dx):  # Aᵀ W A: the upper triangle, mirrored (exactly symmetric)
            t = 0.0
            for r in range(d):
                t += Ai[r, p] * col[r]
            out_eta[i, p] = t
            for q in range(p, dx):
                t = 0.0
                for r in range(d):
                    t += Ai[r, p] * WA[r, q]
                out_prec[i, p, q] = out_prec[i, q, p] = t
    return out_eta, out_prec


_NOTHING = (np.zeros((1, 4, 0)), np.zeros((1, 0)), np.zeros((1, 0, 0)))


def pull_back(lam, eta, noise, offset, A, absorb=_NOTHING):
    """Message to an input x of N(y; A x + b, Σ) from a canonical message (η, Λ) on y
    (:func:`fgraph.factors.linear_gaussian._pull_back_canonical`, the backward recursion of
    Sec. IV-B): with W = (I + Λ Σ)⁻¹ Λ and e = (I + Λ Σ)⁻¹ (η − Λ b), precision Aᵀ W A
    (symmetrised) and information Aᵀ e. ``absorb = (Aⱼ, mⱼ, Pⱼ)`` first integrates another
    input's moment message into the noise and offset (Σ + Aⱼ Pⱼ Aⱼᵀ, b + Aⱼ mⱼ: the control
    message of the forward pass, Fig. 3(b), in one pass). Flat layout, y of dimension d = 4
    (:data:`DIMS`); returns ``(eta (n, dx), prec (n, dx, dx))``.
    """
    if max(lam.shape[0], eta.shape[0], absorb[1].shape[0], absorb[2].shape[0]) >= lanes.MIN_BATCH:
        out = lanes.pull_back(lam, eta, noise, offset, A, *absorb)  # a large batch, SIMD
        if out is not None:
            return out
    return _pull_back4(lam, eta, noise, offset, A, *absorb)


@jit
def _pull_back4(lam, eta, noise, offset, A, Aj, mj, Pj):  # pragma: no cover - compiled
    return _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, 4)



@inline
def _pull_back_moment(mean_y, cov_y, noise, offset, A, d):  # pragma: no cover - compiled
    n = max(mean_y.shape[0], cov_y.shape[0], noise.shape[0], offset.shape[0], A.shape[0])
    dx = A.shape[2]
    sm, sp, sn = mean_y.shape[0] > 1, cov_y.shape[0] > 1, noise.shape[0] > 1
    so, sa = offset.shape[0] > 1, A.shape[0] > 1
    out_eta = np.empty((n, dx))
    out_prec = np.empty((n, dx, dx))
    L = np.empty((d, d))
    Z = np.empty((d, dx + 1))
    for i in range(n):
        Py, S, Ai, m, b = cov_y[i * sp], noise[i * sn], A[i * sa], mean_y[i * sm], offset[i * so]
        for c in range(d):  # Cholesky V = L Lᵀ of V = P_y + Σ (lower triangle read)
            s = Py[c, c] + S[c, c]
            for q in range(c):
                s -= L[c, q] * L[c, q]
            if not (s > 0.0 and s < np.inf):  # False for NaN
                return out_eta, out_prec, i
            L[c, c] = math.sqrt(s)
            for r in range(c + 1, d):
                t = Py[r, c] + S[r, c]
                for q in range(c):
                    t -= L[r, q] * L[c, q]
                L[r, c] = t / L[c, c]
        for r in range(d):  # Z = L⁻¹ [A | m_y − b]
            for j in range(dx + 1):
                t = Ai[r, j] if j < dx else m[r] - b[r]
                for q in range(r):
                    t -= L[r, q] * Z[q, j]
                Z[r, j] = t / L[r, r]
        for p in range(dx):
            for q in range(p, dx + 1):
                t = 0.0
                for r in range(d):
                    t += Z[r, p] * Z[r, q]
                if q == dx:
                    out_eta[i, p] = t
                else:
                    out_prec[i, p, q] = out_prec[i, q, p] = t
    return out_eta, out_prec, -1


def pull_back_moment(mean_y, cov_y, noise, offset, A):
    """Message to an input x of N(y; A x + b, Σ) from a moment message N(m_y, P_y) on y
    (:func:`fgraph.factors.linear_gaussian._pull_back_moment`): with V = P_y + Σ = L Lᵀ and
    Z = L⁻¹ [A | m_y − b], precision Aᵀ V⁻¹ A = Zᵀ Z (exactly symmetric) and information
    Aᵀ V⁻¹ (m_y − b). Flat layout, y of dimension d = 4 (:data:`DIMS`); returns
    ``(eta, prec, bad)``, ``bad`` the first element whose V is not positive definite (−1 if
    none)."""
    return _pull_back_moment4(mean_y, cov_y, noise, offset, A)


@jit
def _pull_back_moment4(mean_y, cov_y, noise, offset, A):  # pragma: no cover - compiled
    return _pull_back_moment(mean_y, cov_y, noise, offset, A, 4)



@inline
def _fuse(m, P, eta, prec, d):  # pragma: no cover - compiled
    n = max(m.shape[0], P.shape[0], eta.shape[0], prec.shape[0])
    sm, sp, se, sl = m.shape[0] > 1, P.shape[0] > 1, eta.shape[0] > 1, prec.shape[0] > 1
    out_m = np.empty((n, d))
    out_P = np.empty((n, d, d))
    M = np.empty((d, d))
    v = np.empty(d)
    X = np.empty((d, d))
    for i in range(n):
        Pi, Li, mi, ei = P[i * sp], prec[i * sl], m[i * sm], eta[i * se]
        for r in range(d):
            s = mi[r]
            for c in range(d):
                s += Pi[r, c] * ei[c]
                t = 1.0 if r == c else 0.0
                for q in range(d):
                    t += Pi[r, q] * Li[q, c]
                M[r, c] = t
            v[r] = s
        _inverse(M, X, d)
        for r in range(d):  # M⁻¹ (m + P η) and M⁻¹ P (symmetric: the upper triangle, mirrored)
            t = 0.0
            for q in range(d):
                t += X[r, q] * v[q]
            out_m[i, r] = t
            for c in range(r, d):
                t = 0.0
                for q in range(d):
                    t += X[r, q] * Pi[q, c]
                out_P[i, r, c] = out_P[i, c, r] = t
    return out_m, out_P


def fuse(m, P, eta, prec):
    """N(m, P) · exp(−½ xᵀΛx + ηᵀx) in moment form (:func:`fgraph.products._fuse`, eqs.
    ``kf_update_cov``/``kf_update_mean`` and ``P_fuse``/``m_fuse`` without forming P⁻¹):
    M = I + P Λ, covariance M⁻¹ P (symmetrised), mean M⁻¹ (m + P η). Flat layout, d in
    :data:`FUSE_DIMS`."""
    if P.shape[-1] == 4:
        if max(m.shape[0], P.shape[0], eta.shape[0], prec.shape[0]) >= lanes.MIN_BATCH:
            return lanes.fuse(m, P, eta, prec)  # a large batch, SIMD
        return _fuse4(m, P, eta, prec)
    return _fuse2(m, P, eta, prec)


@jit
def _fuse4(m, P, eta, prec):  # pragma: no cover - compiled
    return _fuse(m, P, eta, prec, 4)


@jit
def _fuse2(m, P, eta, prec):  # pragma: no cover - compiled
    return _fuse(m, P, eta, prec, 2)


@inline
def _affine(A, m, P, offset, noise, dy, dx):  # pragma: no cover - compiled
    n = max(A.shape[0], m.shape[0], P.shape[0], offset.shape[0], noise.shape[0])
    sa, sm, sp = A.shape[0] > 1, m.shape[0] > 1, P.shape[0] > 1
    so, sn = offset.shape[0] > 1, noise.shape[0] > 1
    out_m = np.empty((n, dy))
    out_P = np.empty((n, dy, dy))
    AP = np.empty((dy, dx))
    for i in range(n):
        Ai, mi, Pi, bi, Ni = A[i * sa], m[i * sm], P[i * sp], offset[i * so], noise[i * sn]
        for r in range(dy):
            s = bi[r]
            for c in range(dx):
                s += Ai[r, c] * mi[c]
            out_m[i, r] = s
            for c in range(dx):
                t = 0.0
                for q in range(dx):
                    t += Ai[r, q] * Pi[q, c]
                AP[r, c] = t
        for r in range(dy):  # the upper triangle, mirrored (exactly symmetric)
            for c in range(r, dy):
                t = 0.0
                for q in range(dx):
                    t += AP[r, q] * Ai[c, q]
                out_P[i, r, c] = out_P[i, c, r] = t + 0.5 * (Ni[r, c] + Ni[c, r])
    return out_m, out_P


def affine(A, m, P, offset, noise):
    """N(m, P) pushed through y = A x + b + N(0, Σ) (eq. ``state_transition``'s prediction,
    :func:`fgraph.gaussian.affine`): mean A m + b, covariance A P Aᵀ + Σ (symmetrised).
    Flat layout, y of dimension d = 4 (:data:`DIMS`)."""
    if A.shape[2] == 4:  # the state's transition: both dimensions fixed at compile time
        if max(A.shape[0], m.shape[0], P.shape[0], offset.shape[0],
               noise.shape[0]) >= lanes.MIN_BATCH:
            return lanes.affine(A, m, P, offset, noise)  # a large batch, SIMD
        return _affine4x4(A, m, P, offset, noise)
    return _affine4(A, m, P, offset, noise)


@jit
def _affine4(A, m, P, offset, noise):  # pragma: no cover - compiled
    return _affine(A, m, P, offset, noise, 4, A.shape[2])


@jit
def _affine4x4(A, m, P, offset, noise):  # pragma: no cover - compiled
    return _affine(A, m, P, offset, noise, 4, 4)
