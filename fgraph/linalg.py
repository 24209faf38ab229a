"""Batched dense linear algebra for small matrices (leading batch dimensions everywhere).

The Gaussian messages of :mod:`fgraph.gaussian` are built on these helpers. Symmetric
positive-definite systems are factorised by Cholesky (which is also the definiteness
check); nothing forms an explicit inverse of a matrix it could solve with instead, and
results that are symmetric in exact arithmetic are returned exactly symmetric.

Two code paths, chosen by size and checked against each other in the tests:

* small batches call numpy's LAPACK gufuncs directly (``numpy.linalg._umath_linalg``,
  the kernels behind ``np.linalg.cholesky``/``solve``), skipping the public wrappers'
  per-call overhead, which dominates at d <= 4;
* large batches of small matrices (d <= ``SOA_MAX_DIM``) run an unrolled Cholesky and
  substitution in structure-of-arrays layout, one vectorised numpy operation per matrix
  entry across the whole batch, which beats one LAPACK call per matrix.
"""

from __future__ import annotations

from functools import cache

import numpy as np

try:  # the LAPACK kernels behind np.linalg, without the wrappers' overhead
    from numpy.linalg import _umath_linalg as _ul

    def _chol_lapack(M: np.ndarray) -> np.ndarray:
        return _ul.cholesky_lo(M, signature="d->d")

    def _solve_lapack(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        return _ul.solve(A, B, signature="dd->d")

    def _inv_lapack(A: np.ndarray) -> np.ndarray:
        return _ul.inv(A, signature="d->d")

except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _chol_lapack, _solve_lapack, _inv_lapack = np.linalg.cholesky, np.linalg.solve, np.linalg.inv

__all__ = [
    "SOA_MAX_DIM",
    "SOA_MIN_BATCH",
    "cho_logdet",
    "cho_solve_batched",
    "cholesky",
    "matmul",
    "matvec",
    "sandwich",
    "solve",
    "spd_inverse",
    "spd_solve",
    "symmetrize",
    "try_spd_solve",
]

SOA_MAX_DIM = 6
SOA_MIN_BATCH = 48


class _NotPD(Exception):
    """Internal: a Cholesky factorisation failed somewhere in the batch."""


def symmetrize(M: np.ndarray) -> np.ndarray:
    """Return ``(M + M^T) / 2`` over the last two axes (a new array)."""
    S = M + M.swapaxes(-1, -2)
    S *= 0.5
    return S


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``A @ v`` for ``A`` (..., m, d) and ``v`` (..., d) -> (..., m), batch dims broadcast.

    An unbatched ``A`` is one GEMM over the whole batch of vectors.
    """
    if A.ndim == 2:
        return v @ A.T
    return np.einsum("...ij,...j->...i", A, v)


def matmul(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X @ Y`` over leading batch dims; an unbatched ``Y`` becomes one GEMM on the
    flattened batch (numpy's matmul would loop over the batch)."""
    if Y.ndim == 2 and X.ndim > 2:
        return (X.reshape(-1, X.shape[-1]) @ Y).reshape(*X.shape[:-1], Y.shape[-1])
    return X @ Y


@cache
def _upper_pairs(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row/column indices of the upper triangle of an m x m matrix, and for every entry
    (i, j) the position of (min, max) among them (to gather a symmetric matrix)."""
    iu, ju = np.triu_indices(m)
    pos = np.empty((m, m), dtype=np.intp)
    pos[iu, ju] = np.arange(iu.size)
    pos[ju, iu] = np.arange(iu.size)
    return iu, ju, pos.reshape(-1)


def sandwich(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``A sym(M) A^T`` for ``A`` (..., m, d) and ``M`` (..., d, d), exactly symmetric,
    ``sym(M) = (M + M^T) / 2`` (``M`` is a covariance or precision).

    For an unbatched ``A`` and a large batch of ``M`` this is a single GEMM of the
    flattened ``M`` (N, d*d) with the symmetrised rows of ``A ⊗ A`` for the upper-triangle
    entries, gathered into both triangles.
    """
    m, d = A.shape[-2:]
    if A.ndim == 2 and M.ndim > 2 and M.size >= SOA_MIN_BATCH * d * d:
        iu, ju, gather = _upper_pairs(m)
        rows = A[iu, :, None] * A[ju, None, :]  # (pairs, d, d): A_ik A_jl
        rows = 0.5 * (rows + rows.swapaxes(-1, -2))
        flat = M.reshape(-1, d * d) @ rows.reshape(-1, d * d).T  # (N, pairs)
        return flat[:, gather].reshape(*M.shape[:-2], m, m)
    if A.ndim == 2 and M.ndim == 2:
        out = A @ M @ A.T
    else:
        out = matmul(A @ M, A.swapaxes(-1, -2)) if A.ndim == 2 else A @ M @ A.swapaxes(-1, -2)
    out += out.swapaxes(-1, -2)  # numpy buffers the overlapping operand
    out *= 0.5
    return out


def _raise_not_pd(M: np.ndarray, name: str, what: str, hint: str) -> None:
    """Find the first failing batch element with the public routine and raise naming it."""
    M = np.asarray(M)
    batch = M.shape[:-2]
    for i, m in enumerate(M.reshape((-1, *M.shape[-2:]))):
        if not np.all(np.isfinite(m)):
            problem = "contains NaN or inf"
        else:
            try:
                np.linalg.cholesky(m)
                continue
            except np.linalg.LinAlgError:
                problem = "is not positive definite"
        index = tuple(int(j) for j in np.unravel_index(i, batch)) if batch else ()
        where = f" at batch index {index}" if index else ""
        raise ValueError(f"{name}: {what} {problem}{where} (Cholesky failed){hint}")
    raise ValueError(f"{name}: {what} is not positive definite (Cholesky failed){hint}")


# --------------------------------------------------------------------------- SoA kernels


def _use_soa(M: np.ndarray) -> bool:
    d = M.shape[-1]
    return M.ndim > 2 and 0 < d <= SOA_MAX_DIM and M.size >= SOA_MIN_BATCH * d * d


def _to_soa(M: np.ndarray) -> np.ndarray:
    """(..., r, c) -> (r, c, N) contiguous, N = prod(batch)."""
    r, c = M.shape[-2:]
    return np.ascontiguousarray(np.moveaxis(M.reshape(-1, r, c), 0, -1))


def _from_soa(E: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.moveaxis(E, -1, 0)).reshape(*batch, *E.shape[:2])


def _chol_soa(E: np.ndarray) -> list[list[np.ndarray]]:
    """Unrolled Cholesky of SoA matrices ``E[i, j]`` (N,); lower factor as nested lists,
    with the reciprocal diagonal in ``L[j][j]`` (what the substitutions need)."""
    d = E.shape[0]
    L: list[list[np.ndarray]] = [[None] * d for _ in range(d)]  # type: ignore[list-item]
    for j in range(d):
        s = E[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        if not np.all(s > 0.0):  # also catches NaN
            raise _NotPD
        inv_r = 1.0 / np.sqrt(s)
        L[j][j] = inv_r
        for i in range(j + 1, d):
            t = E[i, j]
            for k in range(j):
                t = t - L[i][k] * L[j][k]
            L[i][j] = t * inv_r
    return L


def _forward_soa(L, B: np.ndarray) -> list[np.ndarray]:
    """Solve ``L Y = B`` for SoA ``B`` (d, k, N); rows of ``Y`` as a list of (k, N)."""
    d = B.shape[0]
    Y: list[np.ndarray] = []
    for i in range(d):
        t = B[i]
        for k in range(i):
            t = t - L[i][k] * Y[k]
        Y.append(t * L[i][i])
    return Y


def _backward_soa(L, Y: list[np.ndarray]) -> list[np.ndarray]:
    """Solve ``L^T X = Y``; rows of ``X`` as a list."""
    d = len(Y)
    X: list[np.ndarray] = [None] * d  # type: ignore[list-item]
    for i in range(d - 1, -1, -1):
        t = Y[i]
        for k in range(i + 1, d):
            t = t - L[k][i] * X[k]
        X[i] = t * L[i][i]
    return X


def _spd_inverse_soa(E: np.ndarray) -> np.ndarray:
    """Exactly symmetric inverse of SoA SPD matrices via ``L^{-T} L^{-1}``."""
    d, N = E.shape[0], E.shape[-1]
    L = _chol_soa(E)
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


def _logdet_soa(L) -> np.ndarray:
    """``log det`` from the SoA factor (its diagonal holds reciprocals)."""
    return -2.0 * sum(np.log(L[j][j]) for j in range(len(L)))


# --------------------------------------------------------------------------- public API


def cholesky(M: np.ndarray, name: str, what: str = "matrix", hint: str = "") -> np.ndarray:
    """Lower Cholesky factor of a batch of symmetric positive-definite matrices.

    Raises ``ValueError`` naming ``name`` and the first failing batch index if a matrix is
    not positive definite (singular, indefinite or non-finite); ``hint`` is appended to the
    message (say what the failure means for the caller).
    """
    M = np.asarray(M, np.float64)
    L = _try_chol_lapack(M)
    if L is None:
        _raise_not_pd(M, name, what, hint)
    return L


def _try_chol_lapack(M: np.ndarray) -> np.ndarray | None:
    """LAPACK Cholesky, ``None`` on failure. A failed factor raises the invalid flag; NaN
    input does not, but it always reaches the last diagonal entry, which we test."""
    with np.errstate(invalid="raise"):
        try:
            L = _chol_lapack(M)
        except FloatingPointError:
            return None
    if M.ndim == 2:
        last = L[-1, -1]
        return None if last != last else L
    return None if np.isnan(L[..., -1, -1]).any() else L


def spd_inverse(M: np.ndarray, name: str, what: str = "matrix", hint: str = "") -> np.ndarray:
    """Exactly symmetric inverse ``L^{-T} L^{-1}`` of symmetric positive-definite ``M``
    (..., d, d), ``L`` its Cholesky factor.

    The factorisation is the definiteness check: a ``ValueError`` names ``name`` otherwise.
    """
    M = np.asarray(M, np.float64)
    if _use_soa(M):
        try:
            return _from_soa(_spd_inverse_soa(_to_soa(M)), M.shape[:-2])
        except _NotPD:
            _raise_not_pd(M, name, what, hint)
    Li = _inv_lapack(cholesky(M, name, what, hint))
    # numpy evaluates X^T X (two views of one buffer) with syrk: exactly symmetric, which
    # the tests assert, so no symmetrisation pass is needed.
    return Li.swapaxes(-1, -2) @ Li


def spd_inverse_solve(
    M: np.ndarray, v: np.ndarray, name: str, what: str = "matrix", hint: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """``(M^{-1}, M^{-1} v)`` for symmetric positive-definite ``M`` (..., d, d) and ``v``
    (..., d), the inverse exactly symmetric (the moment <-> canonical conversions)."""
    M = np.asarray(M, np.float64)
    v = np.asarray(v, np.float64)
    if _use_soa(M) and v.shape[:-1] == M.shape[:-2]:
        try:
            E = _spd_inverse_soa(_to_soa(M))
        except _NotPD:
            _raise_not_pd(M, name, what, hint)
        x = (E * _to_soa(v[..., None])[:, 0][None]).sum(axis=1)  # (d, N)
        return _from_soa(E, M.shape[:-2]), np.ascontiguousarray(x.T).reshape(v.shape)
    Minv = spd_inverse(M, name, what, hint)
    if Minv.ndim == 2:
        return Minv, v @ Minv  # Minv is symmetric
    return Minv, matvec(Minv, v)


def try_spd_solve(M: np.ndarray, B: np.ndarray, *, logdet: bool = False):
    """Solve ``M X = B`` (``B`` (..., d, k)) by Cholesky; ``None`` if ``M`` is not positive
    definite somewhere in the batch. With ``logdet=True`` returns ``(X, log det M)``."""
    M = np.asarray(M, np.float64)
    batch = np.broadcast_shapes(M.shape[:-2], B.shape[:-2])
    Mb = np.broadcast_to(M, (*batch, *M.shape[-2:])) if batch else M
    if _use_soa(Mb):
        try:
            L = _chol_soa(_to_soa(Mb))
        except _NotPD:
            return None
        Bb = np.broadcast_to(B, (*batch, *B.shape[-2:]))
        X = _from_soa(np.stack(_backward_soa(L, _forward_soa(L, _to_soa(Bb)))), batch)
        return (X, _logdet_soa(L).reshape(batch)) if logdet else X
    L = _try_chol_lapack(M)
    if L is None:
        return None
    X = cho_solve_batched(L, B)
    return (X, cho_logdet(L)) if logdet else X


def spd_solve(
    M: np.ndarray,
    B: np.ndarray,
    name: str,
    what: str = "matrix",
    hint: str = "",
    *,
    logdet: bool = False,
):
    """Solve ``M X = B`` for symmetric positive-definite ``M`` (..., d, d) by Cholesky.

    ``B`` is (..., d, k); batch dims broadcast. With ``logdet=True`` returns
    ``(X, log det M)``. A ``ValueError`` names ``name`` if ``M`` is not positive definite.
    """
    out = try_spd_solve(M, B, logdet=logdet)
    if out is None:
        _raise_not_pd(np.asarray(M, np.float64), name, what, hint)
    return out


def cho_solve_batched(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) X = B`` for ``X`` given the lower Cholesky factor ``L`` (..., d, d).

    ``B`` is (..., d, k) (pass ``v[..., None]`` for vectors). Batch dimensions broadcast.
    """
    return _solve_lapack(np.swapaxes(L, -1, -2), _solve_lapack(L, B))


def solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve the general square system ``A X = B`` (LU with pivoting), ``B`` (..., d, k)."""
    return _solve_lapack(A, B)


def cho_logdet(L: np.ndarray) -> np.ndarray:
    """``log det(L L^T)`` from the lower Cholesky factor ``L`` (..., d, d) -> (...)."""
    return 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
