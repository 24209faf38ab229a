"""Gaussian mixtures: collapse against analytic moments and Monte Carlo, logpdf, batching."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

import fgraph.gaussian as G
from fgraph.mixture import GaussianMixture, collapse, logpdf, mixture
from tests.fgraph.strategies import random_spd, rngs

PROPS = settings(max_examples=30, deadline=None)


def random_mixture(rng, M, d, batch_shape=()):
    return GaussianMixture(
        2.0 * rng.standard_normal((*batch_shape, M)),
        2.0 * rng.standard_normal((*batch_shape, M, d)),
        random_spd(rng, d, (*batch_shape, M)),
    )


@PROPS
@given(rngs, st.integers(1, 5), st.integers(1, 4))
def test_collapse_matches_analytic_moments(rng, M, d):
    """E[x] = sum w m_m; Cov[x] = E[x x^T] - E[x] E[x]^T with E[x x^T] = sum w (P_m + m m^T)."""
    mix = random_mixture(rng, M, d)
    w = np.exp(mix.log_w) / np.exp(mix.log_w).sum()
    mean = sum(w[i] * mix.mean[i] for i in range(M))
    second = sum(w[i] * (mix.cov[i] + np.outer(mix.mean[i], mix.mean[i])) for i in range(M))
    out = collapse(mix)
    np.testing.assert_allclose(out.mean, mean, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out.cov, second - np.outer(mean, mean), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(mix.weights(), w, rtol=1e-12)


def test_collapse_against_monte_carlo():
    rng = np.random.default_rng(0)
    mix = random_mixture(rng, 3, 2)
    n = 400_000
    comp = rng.choice(3, size=n, p=mix.weights())
    x = np.empty((n, 2))
    for m in range(3):
        sel = comp == m
        x[sel] = rng.multivariate_normal(mix.mean[m], mix.cov[m], sel.sum())
    out = collapse(mix)
    var = np.diag(out.cov)
    assert np.all(np.abs(x.mean(0) - out.mean) < 5 * np.sqrt(var / n))
    # SE of a sample covariance entry from the sample fourth moments
    D = x - x.mean(0)
    prod = D[:, :, None] * D[:, None, :]
    se_cov = prod.std(0) / np.sqrt(n)
    assert np.all(np.abs(np.cov(x.T) - out.cov) < 5 * se_cov)


def test_paper_shared_mean_collapse():
    """sec. subsubsec:backwd_msg: components N(mu_bar, Lambda_k) with weights w_k collapse to
    N(mu_bar, sum_k w_k Lambda_k)."""
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(8))
    Lams = random_spd(rng, 2, (8,))
    mu = np.array([3.0, -1.0])
    out = collapse(GaussianMixture(np.log(w), np.broadcast_to(mu, (8, 2)), Lams))
    np.testing.assert_allclose(out.mean, mu, rtol=1e-12)
    np.testing.assert_allclose(out.cov, np.einsum("k,kij->ij", w, Lams), rtol=1e-12)


def test_weights_stable_for_huge_log_weights():
    mix = GaussianMixture(np.array([1000.0, 999.0, -1000.0]), np.zeros((3, 1)),
                          np.ones((3, 1, 1)))
    w = mix.weights()
    np.testing.assert_allclose(w, [1 / (1 + np.e**-1), np.e**-1 / (1 + np.e**-1), 0.0],
                               atol=1e-300)
    assert np.all(np.isfinite(collapse(mix).cov))


def test_logpdf_against_direct_sum_and_quadrature():
    rng = np.random.default_rng(2)
    mix = random_mixture(rng, 3, 2)
    x = rng.standard_normal((5, 2))
    w = mix.weights()
    ref = np.log(sum(w[m] * stats.multivariate_normal(mix.mean[m], mix.cov[m]).pdf(x)
                     for m in range(3)))
    np.testing.assert_allclose(logpdf(mix, x), ref, rtol=1e-10)
    one = GaussianMixture(np.log([0.2, 0.8]), np.array([[0.0], [2.0]]),
                          np.array([[[0.5]], [[1.5]]]))
    total, _ = integrate.quad(lambda t: np.exp(logpdf(one, [t])), -np.inf, np.inf)
    np.testing.assert_allclose(total, 1.0, rtol=1e-10)


def test_batched_equals_looped_and_shared_cov_broadcasts():
    rng = np.random.default_rng(3)
    mix = random_mixture(rng, 4, 3, (2, 5))
    out = collapse(mix)
    x = rng.standard_normal((2, 5, 3))
    lp = logpdf(mix, x)
    for idx in np.ndindex(2, 5):
        single = GaussianMixture(mix.log_w[idx], mix.mean[idx], mix.cov[idx])
        ref = collapse(single)
        np.testing.assert_allclose(out.mean[idx], ref.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.cov[idx], ref.cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(lp[idx], logpdf(single, x[idx]), rtol=1e-12)
    shared = GaussianMixture(mix.log_w, mix.mean, random_spd(rng, 3, (4,)))
    assert shared.batch_shape == (2, 5)
    assert collapse(shared).cov.shape == (2, 5, 3, 3)


def test_collapse_returns_moment_gaussian_usable_downstream():
    mix = random_mixture(np.random.default_rng(4), 3, 2)
    c = G.to_canonical(collapse(mix))
    assert isinstance(c, G.CanonicalGaussian)


def test_bad_input_names_the_mixture():
    ok = dict(log_w=np.zeros(2), mean=np.zeros((2, 3)), cov=np.broadcast_to(np.eye(3), (2, 3, 3)))
    mixture(**ok, name="mu_5")
    with pytest.raises(ValueError, match=r"mu_5 \(mean\): expected shape .*M=2"):
        mixture(ok["log_w"], np.zeros((3, 3)), ok["cov"], name="mu_5")
    with pytest.raises(ValueError, match=r"mu_5 \(cov\): expected shape .*d=3"):
        mixture(ok["log_w"], ok["mean"], np.zeros((2, 2, 2)), name="mu_5")
    bad_cov = np.array(ok["cov"])
    bad_cov[1, 0, 0] = -1.0
    with pytest.raises(ValueError, match=r"mu_5 \(cov\): covariance is not positive semi"):
        mixture(ok["log_w"], ok["mean"], bad_cov, name="mu_5")
    with pytest.raises(ValueError, match=r"mu_5 \(log_w\): contains NaN"):
        mixture([0.0, np.nan], ok["mean"], ok["cov"], name="mu_5")
    with pytest.raises(ValueError, match=r"mu_5 \(log_w\): every component has zero weight"):
        mixture([-np.inf, -np.inf], ok["mean"], ok["cov"], name="mu_5")
    with pytest.raises(ValueError, match=r"logpdf of mu_5: x has shape"):
        logpdf(mixture(**ok), np.zeros(2), name="mu_5")
