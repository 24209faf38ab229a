"""Batched dense linear algebra for small matrices (leading batch dimensions everywhere).

The Gaussian messages of :mod:`fgraph.gaussian` are built on these helpers. They use
Cholesky factorisations rather than explicit inverses of the matrix itself, and return
symmetric results where the exact answer is symmetric.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cho_inverse",
    "cho_logdet",
    "cho_solve_batched",
    "cholesky",
    "symmetrize",
]


def symmetrize(M: np.ndarray) -> np.ndarray:
    """Return ``(M + M^T) / 2`` over the last two axes."""
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def cholesky(M: np.ndarray, name: str, what: str = "matrix", hint: str = "") -> np.ndarray:
    """Lower Cholesky factor of a batch of symmetric positive-definite matrices.

    Raises ``ValueError`` naming ``name`` and the first failing batch index if a matrix is
    not positive definite (singular, indefinite or non-finite); ``hint`` is appended to the
    message (say what the failure means for the caller).
    """
    try:
        return np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        pass
    M = np.asarray(M)
    batch = M.shape[:-2]
    flat = M.reshape((-1, *M.shape[-2:]))
    for i, m in enumerate(flat):
        try:
            np.linalg.cholesky(m)
        except np.linalg.LinAlgError:
            index = tuple(int(j) for j in np.unravel_index(i, batch)) if batch else ()
            where = f" at batch index {index}" if index else ""
            raise ValueError(
                f"{name}: {what} is not positive definite{where} (Cholesky failed){hint}"
            ) from None
    raise ValueError(f"{name}: {what} is not positive definite (Cholesky failed){hint}")


def _tri_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of lower-triangular ``L`` (..., d, d)."""
    return np.linalg.inv(L)


def cho_solve_batched(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) X = B`` for ``X`` given the lower Cholesky factor ``L``.

    ``L`` is (..., d, d); ``B`` is (..., d, k) or (..., d) (a vector right-hand side).
    Batch dimensions broadcast.
    """
    vector = B.ndim == L.ndim - 1
    rhs = B[..., None] if vector else B
    Linv = _tri_inverse(L)
    X = np.swapaxes(Linv, -1, -2) @ (Linv @ rhs)
    return X[..., 0] if vector else X


def cho_inverse(L: np.ndarray) -> np.ndarray:
    """``(L L^T)^{-1}`` from the lower Cholesky factor ``L``, symmetrised."""
    Linv = _tri_inverse(L)
    return symmetrize(np.swapaxes(Linv, -1, -2) @ Linv)


def cho_logdet(L: np.ndarray) -> np.ndarray:
    """``log det(L L^T)`` from the lower Cholesky factor ``L`` (..., d, d) -> (...)."""
    return 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
