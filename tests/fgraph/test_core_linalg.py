"""fgraph.core.linalg against numpy's dense algebra (the oracle), in the compiled layout
(static dimensions first, one batch axis last of size B or 1), eagerly and under jax.jit."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from fgraph.core import linalg as la

B = 5


def _layout(a: np.ndarray) -> np.ndarray:
    """Batch-first ``(B, *core)`` to the compiled ``(*core, B)``."""
    return np.moveaxis(a, 0, -1)


def _public(a) -> np.ndarray:
    return np.moveaxis(np.asarray(a), -1, 0)


def _spd(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    X = rng.standard_normal((n, d, d))
    return X @ np.swapaxes(X, -1, -2) + 0.5 * np.eye(d)


@pytest.fixture(params=[False, True], ids=["eager", "jit"])
def run(request):
    return (lambda f, *a: jax.jit(f)(*a)) if request.param else (lambda f, *a: f(*a))


@pytest.mark.parametrize("d", [1, 3, 6])
def test_products_match_numpy(run, d):
    rng = np.random.default_rng(d)
    A = rng.standard_normal((B, d + 1, d))
    Bm = rng.standard_normal((B, d, d - 1 if d > 1 else 1))
    x = rng.standard_normal((B, d))
    P = _spd(rng, B, d)
    got = run(la.matmul, _layout(A), _layout(Bm))
    np.testing.assert_allclose(_public(got), A @ Bm, rtol=1e-13, atol=1e-13)
    got = run(la.matvec, _layout(A), _layout(x))
    np.testing.assert_allclose(_public(got), np.einsum("bij,bj->bi", A, x), atol=1e-13)
    got = _public(run(la.sandwich, _layout(A), _layout(P)))
    np.testing.assert_allclose(got, A @ P @ np.swapaxes(A, -1, -2), rtol=1e-12, atol=1e-12)
    # symmetric to rounding (under jit, XLA may contract the symmetrisation's multiply-adds)
    np.testing.assert_allclose(got, np.swapaxes(got, -1, -2), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("d", [1, 2, 4, 6])
def test_factorisations_match_numpy(run, d):
    rng = np.random.default_rng(10 + d)
    M = _spd(rng, B, d)
    b = rng.standard_normal((B, d))
    Bm = rng.standard_normal((B, d, 3))
    L = _public(run(la.cholesky, _layout(M)))
    np.testing.assert_allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.triu(L, 1), 0.0)
    Lc = _layout(np.linalg.cholesky(M))
    np.testing.assert_allclose(_public(run(la.forward_solve, Lc, _layout(b))),
                               np.linalg.solve(np.linalg.cholesky(M), b[..., None])[..., 0],
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_public(run(la.forward_solve, Lc, _layout(Bm))),
                               np.linalg.solve(np.linalg.cholesky(M), Bm), rtol=1e-10,
                               atol=1e-10)
    np.testing.assert_allclose(_public(run(la.spd_solve, _layout(M), _layout(b))),
                               np.linalg.solve(M, b[..., None])[..., 0], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_public(run(la.spd_solve, _layout(M), _layout(Bm))),
                               np.linalg.solve(M, Bm), rtol=1e-10, atol=1e-10)
    inv = _public(run(la.spd_inverse, _layout(M)))
    np.testing.assert_allclose(inv, np.linalg.inv(M), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(inv, np.swapaxes(inv, -1, -2), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(run(la.logdet_cholesky, Lc)),
                               np.linalg.slogdet(M)[1], rtol=1e-12)


@pytest.mark.parametrize("d", [1, 3, 5])
def test_elimination_matches_numpy(run, d):
    """Gauss–Jordan on I + P Λ (P, Λ ⪰ 0: nonsingular leading minors), also with a matrix
    shared by the batch (batch axis 1) and a batched right-hand side."""
    rng = np.random.default_rng(20 + d)
    P, Lam = _spd(rng, B, d), _spd(rng, B, d)
    M = np.eye(d) + P @ Lam
    Bm = rng.standard_normal((B, d, 2))
    v = rng.standard_normal((B, d))
    np.testing.assert_allclose(_public(run(la.solve, _layout(M), _layout(Bm))),
                               np.linalg.solve(M, Bm), rtol=1e-10, atol=1e-10)
    X, y = run(la.solve_pair, _layout(M), _layout(Bm), _layout(v))
    np.testing.assert_allclose(_public(X), np.linalg.solve(M, Bm), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_public(y), np.linalg.solve(M, v[..., None])[..., 0],
                               rtol=1e-10, atol=1e-10)
    shared = M[0][..., None]  # (d, d, 1)
    X, y = run(la.solve_pair, shared, Bm[0][..., None], _layout(v))
    assert X.shape == (d, 2, 1)  # the shared part is not widened to the batch
    np.testing.assert_allclose(np.asarray(X)[..., 0], np.linalg.solve(M[0], Bm[0]),
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_public(y), np.linalg.solve(M[0], v.T).T, rtol=1e-10,
                               atol=1e-10)


def test_shared_and_batched_operands_broadcast(run):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((3, 3))
    P = _spd(rng, B, 3)
    got = run(la.sandwich, A[..., None], _layout(P))
    np.testing.assert_allclose(_public(got), A @ P @ A.T, rtol=1e-12, atol=1e-12)
    got = run(la.matmul, A[..., None], A[..., None])
    assert got.shape == (3, 3, 1)
    np.testing.assert_allclose(np.asarray(got)[..., 0], A @ A, rtol=1e-13)


def test_not_positive_definite_gives_nan(run):
    M = np.stack([np.eye(3), np.diag([1.0, -1.0, 1.0])])
    L = np.asarray(run(la.cholesky, _layout(M)))
    assert np.isfinite(L[..., 0]).all()
    assert np.isnan(L[..., 1]).any()
    assert np.isnan(np.asarray(run(la.spd_inverse, _layout(M)))[..., 1]).any()
