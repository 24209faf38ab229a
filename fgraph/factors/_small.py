"""Closed-form kernels for 2 × 2 matrices, vectorised over leading batch dimensions.

The switching observation works in a 2-D observation space (the paper's y = position): every
covariance it inverts or factorises is 2 × 2 (Λ̄ of eq. ``eq:obs_msg_sum``, the per-k
V_k = Q_goal⁻¹ + Σ^ckm(k) + C P Cᵀ of the forward message ⑧). For a symmetric 2 × 2 matrix
[[a, b], [b, d]] the inverse is [[d, −b], [−b, a]] / (ad − b²), the log-determinant
log(ad − b²) and the quadratic form (d x² − 2 b x y + a y²) / (ad − b²); positive
definiteness is a > 0 and ad − b² > 0 (Sylvester). These cost a handful of elementwise
operations over the whole batch, instead of one LAPACK call per matrix, and for a single
matrix they run on Python floats (no numpy call per entry).

The lower triangle is read (``M[..., 1, 0]``), as LAPACK's Cholesky does.
"""

from __future__ import annotations

import math

import numpy as np

from fgraph.linalg import _raise_not_pd

__all__ = ["evidence2", "general_inverse2", "spd_inverse2"]

_LOG_2PI = math.log(2.0 * math.pi)


def spd_inverse2(M: np.ndarray, name: str, what: str) -> np.ndarray:
    """Inverse of symmetric positive-definite 2 × 2 matrices ``M`` (..., 2, 2), exactly
    symmetric; ``ValueError`` naming ``name``/``what`` where one is not positive definite
    (or not finite)."""
    if M.ndim == 2:
        (a, _), (b, d) = M.tolist()
        det = a * d - b * b
        if not (0.0 < a < math.inf and 0.0 < det < math.inf):  # False for NaN
            _raise_not_pd(M, name, what, "")
        r = 1.0 / det
        return np.array(((d * r, -b * r), (-b * r, a * r)))
    a, b, d = M[..., 0, 0], M[..., 1, 0], M[..., 1, 1]
    det = a * d - b * b
    if not (a.min() > 0.0 and det.min() > 0.0 and det.max() < math.inf and a.max() < math.inf):
        _raise_not_pd(M, name, what, "")
    r = 1.0 / det
    out = np.empty(M.shape)
    out[..., 0, 0] = d * r
    out[..., 1, 1] = a * r
    out[..., 0, 1] = out[..., 1, 0] = -b * r
    return out


def general_inverse2(M: np.ndarray) -> np.ndarray:
    """Inverse of 2 × 2 matrices (..., 2, 2) known to be non-singular by construction
    (e.g. ``I + P Λ`` with P, Λ ⪰ 0, whose determinant is ≥ 1)."""
    if M.ndim == 2:
        (a, b), (c, d) = M.tolist()
        r = 1.0 / (a * d - b * c)
        return np.array(((d * r, -b * r), (-c * r, a * r)))
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    r = 1.0 / (a * d - b * c)
    out = np.empty(M.shape)
    out[..., 0, 0] = d * r
    out[..., 0, 1] = -b * r
    out[..., 1, 0] = -c * r
    out[..., 1, 1] = a * r
    return out


def evidence2(S: np.ndarray, table: np.ndarray, diff: np.ndarray, name: str,
              what: str) -> np.ndarray:
    """log N(diff; 0, S + table_k) for every k: ``S`` (..., 2, 2), ``table`` (..., K, 2, 2),
    ``diff`` (..., 2) -> (..., K); batch dims broadcast. ``ValueError`` naming ``name`` where
    some S + table_k is not positive definite."""
    if S.ndim == 2 and diff.ndim == 1 and table.ndim == 3:
        return _evidence2_one(S, table, diff, name, what)
    t00, t10, t11 = table[..., 0, 0], table[..., 1, 0], table[..., 1, 1]
    a = t00 + S[..., 0, 0, None]
    b = t10 + S[..., 1, 0, None]
    d = t11 + S[..., 1, 1, None]
    dx, dy = diff[..., 0, None], diff[..., 1, None]
    det = a * d - b * b
    if not (a.min() > 0.0 and det.min() > 0.0 and det.max() < math.inf):  # False for NaN
        _raise_not_pd(_stack_v(S, table), name, what, "")
    quad = (d * (dx * dx) - b * (2.0 * dx * dy) + a * (dy * dy)) / det
    return -0.5 * (quad + np.log(det)) - _LOG_2PI


def _evidence2_one(S: np.ndarray, table: np.ndarray, diff: np.ndarray, name: str,
                   what: str) -> np.ndarray:
    """:func:`evidence2` for one matrix S and one table (K, 2, 2), on Python floats (a
    reduction on a tiny array costs more than the K closed forms)."""
    (s00, _), (s10, s11) = S.tolist()
    dx, dy = diff.tolist()
    xx, xy, yy = dx * dx, 2.0 * dx * dy, dy * dy
    log = math.log
    out = []
    for (t00, _), (t10, t11) in table.tolist():
        a, b, d = t00 + s00, t10 + s10, t11 + s11
        det = a * d - b * b
        if not (0.0 < a < math.inf and 0.0 < det < math.inf):  # False for NaN
            _raise_not_pd(_stack_v(S, table), name, what, "")
        out.append(-0.5 * ((d * xx - b * xy + a * yy) / det + log(det)) - _LOG_2PI)
    return np.array(out)


def _stack_v(S: np.ndarray, table: np.ndarray) -> np.ndarray:
    """The matrices S + table_k (..., K, 2, 2), for the error message."""
    Sk = S[..., None, :, :]
    return np.broadcast_to(Sk, np.broadcast_shapes(Sk.shape, table.shape)) + table
