"""Variational message passing on fgraph.core: Gamma and Wishart posteriors against closed
forms, the mean-field fixed point against Bishop's PRML §10.1.3 equations, the free energy
non-increasing per sweep and equal to a Monte Carlo estimate of −ELBO."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fgraph import Evidence, FactorGraph, GaussianVariable, Message, Schedule
from fgraph.core import compile
from fgraph.core.messages_vmp import GammaBelief, WishartBelief
from fgraph.core.vmp_trace import free_energy_trace
from fgraph.factors.vmp import GammaPrior, GaussianMeanPrecision, WishartPrior
from fgraph.variables import PrecisionVariable

RNG = np.random.default_rng(7)
DATA = RNG.normal(1.3, 0.6, 12)


def _model(data, known_mean=None, a0=2.0, b0=1.5, mu0=0.2, lam0=0.5):
    """PRML §10.1.3: x_n ~ N(μ, τ⁻¹), μ ~ N(μ₀, (λ₀ τ)⁻¹), τ ~ Gamma(a₀, b₀) (or μ known)."""
    g = FactorGraph("prml")
    tau = PrecisionVariable("tau")
    mu = GaussianVariable("mu", 1)
    g.add(GammaPrior("tau_prior", tau, a0, b0))
    steps = [Message("tau_prior", "tau")]
    if known_mean is None:
        mu0v = GaussianVariable("mu0", 1)
        g.add(Evidence("mu0=", mu0v, np.array([mu0])))
        g.add(GaussianMeanPrecision("mu_prior", mu, mu0v, tau, scale=lam0))
        steps.append(Message("mu_prior", "mu"))
    else:
        g.add(Evidence("mu=", mu, np.array([known_mean])))
    for n, x in enumerate(data):
        xv = GaussianVariable(f"x{n}", 1)
        g.add(Evidence(f"x{n}=", xv, np.array([x])))
        g.add(GaussianMeanPrecision(f"obs{n}", xv, mu, tau))
        if known_mean is None:
            steps.append(Message(f"obs{n}", "mu"))
    if known_mean is None:
        steps.append(Message("mu_prior", "tau"))
    steps += [Message(f"obs{n}", "tau") for n in range(len(data))]
    return g, steps


def test_gamma_posterior_with_known_mean_is_exact():
    g, steps = _model(DATA, known_mean=1.0)
    res = compile(g, Schedule(steps, max_iter=3, tol=0.0)).run()
    b = res.belief("tau")
    assert isinstance(b, GammaBelief)
    np.testing.assert_allclose(b.shape, 2.0 + len(DATA) / 2, rtol=1e-12)
    np.testing.assert_allclose(b.rate, 1.5 + 0.5 * np.sum((DATA - 1.0) ** 2), rtol=1e-12)


def test_wishart_posterior_with_known_mean_is_exact():
    X = RNG.multivariate_normal([0.5, -1.0], [[1.0, 0.3], [0.3, 0.5]], 15)
    mean = np.array([0.4, -0.9])
    nu0, V0 = 4.0, np.array([[0.7, 0.1], [0.1, 0.4]])
    g = FactorGraph("wishart")
    lam = PrecisionVariable("lam", 2)
    m = GaussianVariable("m", 2)
    g.add(WishartPrior("prior", lam, nu0, V0), Evidence("m=", m, mean))
    steps = [Message("prior", "lam")]
    for n, x in enumerate(X):
        xv = GaussianVariable(f"x{n}", 2)
        g.add(Evidence(f"x{n}=", xv, x), GaussianMeanPrecision(f"obs{n}", xv, m, lam))
        steps.append(Message(f"obs{n}", "lam"))
    res = compile(g, Schedule(steps, max_iter=2, tol=0.0)).run_eager()
    b = res.belief("lam")
    assert isinstance(b, WishartBelief)
    r = X - mean
    np.testing.assert_allclose(b.df, nu0 + len(X), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.inv(b.scale), np.linalg.inv(V0) + r.T @ r, rtol=1e-10)


def _prml_fixed_point(x, a0, b0, mu0, lam0, iters=500):
    """Bishop's (10.26)–(10.30), iterated in numpy to their fixed point."""
    N, xbar = len(x), x.mean()
    mu_N = (lam0 * mu0 + N * xbar) / (lam0 + N)
    a_N = a0 + (N + 1) / 2
    E_tau = a0 / b0
    for _ in range(iters):
        lam_N = (lam0 + N) * E_tau
        E_mu, E_mu2 = mu_N, mu_N ** 2 + 1 / lam_N
        b_N = b0 + 0.5 * (np.sum(x ** 2) - 2 * E_mu * np.sum(x) + N * E_mu2
                          + lam0 * (E_mu2 - 2 * mu0 * E_mu + mu0 ** 2))
        E_tau = a_N / b_N
    return mu_N, lam_N, a_N, b_N


def test_mean_field_fixed_point_is_prml_10_1_3():
    a0, b0, mu0, lam0 = 2.0, 1.5, 0.2, 0.5
    g, steps = _model(DATA, a0=a0, b0=b0, mu0=mu0, lam0=lam0)
    res = compile(g, Schedule(steps, max_iter=200, tol=1e-13)).run()
    assert res.converged
    mu_N, lam_N, a_N, b_N = _prml_fixed_point(DATA, a0, b0, mu0, lam0)
    q_mu, q_tau = res.belief("mu"), res.belief("tau")
    np.testing.assert_allclose(q_mu.mean[0], mu_N, rtol=1e-10)
    np.testing.assert_allclose(q_mu.cov[0, 0], 1 / lam_N, rtol=1e-9)
    np.testing.assert_allclose(q_tau.shape, a_N, rtol=1e-12)
    np.testing.assert_allclose(q_tau.rate, b_N, rtol=1e-9)


def test_free_energy_non_increasing_and_equal_to_monte_carlo_elbo():
    a0, b0, mu0, lam0 = 2.0, 1.5, 0.2, 0.5
    g, steps = _model(DATA, a0=a0, b0=b0, mu0=mu0, lam0=lam0)
    prog = compile(g, Schedule(steps, max_iter=8, tol=0.0))
    F = free_energy_trace(prog, 8)
    assert np.all(np.diff(F) <= 1e-10 * np.abs(F[:-1]))
    assert F[0] - F[-1] > 1e-6  # it moved
    res = prog.run_eager()
    np.testing.assert_allclose(res.free_energy(), F[-1], rtol=1e-12)
    # −ELBO = E_q[log q(μ) q(τ) − log p(x, μ, τ)] by Monte Carlo
    q_mu, q_tau = res.belief("mu"), res.belief("tau")
    rng = np.random.default_rng(0)
    n = 400_000
    mu = rng.normal(q_mu.mean[0], np.sqrt(q_mu.cov[0, 0]), n)
    tau = rng.gamma(q_tau.shape, 1 / q_tau.rate, n)
    log_q = stats.norm.logpdf(mu, q_mu.mean[0], np.sqrt(q_mu.cov[0, 0])) + \
        stats.gamma.logpdf(tau, q_tau.shape, scale=1 / q_tau.rate)
    log_p = stats.gamma.logpdf(tau, a0, scale=1 / b0) + \
        stats.norm.logpdf(mu, mu0, 1 / np.sqrt(lam0 * tau)) + \
        stats.norm.logpdf(DATA[None], mu[:, None], 1 / np.sqrt(tau[:, None])).sum(1)
    d = log_q - log_p
    assert abs(d.mean() - F[-1]) < 5 * d.std() / np.sqrt(n)


def test_bad_precision_parameters_are_named_errors():
    tau = PrecisionVariable("tau")
    with pytest.raises(ValueError, match="factor 'p': rate: must be positive"):
        GammaPrior("p", tau, 1.0, -2.0)
    with pytest.raises(ValueError, match="factor 'w': df must exceed"):
        WishartPrior("w", PrecisionVariable("L", 3), 1.0, np.eye(3))
    with pytest.raises(ValueError, match=r"factor 'o'.*PrecisionVariable of dim 1"):
        GaussianMeanPrecision("o", GaussianVariable("y", 2), GaussianVariable("m", 2),
                              PrecisionVariable("L", 3))


def test_free_energy_refuses_a_structured_gaussian_part():
    from fgraph import GaussianPrior, LinearGaussian

    g = FactorGraph("chain")
    a, b = GaussianVariable("a", 1), GaussianVariable("b", 1)
    g.add(GaussianPrior("pa", a, np.zeros(1), np.eye(1)),
          LinearGaussian("ab", b, [a], [np.eye(1)], np.eye(1)))
    steps = [Message("pa", "a"), Message("ab", "b"), Message("ab", "a")]
    res = compile(g, Schedule(steps, max_iter=2)).run_eager()
    from fgraph.core.free_energy_vmp import vmp_free_energy

    # the mean-field energy has no term for a linear factor joining two Gaussians ...
    with pytest.raises(ValueError, match=r"factor 'ab'.*structured"):
        vmp_free_energy(res)
    # ... while a graph without precision variables gets the Bethe free energy: on this tree of
    # normalised densities with nothing observed, -log Z = 0
    np.testing.assert_allclose(res.free_energy(), 0.0, atol=1e-12)
