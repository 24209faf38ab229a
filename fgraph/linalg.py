"""Batched dense linear algebra for small matrices (leading batch dimensions everywhere).

The Gaussian messages of :mod:`fgraph.gaussian` are built on these helpers. Symmetric
positive-definite systems are factorised by Cholesky (which is also the definiteness
check); nothing forms an explicit inverse of a matrix it could solve with instead, and
results that are symmetric in exact arithmetic are returned exactly symmetric.

Three code paths, chosen by size and checked against each other in the tests:

* a single matrix goes to LAPACK's ``dpotrf``/``dpotri``/``dpotrs`` (scipy's wrappers,
  failure reported in ``info``);
* small batches call numpy's LAPACK gufuncs directly (``numpy.linalg._umath_linalg``,
  the kernels behind ``np.linalg.cholesky``/``solve``), skipping the public wrappers'
  per-call overhead, which dominates at d <= 4;
* large batches of small matrices (d <= ``SOA_MAX_DIM``) run the structure-of-arrays
  kernels of :mod:`fgraph.soa`; congruences ``A M A^T`` with a shared ``A`` are one GEMM.
"""

from __future__ import annotations

from functools import cache

import numpy as np

# Single matrices go to LAPACK directly: failure is reported in ``info``, not via FP flags.
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotri as _potri
from scipy.linalg.lapack import dpotrs as _potrs

from fgraph.soa import (
    SOA_MAX_DIM,
    SOA_MIN_BATCH,
    NotPositiveDefinite,
    backward_soa,
    chol_soa,
    forward_soa,
    from_soa,
    logdet_soa,
    spd_inverse_soa,
    to_soa,
    use_soa,
)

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
    "append_column",
    "cho_inverse",
    "cho_logdet",
    "cho_solve_batched",
    "cholesky",
    "matmul",
    "matvec",
    "sandwich",
    "solve",
    "solve_augmented",
    "spd_inverse",
    "spd_inverse_solve",
    "spd_solve",
    "symmetrize",
    "try_spd_solve",
    "whitened_gain",
]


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
        return v.dot(A.T) if v.ndim <= 2 else v @ A.T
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
    if A.ndim == 2 and M.ndim == 2:  # ndarray.dot: a third of matmul's call overhead
        out = A.dot(M).dot(A.T)
        sym = out.T.copy()  # `out += out.T` would buffer the overlapping operand (slower)
        sym += out
        sym *= 0.5
        return sym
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
    """LAPACK Cholesky (lower, zero upper triangle), ``None`` on failure.

    A single matrix goes straight to ``dpotrf`` (failure is its ``info``); a batch to the
    gufunc, where failure raises the invalid flag. NaN input fails neither way, but it
    always reaches the last diagonal entry of the factor, which we test.
    """
    if M.ndim == 2:
        L, info = _potrf(M, lower=1)
        last = L[-1, -1]
        return None if info or last != last else L
    with np.errstate(invalid="raise"):
        try:
            L = _chol_lapack(M)
        except FloatingPointError:
            return None
    return None if np.isnan(L[..., -1, -1]).any() else L


def spd_inverse(M: np.ndarray, name: str, what: str = "matrix", hint: str = "") -> np.ndarray:
    """Exactly symmetric inverse ``L^{-T} L^{-1}`` of symmetric positive-definite ``M``
    (..., d, d), ``L`` its Cholesky factor.

    The factorisation is the definiteness check: a ``ValueError`` names ``name`` otherwise.
    """
    M = np.asarray(M, np.float64)
    if use_soa(M):
        try:
            return from_soa(spd_inverse_soa(to_soa(M)), M.shape[:-2])
        except NotPositiveDefinite:
            _raise_not_pd(M, name, what, hint)
    L = cholesky(M, name, what, hint)
    if M.ndim == 2:  # dpotri fills the lower triangle of the inverse (upper stays zero)
        low, _ = _potri(L, lower=1)
        return low + (low * _strict_lower(M.shape[-1])).T
    return cho_inverse(L)


def spd_inverse_solve(
    M: np.ndarray, v: np.ndarray, name: str, what: str = "matrix", hint: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """``(M^{-1}, M^{-1} v)`` for symmetric positive-definite ``M`` (..., d, d) and ``v``
    (..., d), the inverse exactly symmetric (the moment <-> canonical conversions)."""
    M = np.asarray(M, np.float64)
    v = np.asarray(v, np.float64)
    if use_soa(M) and v.shape[:-1] == M.shape[:-2]:
        try:
            E = spd_inverse_soa(to_soa(M))
        except NotPositiveDefinite:
            _raise_not_pd(M, name, what, hint)
        x = (E * to_soa(v[..., None])[:, 0][None]).sum(axis=1)  # (d, N)
        return from_soa(E, M.shape[:-2]), np.ascontiguousarray(x.T).reshape(v.shape)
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
    if use_soa(Mb):
        try:
            L = chol_soa(to_soa(Mb))
        except NotPositiveDefinite:
            return None
        Bb = np.broadcast_to(B, (*batch, *B.shape[-2:]))
        X = from_soa(np.stack(backward_soa(L, forward_soa(L, to_soa(Bb)))), batch)
        return (X, logdet_soa(L).reshape(batch)) if logdet else X
    L = _try_chol_lapack(M)
    if L is None:
        return None
    if M.ndim == 2:  # one factor for every right-hand side: fold the batch into columns
        d = M.shape[-1]
        cols = np.moveaxis(B, -2, 0).reshape(d, -1)
        X, _ = _potrs(L, cols, lower=1)
        X = np.moveaxis(X.reshape(d, *B.shape[:-2], B.shape[-1]), 0, -2)
    else:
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


@cache
def _strict_lower(d: int) -> np.ndarray:
    return np.tril(np.ones((d, d)), -1)


def cho_inverse(L: np.ndarray) -> np.ndarray:
    """``(L L^T)^{-1}`` from the lower Cholesky factor ``L`` (..., d, d), exactly symmetric
    (numpy evaluates ``X^T X`` of one buffer with syrk, which the tests assert)."""
    Li = _inv_lapack(L)
    return Li.swapaxes(-1, -2) @ Li


def solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve the general square system ``A X = B`` (LU with pivoting), ``B`` (..., d, k)."""
    return _solve_lapack(A, B)


def whitened_gain(
    L: np.ndarray, eta: np.ndarray, noise_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``((I + L Σ)^{-1} L, (I + L Σ)^{-1} eta)`` for a large batch of PSD ``L`` (..., m, m)
    and one positive-definite ``Σ`` (m, m); ``None`` if ``Σ`` is not positive definite.

    With ``Σ = S S^T`` and ``G = S^T L S``, ``(I + L Σ)^{-1} = S^{-T} (I + G)^{-1} S^T``, so
    both results come from one symmetric positive-definite system ``(I + G) X = [G | S^T
    eta]`` (``I + G >= I``, factorised by the SoA Cholesky): ``W = S^{-T} X_G S^{-1}``,
    ``eta_z = S^{-T} X_eta``. Unlike the Woodbury form ``L - L S (I+G)^{-1} S^T L`` nothing
    cancels, for ``L`` large or zero.
    """
    S = _try_chol_lapack(noise_cov)
    if S is None:
        return None
    m = S.shape[-1]
    G = sandwich(S.T, L)
    K = G + np.eye(m)
    X = try_spd_solve(K, append_column(G, matvec(S.T, eta)))
    if X is None:  # only NaN input can get here: I + G >= I
        return None
    Sinv_T = _inv_lapack(S).T
    return sandwich(Sinv_T, X[..., :m]), matvec(Sinv_T, X[..., m])


def solve_augmented(solver, M: np.ndarray, Mat: np.ndarray, v: np.ndarray):
    """``(M^{-1} Mat, M^{-1} v)`` with one call of ``solver(M, B)`` (``None`` passes through).

    ``Mat`` is (..., n, k), ``v`` (..., n). When ``M`` and ``Mat`` are unbatched but ``v``
    is not (a covariance shared across a batch of means), the batch of ``v`` is folded into
    right-hand-side columns: one factorisation, and ``M^{-1} Mat`` stays unbatched.
    """
    if M.ndim == 2 and Mat.ndim == 2 and v.ndim > 1:
        n, k = Mat.shape
        X = solver(M, np.concatenate([Mat, v.reshape(-1, n).T], axis=1))
        if X is None:
            return None
        return X[:, :k], np.ascontiguousarray(X[:, k:].T).reshape(v.shape)
    X = solver(M, append_column(Mat, v))
    if X is None:
        return None
    return X[..., :-1], X[..., -1]


def append_column(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``[M | v]`` for ``M`` (..., n, k) and ``v`` (..., n), broadcasting batch dims only."""
    if M.shape[:-2] == v.shape[:-1]:
        return np.concatenate((M, v[..., None]), axis=-1)
    batch = np.broadcast_shapes(M.shape[:-2], v.shape[:-1])
    return np.concatenate(
        (np.broadcast_to(M, (*batch, *M.shape[-2:])),
         np.broadcast_to(v[..., None], (*batch, v.shape[-1], 1))),
        axis=-1,
    )


def cho_logdet(L: np.ndarray) -> np.ndarray:
    """``log det(L L^T)`` from the lower Cholesky factor ``L`` (..., d, d) -> (...)."""
    return 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
