"""Batched linear algebra: the structure-of-arrays (large batch) and LAPACK (small batch)
paths agree with numpy's reference routines, detect non-definite matrices and name them."""

import numpy as np
import pytest

import fgraph.gaussian as G
import fgraph.linalg as LA
from tests.fgraph.strategies import random_canonical, random_moment, random_spd

BIG = (4, 25)  # 100 matrices: above SOA_MIN_BATCH, so the SoA kernels run


def test_big_batch_takes_soa_path_and_small_does_not():
    assert LA.use_soa(np.zeros((*BIG, 4, 4)))
    assert not LA.use_soa(np.zeros((3, 4, 4)))
    assert not LA.use_soa(np.zeros((*BIG, LA.SOA_MAX_DIM + 1, LA.SOA_MAX_DIM + 1)))


@pytest.mark.parametrize("d", [1, 2, 3, 4, 6, 8])
def test_spd_inverse_and_solve_match_numpy(d):
    rng = np.random.default_rng(d)
    M = random_spd(rng, d, BIG)
    B = rng.standard_normal((*BIG, d, 3))
    inv = LA.spd_inverse(M, "M")
    np.testing.assert_allclose(inv, np.linalg.inv(M), rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(inv, np.swapaxes(inv, -1, -2))
    X, logdet = LA.spd_solve(M, B, "M", logdet=True)
    np.testing.assert_allclose(X, np.linalg.solve(M, B), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(M)[1], rtol=1e-12, atol=1e-12)
    v = rng.standard_normal((*BIG, d))
    Minv, x = LA.spd_inverse_solve(M, v, "M")
    np.testing.assert_array_equal(Minv, inv)
    np.testing.assert_allclose(x, np.linalg.solve(M, v[..., None])[..., 0], rtol=1e-11,
                               atol=1e-12)
    L = np.linalg.cholesky(M)
    np.testing.assert_allclose(LA.cho_solve_batched(L, B), np.linalg.solve(M, B), rtol=1e-11,
                               atol=1e-12)


@pytest.mark.parametrize("batch", [(), (3,), (2, 5)])
def test_small_batch_inverse_is_exactly_symmetric(batch):
    rng = np.random.default_rng(len(batch))
    for d in range(1, 8):
        inv = LA.spd_inverse(random_spd(rng, d, batch), "M")
        np.testing.assert_array_equal(inv, np.swapaxes(inv, -1, -2))
        cov = G.affine(random_moment(rng, d, batch), rng.standard_normal((3, d))).cov
        np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))


def test_soa_equals_lapack_path_elementwise():
    rng = np.random.default_rng(0)
    M, v = random_spd(rng, 4, BIG), rng.standard_normal((*BIG, 4))
    big_inv, big_x = LA.spd_inverse_solve(M, v, "M")
    for idx in np.ndindex(*BIG):
        inv, x = LA.spd_inverse_solve(M[idx], v[idx], "M")
        np.testing.assert_allclose(big_inv[idx], inv, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(big_x[idx], x, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("batch", [(3,), BIG])
def test_not_positive_definite_is_named_with_batch_index(batch):
    rng = np.random.default_rng(1)
    M = random_spd(rng, 3, batch)
    M[(0,) * (len(batch) - 1) + (2,)] = np.diag([1.0, -1.0, 1.0])
    where = r"\(0, 2\)" if len(batch) == 2 else r"\(2,\)"
    with pytest.raises(ValueError, match=rf"Q_goal: covariance is not positive definite "
                                         rf"at batch index {where}"):
        LA.spd_inverse(M, "Q_goal", "covariance")
    with pytest.raises(ValueError, match=rf"Q_goal: .* at batch index {where}"):
        LA.spd_solve(M, np.zeros((*batch, 3, 1)), "Q_goal", "covariance")
    assert LA.try_spd_solve(M, np.zeros((*batch, 3, 1))) is None
    M[(0,) * (len(batch) - 1) + (2,)] = np.nan
    with pytest.raises(ValueError, match=r"Q_goal: covariance contains NaN or inf"):
        LA.spd_inverse(M, "Q_goal", "covariance")


def test_sandwich_gemm_path_matches_matmul_and_is_exactly_symmetric():
    rng = np.random.default_rng(2)
    for m, d in [(2, 4), (4, 4), (3, 2)]:
        A = rng.standard_normal((m, d))
        M = random_spd(rng, d, BIG)
        out = LA.sandwich(A, M)
        np.testing.assert_allclose(out, A @ M @ A.T, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out, np.swapaxes(out, -1, -2))
        small = LA.sandwich(A, M[0, :3])
        np.testing.assert_allclose(small, out[0, :3], rtol=1e-12, atol=1e-12)
    Ab = rng.standard_normal((*BIG, 2, 4))  # batched A: plain matmul path
    np.testing.assert_allclose(LA.sandwich(Ab, M[..., :4, :4] if M.shape[-1] == 4 else
                                           random_spd(rng, 4, BIG)).shape, (*BIG, 2, 2))


def test_matvec_and_matmul_helpers():
    rng = np.random.default_rng(3)
    A, v, X = rng.standard_normal((3, 4)), rng.standard_normal((5, 4)), \
        rng.standard_normal((5, 2, 3))
    np.testing.assert_allclose(LA.matvec(A, v), v @ A.T, rtol=1e-14)
    Ab = rng.standard_normal((5, 3, 4))
    np.testing.assert_allclose(LA.matvec(Ab, v), (Ab @ v[..., None])[..., 0], rtol=1e-13)
    np.testing.assert_allclose(LA.matmul(X, A), X @ A, rtol=1e-13)


@pytest.mark.parametrize("d", [1, 3, 4, 6])
def test_gaussian_ops_big_batch_equal_looped(d):
    """The message operations through the large-batch kernels, element by element."""
    rng = np.random.default_rng(4)
    g, c = random_moment(rng, d, BIG), random_canonical(rng, d, BIG, n_null=1)
    A, S = rng.standard_normal((d, d)), random_spd(rng, d)
    keep = [0, d - 1] if d > 1 else [0]
    ops = [
        (lambda: G.to_canonical(g), lambda i: G.to_canonical(G.MomentGaussian(g.mean[i],
                                                                              g.cov[i]))),
        (lambda: G.to_moment(G.to_canonical(g)),
         lambda i: G.to_moment(G.to_canonical(G.MomentGaussian(g.mean[i], g.cov[i])))),
        (lambda: G.affine(g, A, None, S),
         lambda i: G.affine(G.MomentGaussian(g.mean[i], g.cov[i]), A, None, S)),
        (lambda: G.affine_backward(c, A, np.ones(d), S),
         lambda i: G.affine_backward(G.CanonicalGaussian(c.eta[i], c.prec[i]), A,
                                     np.ones(d), S)),
        (lambda: G.marginal(G.to_canonical(g), keep),
         lambda i: G.marginal(G.to_canonical(G.MomentGaussian(g.mean[i], g.cov[i])), keep)),
    ]
    for batched, single in ops:
        out = batched()
        for idx in np.ndindex(*BIG):
            ref = single(idx)
            for f in ("eta", "prec") if isinstance(ref, G.CanonicalGaussian) else ("mean", "cov"):
                np.testing.assert_allclose(getattr(out, f)[idx], getattr(ref, f), rtol=1e-12,
                                           atol=1e-12)
    lp = G.logpdf(g, np.zeros(d))
    for idx in np.ndindex(*BIG):
        np.testing.assert_allclose(lp[idx], G.logpdf(G.MomentGaussian(g.mean[idx], g.cov[idx]),
                                                     np.zeros(d)), rtol=1e-12)


@pytest.mark.parametrize("scale", [0.0, 1e-6, 1.0, 1e8])
@pytest.mark.parametrize("noise", [1e-6, 1.0, 1e4])
def test_whitened_gain_matches_lu_form_for_extreme_scales(scale, noise):
    """(I + L S)^{-1} [L | eta] by the symmetric SoA system = by LU, relative to |result|,
    from a zero message to a near point mass, and for tiny to large noise."""
    rng = np.random.default_rng(5)
    L = scale * LA.symmetrize(random_spd(rng, 4, BIG))
    L[..., :, 3] = L[..., 3, :] = 0.0  # an exactly improper direction
    eta = scale * rng.standard_normal((*BIG, 4))
    eta[..., 3] = 0.0
    S = noise * random_spd(rng, 4)
    W, eta_z = LA.whitened_gain(L, eta, S)
    M = np.eye(4) + L @ S
    W_ref = np.linalg.solve(M, L)
    z_ref = np.linalg.solve(M, eta[..., None])[..., 0]
    for got, ref in ((W, W_ref), (eta_z, z_ref)):
        size = np.abs(ref).max(axis=tuple(range(ref.ndim))[len(BIG):], keepdims=True)
        np.testing.assert_allclose(got / np.maximum(size, 1e-300), ref / np.maximum(size, 1e-300),
                                   atol=1e-9)
    if scale == 0.0:
        np.testing.assert_array_equal(W, 0.0)
        np.testing.assert_array_equal(eta_z, 0.0)
    diag = LA.whitened_gain(L, eta, np.diag([1.0, 2.0, 3.0, 4.0]) * noise)[0]
    np.testing.assert_array_equal(diag[..., 3, :], 0.0)  # diagonal noise keeps zeros exact
    assert LA.whitened_gain(L, eta, np.diag([1.0, 0.0, 1.0, 1.0])) is None  # singular noise


def test_cho_inverse_and_cholesky_named_errors():
    rng = np.random.default_rng(6)
    M = random_spd(rng, 3, (4,))
    inv = LA.cho_inverse(np.linalg.cholesky(M))
    np.testing.assert_allclose(inv, np.linalg.inv(M), rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(inv, np.swapaxes(inv, -1, -2))
    with pytest.raises(ValueError, match=r"R: noise is not positive definite at batch index"):
        LA.cholesky(np.stack([np.eye(2), -np.eye(2)]), "R", "noise")


def test_soa_kernels_on_ill_conditioned_matrices():
    """Condition numbers up to 1e10 (the paper's sigma^2 = 1e8 next to O(1) entries): the SoA
    inverse and solve agree with LAPACK to cond * eps, relative to the result's size."""
    rng = np.random.default_rng(7)
    M = random_spd(rng, 4, BIG, min_eig=1e-5, max_eig=1e5)
    cond = np.linalg.cond(M)
    inv = LA.spd_inverse(M, "M")
    ref = np.stack([LA.spd_inverse(m, "M") for m in M.reshape(-1, 4, 4)]).reshape(inv.shape)
    err = np.abs(inv - ref).max(axis=(-2, -1)) / np.abs(ref).max(axis=(-2, -1))
    assert np.all(err <= 50 * cond * np.finfo(float).eps), (err / cond).max()
    B = rng.standard_normal((*BIG, 4, 2))
    X = LA.spd_solve(M, B, "M")
    Xref = np.linalg.solve(M, B)
    err = np.abs(X - Xref).max(axis=(-2, -1)) / np.abs(Xref).max(axis=(-2, -1))
    assert np.all(err <= 50 * cond * np.finfo(float).eps)


def test_shared_matrix_solve_folds_batch_into_columns():
    rng = np.random.default_rng(8)
    M = random_spd(rng, 3)
    B = rng.standard_normal((4, 2, 3, 2))
    X, logdet = LA.spd_solve(M, B, "M", logdet=True)
    np.testing.assert_allclose(X, np.linalg.solve(M, B), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(M)[1], rtol=1e-13)
    g = G.MomentGaussian(np.zeros(3), M)  # one Gaussian evaluated at a grid of points
    x = rng.standard_normal((5, 7, 3))
    lp = G.logpdf(g, x)
    assert lp.shape == (5, 7)
    np.testing.assert_allclose(lp[2, 3], G.logpdf(g, x[2, 3]), rtol=1e-13)
