"""Compiled kernels (numba) for the Gaussian rules: one call per rule, a loop over the batch.

A rule written with numpy spends one call (~1 µs of Python and dispatch, plus a pass over the
batch) per operation; a rule on a 4 × 4 message is ten to twenty of them. These kernels do a
rule's whole sequence in one compiled loop over the batch, with the small matrices in
registers or cache: for one agent the call overhead of one numpy operation, for 1000 agents a
single pass over the messages.

Conventions: matrices are ``(n, r, c)``, vectors ``(n, r)``, C-contiguous float64, where each
input's leading ``n`` is the batch or 1 (shared by the whole batch, e.g. the model's A, B, Q).
:func:`flat` brings arrays with any leading batch dimensions to that layout and
:func:`unflat` back. Every kernel is tested against the numpy path it replaces
(``tests/fgraph/test_kernels.py``); the rules use the numpy path when numba is missing or when
``FGRAPH_NUMBA=0`` is set, and to raise their named errors (a kernel reports the first
element that is not positive definite; the rule then re-runs the numpy path, which names it).

The algebra (each kernel's docstring names the rule and the paper's equation): a small dense
solve by Gaussian elimination with partial pivoting, used only on matrices non-singular by
construction (``I + Λ Σ``, ``I + P Λ`` with Λ, Σ, P ⪰ 0: every eigenvalue ≥ 1, so exact for
zero-precision directions), and closed-form 2 × 2 inverses and determinants.
"""

from __future__ import annotations

import math
import os

import numpy as np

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
    "pull_back",
    "pull_back_moment",
    "unflat",
]

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; the numpy path remains
    njit = None

#: whether the rules use these kernels (numba importable and not disabled by FGRAPH_NUMBA=0)
ENABLED = njit is not None and os.environ.get("FGRAPH_NUMBA", "1") != "0"

_LOG_2PI = math.log(2.0 * math.pi)


def _jit(fn):
    return njit(cache=True, nogil=True, error_model="numpy")(fn) if njit is not None else fn


def jit(fn):
    """``numba.njit(cache=True)`` for kernels defined elsewhere (the function itself without
    numba)."""
    return _jit(fn)


def _inline(fn):
    """A kernel body, inlined into entry points that fix its dimension d: with d a
    compile-time constant the small loops unroll (about twice as fast as a generic d)."""
    return njit(inline="always", error_model="numpy")(fn) if njit is not None else fn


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
            if a.dtype == _F64 and a.flags.c_contiguous:
                out.append(a[None])
            else:
                out.append(np.ascontiguousarray(a, dtype=np.float64)[None])
        return (), out
    batch = kernel_batch(shaping, others)
    if batch is None:
        return None
    return batch, [flat(a, core, batch) for a, core in shaping + others]


def flat(a: np.ndarray, core: int, batch: tuple[int, ...]) -> np.ndarray:
    """``a`` (..., *core) as ``(n or 1, *core)``, C-contiguous float64; ``n = prod(batch)``.
    An input without batch dimensions, or broadcast from one element, stays one element."""
    if a.ndim == core:  # one message (the common case of a single agent)
        if a.dtype == _F64 and a.flags.c_contiguous:
            return a[None]
        return np.ascontiguousarray(a, dtype=np.float64)[None]
    if a.dtype != _F64:  # (numba's arrays carry an equal but distinct dtype object)
        a = a.astype(np.float64)
    lead = a.ndim - core
    if not any(a.strides[:lead]):  # a broadcast view of one element: shared, not copied
        out = a[(0,) * lead][None]
    elif a.shape[:lead] == batch:
        out = a.reshape((-1, *a.shape[lead:]))
    elif all(s == 1 for s in a.shape[:lead]):
        out = a.reshape((1, *a.shape[lead:]))
    else:
        out = np.broadcast_to(a, (*batch, *a.shape[lead:])).reshape((-1, *a.shape[lead:]))
    return out if out.flags.c_contiguous else np.ascontiguousarray(out)


def unflat(a: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """A kernel's output ``(n, *core)`` as ``(*batch, *core)`` (a view)."""
    if not batch:
        return a[0]
    return a if len(batch) == 1 else a.reshape((*batch, *a.shape[1:]))


# --------------------------------------------------------------------------- helpers


@_inline
def _solve(M, R, d, k):  # pragma: no cover - compiled
    """R[:, :k] ← M⁻¹ R[:, :k] in place (Gaussian elimination, partial pivoting; M destroyed)."""
    for c in range(d):
        p = c
        best = abs(M[c, c])
        for r in range(c + 1, d):
            v = abs(M[r, c])
            if v > best:
                best, p = v, r
        if p != c:
            for j in range(d):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            for j in range(k):
                R[c, j], R[p, j] = R[p, j], R[c, j]
        inv = 1.0 / M[c, c]
        for r in range(c + 1, d):
            f = M[r, c] * inv
            if f != 0.0:
                for j in range(c + 1, d):
                    M[r, j] -= f * M[c, j]
                for j in range(k):
                    R[r, j] -= f * R[c, j]
    for c in range(d - 1, -1, -1):
        inv = 1.0 / M[c, c]
        for j in range(k):
            s = R[c, j]
            for q in range(c + 1, d):
                s -= M[c, q] * R[q, j]
            R[c, j] = s * inv


# --------------------------------------------------------------------------- kernels


@_inline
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
    R = np.empty((d, d + 1))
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
            R[r, d] = e[r] - s
            for c in range(d):
                R[r, c] = L[r, c]
                t = 1.0 if r == c else 0.0
                for q in range(d):
                    t += L[r, q] * S[q, c]
                M[r, c] = t
        _solve(M, R, d, d + 1)
        for r in range(d):  # W = M⁻¹ Λ is symmetric in exact arithmetic: symmetrise it
            for c in range(r + 1, d):
                R[r, c] = R[c, r] = 0.5 * (R[r, c] + R[c, r])
        for r in range(d):
            for q in range(dx):
                t = 0.0
                for c in range(d):
                    t += R[r, c] * Ai[c, q]
                WA[r, q] = t
        for p in range(dx):  # Aᵀ W A: the upper triangle, mirrored (exactly symmetric)
            t = 0.0
            for r in range(d):
                t += Ai[r, p] * R[r, d]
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
    return _pull_back4(lam, eta, noise, offset, A, *absorb)


@_jit
def _pull_back4(lam, eta, noise, offset, A, Aj, mj, Pj):  # pragma: no cover - compiled
    return _pull_back(lam, eta, noise, offset, A, Aj, mj, Pj, 4)



@_inline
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


@_jit
def _pull_back_moment4(mean_y, cov_y, noise, offset, A):  # pragma: no cover - compiled
    return _pull_back_moment(mean_y, cov_y, noise, offset, A, 4)



@_inline
def _fuse(m, P, eta, prec, d):  # pragma: no cover - compiled
    n = max(m.shape[0], P.shape[0], eta.shape[0], prec.shape[0])
    sm, sp, se, sl = m.shape[0] > 1, P.shape[0] > 1, eta.shape[0] > 1, prec.shape[0] > 1
    out_m = np.empty((n, d))
    out_P = np.empty((n, d, d))
    M = np.empty((d, d))
    R = np.empty((d, d + 1))
    for i in range(n):
        Pi, Li, mi, ei = P[i * sp], prec[i * sl], m[i * sm], eta[i * se]
        for r in range(d):
            s = mi[r]
            for c in range(d):
                s += Pi[r, c] * ei[c]
                R[r, c] = Pi[r, c]
                t = 1.0 if r == c else 0.0
                for q in range(d):
                    t += Pi[r, q] * Li[q, c]
                M[r, c] = t
            R[r, d] = s
        _solve(M, R, d, d + 1)
        for r in range(d):
            out_m[i, r] = R[r, d]
            for c in range(r, d):
                out_P[i, r, c] = out_P[i, c, r] = 0.5 * (R[r, c] + R[c, r])
    return out_m, out_P


def fuse(m, P, eta, prec):
    """N(m, P) · exp(−½ xᵀΛx + ηᵀx) in moment form (:func:`fgraph.products._fuse`, eqs.
    ``kf_update_cov``/``kf_update_mean`` and ``P_fuse``/``m_fuse`` without forming P⁻¹):
    M = I + P Λ, covariance M⁻¹ P (symmetrised), mean M⁻¹ (m + P η). Flat layout, d in
    :data:`FUSE_DIMS`."""
    if P.shape[-1] == 4:
        return _fuse4(m, P, eta, prec)
    return _fuse2(m, P, eta, prec)


@_jit
def _fuse4(m, P, eta, prec):  # pragma: no cover - compiled
    return _fuse(m, P, eta, prec, 4)


@_jit
def _fuse2(m, P, eta, prec):  # pragma: no cover - compiled
    return _fuse(m, P, eta, prec, 2)


@_inline
def _affine(A, m, P, offset, noise, dy):  # pragma: no cover - compiled
    n = max(A.shape[0], m.shape[0], P.shape[0], offset.shape[0], noise.shape[0])
    dx = A.shape[2]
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
    return _affine4(A, m, P, offset, noise)


@_jit
def _affine4(A, m, P, offset, noise):  # pragma: no cover - compiled
    return _affine(A, m, P, offset, noise, 4)



@_inline
def _lam2(cov_y, table, w, index, i, sy, st, sw, si, use_index):  # pragma: no cover
    """Λ = P_y + Σₖ wₖ Σₖ (or Σ_{k*}) for batch element i, lower triangle (a, b, d)."""
    Py = cov_y[i * sy]
    a, b, d = Py[0, 0], Py[1, 0], Py[1, 1]
    Ti = table[i * st]
    if use_index:
        k = index[i * si]
        return a + Ti[k, 0, 0], b + Ti[k, 1, 0], d + Ti[k, 1, 1]
    wi = w[i * sw]
    for k in range(Ti.shape[0]):
        a += wi[k] * Ti[k, 0, 0]
        b += wi[k] * Ti[k, 1, 0]
        d += wi[k] * Ti[k, 1, 1]
    return a, b, d


@_jit
def _obs_lift2(mean_y, cov_y, table, w, index, C, null_prec):  # pragma: no cover - compiled
    use_index = index.shape[0] > 0
    n = max(mean_y.shape[0], cov_y.shape[0], table.shape[0], w.shape[0], index.shape[0])
    dx = C.shape[1]
    sy, st, sw = cov_y.shape[0] > 1, table.shape[0] > 1, w.shape[0] > 1
    si, sm = index.shape[0] > 1, mean_y.shape[0] > 1
    out_eta = np.empty((n, dx))
    out_prec = np.empty((n, dx, dx))
    IC = np.empty((2, dx))
    for i in range(n):
        a, b, d = _lam2(cov_y, table, w, index, i, sy, st, sw, si, use_index)
        det = a * d - b * b
        if not (0.0 < a < np.inf and 0.0 < det < np.inf):  # False for NaN
            return out_eta, out_prec, i
        r = 1.0 / det
        i00, i01, i11 = d * r, -b * r, a * r
        for q in range(dx):
            IC[0, q] = i00 * C[0, q] + i01 * C[1, q]
            IC[1, q] = i01 * C[0, q] + i11 * C[1, q]
        m0, m1 = mean_y[i * sm, 0], mean_y[i * sm, 1]
        for p in range(dx):
            out_eta[i, p] = IC[0, p] * m0 + IC[1, p] * m1
            for q in range(p, dx):
                t = C[0, p] * IC[0, q] + C[1, p] * IC[1, q] + null_prec[p, q]
                out_prec[i, p, q] = out_prec[i, q, p] = t
    return out_eta, out_prec, -1


def obs_lift2(mean_y, cov_y, table, w, index, C, null_prec):
    """Backward message ⑤ of the switching observation for dy = 2 (eq. ``obs_msg_sum``
    moment-matched in z = C x): Λ = P_y + Σₖ wₖ Σₖ (``index`` non-empty: Σ_{k*} of a decided
    k), precision Cᵀ Λ⁻¹ C + σ⁻²(I − C⁺C) and information Cᵀ Λ⁻¹ m_y, Λ⁻¹ in closed form.
    Flat layout: ``table (n, K, 2, 2)``, ``w (n, K)`` normalised weights, ``index (n,)`` int
    (or empty). Returns ``(eta, prec, bad)``, ``bad`` the first element whose Λ is not
    positive definite (−1 if none)."""
    return _obs_lift2(mean_y, cov_y, table, w, index, C, null_prec)


@_jit
def _obs_evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs):  # pragma: no cover
    n = max(mean_x.shape[0], cov_x.shape[0], mean_y.shape[0], cov_y.shape[0], table.shape[0])
    K, dx = table.shape[1], C.shape[1]
    smx, spx, smy = mean_x.shape[0] > 1, cov_x.shape[0] > 1, mean_y.shape[0] > 1
    spy, st = cov_y.shape[0] > 1, table.shape[0] > 1
    quad = np.empty((n, K))
    dets = np.empty((n, K))
    PC = np.empty((dx, 2))
    for i in range(n):
        mx, Px, my, Py, Ti = mean_x[i * smx], cov_x[i * spx], mean_y[i * smy], cov_y[i * spy], \
            table[i * st]
        z0 = -my[0]
        z1 = -my[1]
        for q in range(dx):
            z0 += C[0, q] * mx[q]
            z1 += C[1, q] * mx[q]
            PC[q, 0] = 0.0
            PC[q, 1] = 0.0
            for c in range(dx):
                PC[q, 0] += Px[q, c] * C[0, c]
                PC[q, 1] += Px[q, c] * C[1, c]
        s00, s10, s11 = Py[0, 0], Py[1, 0], Py[1, 1]
        for q in range(dx):
            s00 += C[0, q] * PC[q, 0]
            s10 += 0.5 * (C[1, q] * PC[q, 0] + C[0, q] * PC[q, 1])
            s11 += C[1, q] * PC[q, 1]
        xx, xy, yy = z0 * z0, 2.0 * z0 * z1, z1 * z1
        for k in range(K):
            a, b, d = s00 + Ti[k, 0, 0], s10 + Ti[k, 1, 0], s11 + Ti[k, 1, 1]
            det = a * d - b * b
            if not (0.0 < a < np.inf and 0.0 < det < np.inf):  # False for NaN
                return quad, dets, i
            q = (d * xx - b * xy + a * yy) / det
            if logs:
                quad[i, k] = -0.5 * (q + math.log(det)) - _LOG_2PI
            else:
                quad[i, k] = q
                dets[i, k] = det
    return quad, dets, -1


def obs_evidence2(mean_x, cov_x, mean_y, cov_y, table, C):
    """Forward message ⑧ of the switching observation for dy = 2: log N(C m_x; m_y,
    P_y + Σₖ + C P_x Cᵀ) for every k (2 × 2 determinant and quadratic form in closed form).
    Flat layout; returns ``(log_p (n, K), bad)`` as :func:`obs_lift2`. For a large batch the
    kernel returns the quadratic forms and determinants and numpy takes the logarithms
    (vectorised; numba's scalar ``log`` is ~10× slower there); for a few agents the kernel
    takes them (one call instead of four)."""
    n = max(mean_x.shape[0], cov_x.shape[0], mean_y.shape[0], cov_y.shape[0], table.shape[0])
    logs = n * table.shape[1] < 256  # a few agents: the logarithms in the loop
    quad, det, bad = _obs_evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs)
    if bad >= 0 or logs:
        return quad, bad
    quad += np.log(det)
    quad *= -0.5
    quad -= _LOG_2PI
    return quad, bad
