"""Compiled kernels of the switching observation's rules for a 2-D observation (numba; see
:mod:`fgraph.kernels` for the flat layout): the collapsed backward message ⑤
(:func:`obs_lift2`) and the per-k evidence ⑧ (:func:`obs_evidence2`), with every 2 × 2
inverse and determinant in closed form. A kernel reports the first batch element whose matrix
is not positive definite; the rule then re-runs its numpy path, which raises the named error.
"""

from __future__ import annotations

import math

import numpy as np

from fgraph._numba import AVAILABLE, inline, jit

__all__ = ["obs_evidence2", "obs_lift2"]

_LOG_2PI = math.log(2.0 * math.pi)


def _tab(table, k, e):
    """Entry e of Σₖ in a table of one batch element: e = 0, 1 the diagonal (0, 0), (1, 1),
    e = 2 the lower off-diagonal (1, 0); ``table`` is dense ``(K, 2, 2)`` or holds the
    diagonals ``(K, 2)`` (off-diagonal exactly 0). Compiled per layout (:func:`_tab_impl`)."""
    if table.ndim == 3:
        return table[k, 1, 0] if e == 2 else table[k, e, e]
    return 0.0 if e == 2 else table[k, e]


if AVAILABLE:
    from numba.extending import overload

    @overload(_tab)
    def _tab_impl(table, k, e):  # pragma: no cover - compiled
        if table.ndim == 3:
            def dense(table, k, e):
                if e == 2:
                    return table[k, 1, 0]
                return table[k, e, e]
            return dense

        def diagonal(table, k, e):
            if e == 2:
                return 0.0
            return table[k, e]
        return diagonal


@inline
def _lam2(cov_y, table, w, index, i, sy, st, sw, si, use_index):  # pragma: no cover
    """Λ = P_y + Σₖ wₖ Σₖ (or Σ_{k*}) for batch element i, lower triangle (a, b, d)."""
    Py = cov_y[i * sy]
    a, b, d = Py[0, 0], Py[1, 0], Py[1, 1]
    Ti = table[i * st]
    if use_index:
        k = index[i * si]
        return a + _tab(Ti, k, 0), b + _tab(Ti, k, 2), d + _tab(Ti, k, 1)
    wi = w[i * sw]
    for k in range(Ti.shape[0]):
        a += wi[k] * _tab(Ti, k, 0)
        b += wi[k] * _tab(Ti, k, 2)
        d += wi[k] * _tab(Ti, k, 1)
    return a, b, d


@inline
def _lift2(mean_y, cov_y, table, w, index, C, null_prec, dx):  # pragma: no cover - compiled
    use_index = index.shape[0] > 0
    n = max(mean_y.shape[0], cov_y.shape[0], table.shape[0], w.shape[0], index.shape[0])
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
    Flat layout: ``table (n, K, 2, 2)`` (or the diagonals ``(n, K, 2)`` of diagonal Σₖ),
    ``w (n, K)`` normalised weights, ``index (n,)`` int
    (or empty). Returns ``(eta, prec, bad)``, ``bad`` the first element whose Λ is not
    positive definite (−1 if none)."""
    if C.shape[1] == 4:
        kernel = _obs_lift2_4 if table.ndim == 4 else _obs_lift2_4d
        return kernel(mean_y, cov_y, table, w, index, C, null_prec)
    kernel = _obs_lift2 if table.ndim == 4 else _obs_lift2d
    return kernel(mean_y, cov_y, table, w, index, C, null_prec)


@jit
def _obs_lift2(mean_y, cov_y, table, w, index, C, null_prec):  # pragma: no cover - compiled
    return _lift2(mean_y, cov_y, table, w, index, C, null_prec, C.shape[1])


@jit
def _obs_lift2d(mean_y, cov_y, table, w, index, C, null_prec):  # pragma: no cover - compiled
    return _lift2(mean_y, cov_y, table, w, index, C, null_prec, C.shape[1])


@jit
def _obs_lift2_4(mean_y, cov_y, table, w, index, C, null_prec):  # pragma: no cover - compiled
    """:func:`_obs_lift2` for a 4-D x (the loops over x unrolled at compile time)."""
    return _lift2(mean_y, cov_y, table, w, index, C, null_prec, 4)


@jit
def _obs_lift2_4d(mean_y, cov_y, table, w, index, C, null_prec):  # pragma: no cover
    """:func:`_obs_lift2_4` for a table of diagonals ``(n, K, 2)``."""
    return _lift2(mean_y, cov_y, table, w, index, C, null_prec, 4)


@inline
def _evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs, dx):  # pragma: no cover
    n = max(mean_x.shape[0], cov_x.shape[0], mean_y.shape[0], cov_y.shape[0], table.shape[0])
    K = table.shape[1]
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
            a, b, d = s00 + _tab(Ti, k, 0), s10 + _tab(Ti, k, 2), s11 + _tab(Ti, k, 1)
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


@jit
def _obs_evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs):  # pragma: no cover
    return _evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs, C.shape[1])


@jit
def _obs_evidence2_4(mean_x, cov_x, mean_y, cov_y, table, C, logs):  # pragma: no cover
    """:func:`_obs_evidence2` for a 4-D x (the loops over x unrolled at compile time)."""
    return _evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs, 4)


@jit
def _obs_evidence2d(mean_x, cov_x, mean_y, cov_y, table, C, logs):  # pragma: no cover
    return _evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs, C.shape[1])


@jit
def _obs_evidence2_4d(mean_x, cov_x, mean_y, cov_y, table, C, logs):  # pragma: no cover
    """:func:`_obs_evidence2_4` for a table of diagonals ``(n, K, 2)``."""
    return _evidence2(mean_x, cov_x, mean_y, cov_y, table, C, logs, 4)


def obs_evidence2(mean_x, cov_x, mean_y, cov_y, table, C):
    """Forward message ⑧ of the switching observation for dy = 2: log N(C m_x; m_y,
    P_y + Σₖ + C P_x Cᵀ) for every k (2 × 2 determinant and quadratic form in closed form).
    Flat layout; returns ``(log_p (n, K), bad)`` as :func:`obs_lift2`. For a large batch the
    kernel returns the quadratic forms and determinants and numpy takes the logarithms
    (vectorised; numba's scalar ``log`` is ~10× slower there); for a few agents the kernel
    takes them (one call instead of four)."""
    n = max(mean_x.shape[0], cov_x.shape[0], mean_y.shape[0], cov_y.shape[0], table.shape[0])
    logs = n * table.shape[1] < 256  # a few agents: the logarithms in the loop
    if table.ndim == 4:
        kernel = _obs_evidence2_4 if C.shape[1] == 4 else _obs_evidence2
    else:
        kernel = _obs_evidence2_4d if C.shape[1] == 4 else _obs_evidence2d
    quad, det, bad = kernel(mean_x, cov_x, mean_y, cov_y, table, C, logs)
    if bad >= 0 or logs:
        return quad, bad
    quad += np.log(det)
    quad *= -0.5
    quad -= _LOG_2PI
    return quad, bad
