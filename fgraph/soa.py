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
