"""Low-overhead dense kernels for the rules' inner loops (small matrices, batch dims).

``numpy.linalg.inv``/``solve`` spend ~10 µs per call in Python-level wrapping for a 4 × 4
matrix; the underlying gufuncs take ~1.5 µs. The rules call these only where the matrix is
non-singular *by construction* (``I + P Λ`` with P, Λ positive semi-definite has every
eigenvalue ≥ 1), so the wrapper's singularity handling is not needed. Elsewhere the rules use
:mod:`fgraph.linalg`, whose errors name the offending factor.
"""

from __future__ import annotations

import numpy as np

from fgraph.soa import inverse4

__all__ = ["eye", "inv_nonsingular", "mm", "mv", "solve_nonsingular", "sym", "zero_matrix", "zeros"]

#: batches of 4 × 4 matrices at least this large are inverted by the vectorised adjugate
ADJUGATE_MIN_BATCH = 32

try:  # the gufuncs behind numpy.linalg (present in numpy 1.x and 2.x)
    from numpy.linalg import _umath_linalg as _gu

    def inv_nonsingular(a: np.ndarray) -> np.ndarray:
        """Inverse of a batch of matrices known to be well-conditioned and non-singular
        (a large batch of 4 × 4 ones by :func:`fgraph.soa.inverse4`, vectorised over it)."""
        if a.ndim > 2 and a.shape[-1] == 4 and a.size >= ADJUGATE_MIN_BATCH * 16:
            return inverse4(a)
        return _gu.inv(a, signature="d->d")

    def solve_nonsingular(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``a⁻¹ b`` for ``b`` (..., d, k), ``a`` known to be non-singular."""
        return _gu.solve(a, b, signature="dd->d")

except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    inv_nonsingular = np.linalg.inv
    solve_nonsingular = np.linalg.solve


def sym(M: np.ndarray) -> np.ndarray:
    """``(M + Mᵀ) / 2`` over the last two axes."""
    return 0.5 * (M + M.swapaxes(-1, -2))


_CONSTANTS: dict[tuple[str, int], np.ndarray] = {}


def _cached(kind: str, d: int, make) -> np.ndarray:
    out = _CONSTANTS.get((kind, d))
    if out is None:
        out = _CONSTANTS[kind, d] = make(d)
        out.flags.writeable = False
    return out


def eye(d: int) -> np.ndarray:
    """A cached, read-only identity matrix of size ``d``."""
    return _cached("eye", d, np.eye)


def zeros(d: int) -> np.ndarray:
    """A cached, read-only zero vector of size ``d`` (always the same object for a given ``d``,
    so rules can recognise it by identity and skip offset terms)."""
    return _cached("zeros", d, np.zeros)


def zero_matrix(d: int) -> np.ndarray:
    """A cached, read-only zero matrix of size ``d`` × ``d``."""
    return _cached("zero_matrix", d, lambda n: np.zeros((n, n)))


def is_zeros(x: np.ndarray) -> bool:
    """Whether ``x`` is the shared zero vector of :func:`zeros` (an identity test, no compare)."""
    return x is _CONSTANTS.get(("zeros", x.shape[-1]))


def mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched matrix product ``a @ b``. When ``b`` has no batch dimensions this is one GEMM
    over the flattened batch of ``a`` (``ndarray.dot`` and ``matmul`` loop over the batch: on
    1000 4 × 4 matrices the GEMM is ~25× faster); the same numbers either way."""
    if b.ndim != 2:
        return a @ b
    if a.ndim <= 2:
        return a.dot(b)
    return (a.reshape(-1, a.shape[-1]) @ b).reshape(*a.shape[:-1], b.shape[-1])


def mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched matrix–vector product ``A x`` for ``A`` (..., m, n) and ``x`` (..., n)."""
    if A.ndim == 2:
        return x.dot(A.T)
    return np.einsum("...ij,...j->...i", A, x)
