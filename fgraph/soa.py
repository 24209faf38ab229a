"""Structure-of-arrays kernels for large batches of small symmetric positive-definite
matrices.

A batch (..., d, d) is laid out as (d, d, N): every matrix entry is one contiguous vector
over the batch, and an unrolled Cholesky factorisation, triangular substitution or
inverse runs one vectorised numpy operation per entry. For d <= ``SOA_MAX_DIM`` and
batches of ``SOA_MIN_BATCH`` or more this beats one LAPACK call per matrix several times
over. :mod:`fgraph.linalg` chooses the path; the tests check both agree.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "SOA_MAX_DIM",
    "SOA_MIN_BATCH",
    "NotPositiveDefinite",
    "backward_soa",
    "chol_soa",
    "forward_soa",
    "from_soa",
    "inverse4",
    "logdet_soa",
    "spd_inverse_soa",
    "to_soa",
    "use_soa",
]

SOA_MAX_DIM = 6
SOA_MIN_BATCH = 48


class NotPositiveDefinite(Exception):
    """A Cholesky factorisation failed somewhere in the batch (the caller names it)."""


def use_soa(M: np.ndarray) -> bool:
    """Whether a batch of matrices (..., d, d) is large and small enough for these kernels."""
    d = M.shape[-1]
    return M.ndim > 2 and 0 < d <= SOA_MAX_DIM and M.size >= SOA_MIN_BATCH * d * d


def to_soa(M: np.ndarray) -> np.ndarray:
    """(..., r, c) -> (r, c, N) contiguous, N = prod(batch)."""
    r, c = M.shape[-2:]
    return np.ascontiguousarray(np.moveaxis(M.reshape(-1, r, c), 0, -1))


def from_soa(E: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """(r, c, N) -> (*batch, r, c) contiguous, the inverse of :func:`to_soa`."""
    return np.ascontiguousarray(np.moveaxis(E, -1, 0)).reshape(*batch, *E.shape[:2])


Factor = list[list[np.ndarray]]  # SoA lower factor: L[i][j] is an (N,) vector


def chol_soa(E: np.ndarray) -> Factor:
    """Unrolled Cholesky of SoA matrices ``E[i, j]`` (N,); lower factor as nested lists,
    with the reciprocal diagonal in ``L[j][j]`` (what the substitutions need)."""
    d = E.shape[0]
    L: Factor = [[None] * d for _ in range(d)]  # type: ignore[list-item]
    for j in range(d):
        s = E[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        if not np.all(s > 0.0):  # also catches NaN
            raise NotPositiveDefinite
        inv_r = 1.0 / np.sqrt(s)
        L[j][j] = inv_r
        for i in range(j + 1, d):
            t = E[i, j]
            for k in range(j):
                t = t - L[i][k] * L[j][k]
            L[i][j] = t * inv_r
    return L


def forward_soa(L: Factor, B: np.ndarray) -> list[np.ndarray]:
    """Solve ``L Y = B`` for SoA ``B`` (d, k, N); rows of ``Y`` as a list of (k, N)."""
    d = B.shape[0]
    Y: list[np.ndarray] = []
    for i in range(d):
        t = B[i]
        for k in range(i):
            t = t - L[i][k] * Y[k]
        Y.append(t * L[i][i])
    return Y


def backward_soa(L: Factor, Y: list[np.ndarray]) -> list[np.ndarray]:
    """Solve ``L^T X = Y``; rows of ``X`` as a list."""
    d = len(Y)
    X: list[np.ndarray] = [None] * d  # type: ignore[list-item]
    for i in range(d - 1, -1, -1):
        t = Y[i]
        for k in range(i + 1, d):
            t = t - L[k][i] * X[k]
        X[i] = t * L[i][i]
    return X


def spd_inverse_soa(E: np.ndarray) -> np.ndarray:
    """Exactly symmetric inverse of SoA SPD matrices via ``L^{-T} L^{-1}``."""
    d, N = E.shape[0], E.shape[-1]
    L = chol_soa(E)
    Li: list[list[np.ndarray]] = [[None] * d for _ in range(d)]  # type: ignore[list-item]
    for i in range(d):
        Li[i][i] = L[i][i]
        for j in range(i):
            t = L[i][j] * Li[j][j]
            for k in range(j + 1, i):
                t = t + L[i][k] * Li[k][j]
            Li[i][j] = -t * L[i][i]
    out = np.empty((d, d, N))
    for a in range(d):
        for b in range(a + 1):
            t = Li[a][a] * Li[a][b]
            for k in range(a + 1, d):
                t = t + Li[k][a] * Li[k][b]
            out[a, b] = t
            out[b, a] = t
    return out


def logdet_soa(L: Factor) -> np.ndarray:
    """``log det`` from the SoA factor (its diagonal holds reciprocals)."""
    return -2.0 * sum(np.log(L[j][j]) for j in range(len(L)))


def inverse4(M: np.ndarray) -> np.ndarray:
    """Inverse of a batch of general 4 × 4 matrices (..., 4, 4) by the adjugate, each entry
    one vectorised operation over the batch: the 2 × 2 minors of rows (0, 1) and of rows
    (2, 3) (Laplace expansion), the determinant from them, the adjugate over it.

    For matrices that are non-singular and well conditioned by construction (``I + P Λ``
    with P, Λ ⪰ 0 has every eigenvalue ≥ 1, so det ≥ 1): on 1000 matrices this is several
    times faster than one LAPACK call per matrix, to the same accuracy (tested).
    """
    batch = M.shape[:-2]
    E = to_soa(M)  # (4, 4, N): E[i, j] is entry (i, j) over the batch
    a00, a01, a02, a03 = E[0]
    a10, a11, a12, a13 = E[1]
    a20, a21, a22, a23 = E[2]
    a30, a31, a32, a33 = E[3]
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
    det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    adj = np.array((
        a11 * c5 - a12 * c4 + a13 * c3, a02 * c4 - a01 * c5 - a03 * c3,
        a31 * s5 - a32 * s4 + a33 * s3, a22 * s4 - a21 * s5 - a23 * s3,
        a12 * c2 - a10 * c5 - a13 * c1, a00 * c5 - a02 * c2 + a03 * c1,
        a32 * s2 - a30 * s5 - a33 * s1, a20 * s5 - a22 * s2 + a23 * s1,
        a10 * c4 - a11 * c2 + a13 * c0, a01 * c2 - a00 * c4 - a03 * c0,
        a30 * s4 - a31 * s2 + a33 * s0, a21 * s2 - a20 * s4 - a23 * s0,
        a11 * c1 - a10 * c3 - a12 * c0, a00 * c3 - a01 * c1 + a02 * c0,
        a31 * s1 - a30 * s3 - a32 * s0, a20 * s3 - a21 * s1 + a22 * s0,
    ))  # (16, N), row-major entries of adj(M)
    adj *= 1.0 / det
    return from_soa(adj.reshape(4, 4, -1), batch)
