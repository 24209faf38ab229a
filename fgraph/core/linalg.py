"""Small-matrix algebra in the compiled programs' layout, written once, generic in the dimension.

Inside a compiled program every vector is an array ``(d, B)`` and every matrix an array
``(m, n, B)``: the static dimensions come first and the batch is ONE last (innermost,
contiguous) axis, of size B or 1 (an array shared by the whole batch, never copied per
element). Products are broadcast multiplies and sums over a static axis, and the
factorisations (Cholesky, triangular solves, Gauss–Jordan) are unrolled over the static
dimension one column or row at a time, so every operation acts on whole contiguous batch
vectors: XLA fuses them into a few loops over memory and no batched small-matrix library
call (which is slow for tiny matrices) is made. Because every array has exactly one batch
axis, arrays also add and multiply with numpy broadcasting (size 1 against size B).

Nothing here depends on a concrete dimension or batch size. A matrix that is not positive
definite makes :func:`cholesky` produce NaN (the square root of a non-positive pivot); the
backend turns a non-finite message into an error that names the factor and batch element.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "cholesky",
    "eye",
    "forward_solve",
    "logdet_cholesky",
    "matmul",
    "matvec",
    "outer",
    "sandwich",
    "solve",
    "solve_pair",
    "spd_inverse",
    "spd_solve",
    "sym",
    "transpose",
    "zeros",
]


def eye(d: int) -> jnp.ndarray:
    """The identity ``(d, d, 1)`` (shared by the batch)."""
    return jnp.eye(d)[:, :, None]


def zeros(shape: tuple[int, ...]) -> jnp.ndarray:
    """Zeros of static ``shape``, shared by the batch (a trailing batch axis of size 1)."""
    return jnp.zeros((*shape, 1))


def transpose(M: jnp.ndarray) -> jnp.ndarray:
    """``Mᵀ``: the two static axes swapped."""
    return jnp.swapaxes(M, 0, 1)


def sym(M: jnp.ndarray) -> jnp.ndarray:
    """``(M + Mᵀ) / 2``."""
    return 0.5 * (M + transpose(M))


def matmul(A: jnp.ndarray, B: jnp.ndarray) -> jnp.ndarray:
    """``A B`` for ``A (m, k, B)`` and ``B (k, n, B)``: the sum over k of the outer products
    of A's columns and B's rows (unrolled over k, so no (m, k, n, B) intermediate is formed)."""
    out = A[:, 0][:, None] * B[0][None]
    for k in range(1, A.shape[1]):
        out = out + A[:, k][:, None] * B[k][None]
    return out


def matvec(A: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """``A x`` for ``A (m, k, B)`` and ``x (k, B)`` (unrolled over k)."""
    out = A[:, 0] * x[0][None]
    for k in range(1, A.shape[1]):
        out = out + A[:, k] * x[k][None]
    return out


def sandwich(A: jnp.ndarray, P: jnp.ndarray) -> jnp.ndarray:
    """``A P Aᵀ``, symmetrised (a covariance pushed through a linear map)."""
    return sym(matmul(matmul(A, P), transpose(A)))


def outer(x: jnp.ndarray, y: jnp.ndarray) -> jnp.ndarray:
    """``x yᵀ`` for vectors ``(m, B)`` and ``(n, B)``."""
    return x[:, None] * y[None]


def cholesky(M: jnp.ndarray) -> jnp.ndarray:
    """The lower Cholesky factor ``L (d, d, B)`` of a symmetric positive-definite ``M``,
    column by column; a non-positive pivot gives NaN."""
    d = M.shape[0]
    cols = []
    rows = jnp.arange(d)[:, None]
    for j in range(d):
        v = M[:, j]
        for c in cols:
            v = v - c * c[j]
        v = jnp.where(rows >= j, v / jnp.sqrt(v[j]), 0.0)
        cols.append(v)
    return jnp.stack(cols, axis=1)


def logdet_cholesky(L: jnp.ndarray) -> jnp.ndarray:
    """``log det M`` from the Cholesky factor of ``M``: ``(B,)``."""
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=0, axis2=1)), axis=-1)


def forward_solve(L: jnp.ndarray, B: jnp.ndarray) -> jnp.ndarray:
    """``L⁻¹ B`` for a lower-triangular ``L (d, d, B)`` and ``B`` a vector ``(d, B)`` or a
    matrix ``(d, n, B)`` (whitening: ``Aᵀ M⁻¹ A = Gᵀ G`` with ``G = L⁻¹ A``)."""
    d = L.shape[0]
    r = B
    out = []
    for k in range(d):
        z = r[k] / L[k, k] if B.ndim == 2 else r[k] / L[k, k][None]
        out.append(z)
        col = L[:, k] if B.ndim == 2 else L[:, k][:, None]
        r = r - col * z[None]
    return jnp.stack(out)


def _backward_solve(L: jnp.ndarray, Z: jnp.ndarray) -> jnp.ndarray:
    """``L⁻ᵀ Z`` for a lower-triangular ``L``."""
    d = L.shape[0]
    r = Z
    out = [None] * d
    for k in range(d - 1, -1, -1):
        z = r[k] / L[k, k] if Z.ndim == 2 else r[k] / L[k, k][None]
        out[k] = z
        row = L[k, :] if Z.ndim == 2 else L[k, :][:, None]
        r = r - row * z[None]
    return jnp.stack(out)


def spd_solve(M: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """``M⁻¹ b`` for SPD ``M (d, d, B)`` and ``b`` a vector ``(d, B)`` or matrix ``(d, n, B)``."""
    L = cholesky(M)
    return _backward_solve(L, forward_solve(L, b))


def spd_inverse(M: jnp.ndarray) -> jnp.ndarray:
    """``M⁻¹`` for SPD ``M`` (Cholesky; exactly symmetric): ``L⁻ᵀ L⁻¹``."""
    L = cholesky(M)
    Li = forward_solve(L, eye(M.shape[0]))
    return matmul(transpose(Li), Li)


def solve(M: jnp.ndarray, B: jnp.ndarray) -> jnp.ndarray:
    """``M⁻¹ B`` for a general ``M (d, d, B)`` whose leading minors are nonsingular (e.g.
    ``I + P Λ`` with P, Λ ⪰ 0, eigenvalues ≥ 1) and a matrix ``B (d, n, B)``, by Gauss–Jordan
    elimination without pivoting, one pivot row at a time."""
    d = M.shape[0]
    A, X = M, B
    rows = jnp.arange(d)[:, None, None]
    for j in range(d):
        inv = 1.0 / A[j, j]
        ra, rx = A[j] * inv[None], X[j] * inv[None]
        fa = A[:, j][:, None]
        A = jnp.where(rows == j, ra[None], A - fa * ra[None])
        X = jnp.where(rows == j, rx[None], X - fa * rx[None])
    return X


def solve_pair(M: jnp.ndarray, B: jnp.ndarray, v: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(M⁻¹ B, M⁻¹ v)`` for a matrix ``B (d, n, B)`` and a vector ``v (d, B)``, as one
    elimination when B and v have the same batch axis (a matrix shared by the batch is not
    widened to the vector's batch: then two eliminations)."""
    if B.shape[-1] == v.shape[-1]:
        X = solve(M, jnp.concatenate([B, v[:, None]], axis=1))
        return X[:, :-1], X[:, -1]
    return solve(M, B), solve(M, v[:, None])[:, 0]

