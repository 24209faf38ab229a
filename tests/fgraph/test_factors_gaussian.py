"""GaussianPrior and LinearGaussian rules (the core's, run eagerly by ``factor.message``):
closed forms, brute force, batching, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from fgraph.factors import Evidence, GaussianPrior, LinearGaussian
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.testing import (
    assert_close,
    assert_rule,
    check_rule_monte_carlo,
    check_rule_quadrature,
)
from fgraph.variables import GaussianVariable
from tests.fgraph.strategies import random_moment, random_spd


def _pull_back(msg, A, b, S):
    """The hand-derived pull-back of a canonical message on y through N(y; A x + b, S):
    with M = I + Λ S, precision Aᵀ M⁻¹ Λ A and information Aᵀ M⁻¹ (η − Λ b)."""
    lam, eta = msg.prec, msg.eta
    M = np.eye(lam.shape[-1]) + lam @ S
    W = np.linalg.solve(M, lam)
    e = np.linalg.solve(M, (eta - (lam @ b[:, None])[..., 0])[..., None])[..., 0]
    return CanonicalGaussian((A.T @ e[..., None])[..., 0], A.T @ W @ A)


def _setup(rng, dy=2, dx=3, du=None):
    y, x = GaussianVariable("y", dy), GaussianVariable("x", dx)
    A = rng.standard_normal((dy, dx))
    b = rng.standard_normal(dy)
    S = random_spd(rng, dy)
    if du is None:
        return y, x, A, b, S, LinearGaussian("lg", y, [x], [A], S, offset=b)
    u = GaussianVariable("u", du)
    B = rng.standard_normal((dy, du))
    return y, x, u, A, B, b, S, LinearGaussian("lg", y, [x, u], [A, B], S, offset=b)


def test_gaussian_prior_is_its_own_message_and_precision_form():
    x = GaussianVariable("x", 2)
    m, P = np.array([1.0, -2.0]), np.array([[2.0, 0.3], [0.3, 1.0]])
    assert_rule(GaussianPrior("p", x, m, P), "x", {}, MomentGaussian(m, P))
    W = np.array([[0.5, 0.0], [0.0, 0.0]])  # a singular goal weight: exact zero precision
    f = GaussianPrior("goal", x, m, precision=W)
    assert_rule(f, "x", {}, CanonicalGaussian(W @ m, W))


def test_linear_gaussian_to_output_closed_form_and_monte_carlo():
    rng = np.random.default_rng(0)
    _y, _x, A, b, S, f = _setup(rng)
    gx = random_moment(rng, 3)
    expected = MomentGaussian(A @ gx.mean + b, A @ gx.cov @ A.T + S)
    assert_rule(f, "y", {"x": gx}, expected)
    check_rule_monte_carlo(f, "y", {"x": gx}, n_samples=100_000, seed=1,
                           probe=MomentGaussian(A @ gx.mean, 4 * np.eye(2)))


def test_linear_gaussian_to_input_closed_form_and_monte_carlo():
    rng = np.random.default_rng(1)
    _y, _x, A, b, S, f = _setup(rng, dy=3, dx=2)
    gy = random_moment(rng, 3)
    V = gy.cov + S
    expected = CanonicalGaussian(A.T @ np.linalg.solve(V, gy.mean - b), A.T @ np.linalg.solve(V, A))
    assert_rule(f, "x", {"y": gy}, expected)
    check_rule_monte_carlo(f, "x", {"y": gy}, n_samples=100_000, seed=2)


def test_linear_gaussian_to_input_from_point_mass_and_canonical_agree():
    rng = np.random.default_rng(2)
    y, _x, A, b, S, f = _setup(rng)
    obs = Evidence("y=", y, np.array([0.5, -1.0])).message("y")
    expected = CanonicalGaussian(
        A.T @ np.linalg.solve(S, obs.mean - b), A.T @ np.linalg.solve(S, A)
    )
    assert_rule(f, "x", {"y": obs}, expected)
    # a canonical message on y takes the (I + Λ S)^{-1} route
    lam = random_spd(rng, 2)
    cy = CanonicalGaussian(rng.standard_normal(2), lam)
    assert_rule(f, "x", {"y": cy}, _pull_back(cy, A, b, S))


def test_linear_gaussian_zero_precision_is_the_growing_variance_limit():
    rng = np.random.default_rng(3)
    _y, _x, A, _b, S, f = _setup(rng, dy=2, dx=2)
    lam = np.diag([2.0, 0.0])  # second direction exactly improper
    eta = np.array([1.0, 0.0])
    exact = f.message("x", {"y": CanonicalGaussian(eta, lam)})
    for s2, tol in ((1e4, 1e-3), (1e8, 1e-7)):
        approx = f.message("x", {"y": CanonicalGaussian(eta, lam + np.diag([0.0, 1.0 / s2]))})
        assert_close(approx, exact, rtol=0, atol=tol * 10)
    # the canonical result keeps the improper direction exactly
    assert np.allclose(exact.prec, A.T @ np.linalg.solve(np.eye(2) + lam @ S, lam) @ A)


def test_linear_gaussian_two_inputs_absorb_the_other_input():
    rng = np.random.default_rng(4)
    _y, _x, _u, A, B, b, S, f = _setup(rng, dy=3, dx=2, du=2)
    gx, gu, gy = random_moment(rng, 2), random_moment(rng, 2), random_moment(rng, 3)
    assert_rule(f, "y", {"x": gx, "u": gu}, MomentGaussian(
        A @ gx.mean + B @ gu.mean + b, A @ gx.cov @ A.T + B @ gu.cov @ B.T + S))
    V = gy.cov + S + B @ gu.cov @ B.T
    r = gy.mean - b - B @ gu.mean
    assert_rule(f, "x", {"y": gy, "u": gu},
                CanonicalGaussian(A.T @ np.linalg.solve(V, r), A.T @ np.linalg.solve(V, A)))
    check_rule_monte_carlo(f, "u", {"y": gy, "x": gx}, n_samples=100_000, seed=5)


def test_linear_gaussian_quadrature_one_dimensional():
    """1-D brute force by numerical integration over y: μ(x) ∝ ∫ N(y; a x + b, s) μ_y(y) dy."""
    y, x = GaussianVariable("y", 1), GaussianVariable("x", 1)
    a, b, s = 1.7, -0.4, 0.6
    f = LinearGaussian("lg", y, [x], [np.array([[a]])], np.array([[s]]), offset=np.array([b]))
    my, py = 0.8, 0.5
    msg = f.message("x", {"y": MomentGaussian(np.array([my]), np.array([[py]]))})

    def integral(xv):
        def integrand(yv):
            return (np.exp(-0.5 * (yv - a * xv - b) ** 2 / s) / np.sqrt(2 * np.pi * s)
                    * np.exp(-0.5 * (yv - my) ** 2 / py) / np.sqrt(2 * np.pi * py))
        return integrate.quad(integrand, -30, 30, epsabs=1e-13)[0]

    xs = np.array([-1.0, 0.0, 0.5, 2.0])
    numeric = np.log([integral(v) for v in xs])
    closed = -0.5 * msg.prec[0, 0] * xs**2 + msg.eta[0] * xs
    np.testing.assert_allclose(numeric - numeric[0], closed - closed[0], rtol=0, atol=1e-9)
    check_rule_quadrature(f, "x", {"y": MomentGaussian(np.array([my]), np.array([[py]]))},
                          xs[:, None])


def test_linear_gaussian_batched_equals_looped():
    rng = np.random.default_rng(6)
    _y, _x, _A, _b, _S, f = _setup(rng)
    gx = random_moment(rng, 3, (5,))
    gy = random_moment(rng, 2, (5,))
    out_y = f.message("y", {"x": gx})
    out_x = f.message("x", {"y": gy})
    for i in range(5):
        one_y = f.message("y", {"x": MomentGaussian(gx.mean[i], gx.cov[i])})
        one_x = f.message("x", {"y": MomentGaussian(gy.mean[i], gy.cov[i])})
        np.testing.assert_allclose(out_y.mean[i], one_y.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out_y.cov[i], one_y.cov, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out_x.eta[i], one_x.eta, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out_x.prec[i], one_x.prec, rtol=0, atol=1e-12)


def test_bad_declarations_name_the_factor_and_variable():
    y, x = GaussianVariable("y", 2), GaussianVariable("x", 3)
    with pytest.raises(ValueError, match=r"factor 'trans'.*'x' \(dim 3\)"):
        LinearGaussian("trans", y, [x], [np.ones((2, 2))], np.eye(2))
    with pytest.raises(ValueError, match=r"factor 'trans'.*2 matrices for 1 inputs"):
        LinearGaussian("trans", y, [x], [np.ones((2, 3)), np.ones((2, 3))], np.eye(2))
    with pytest.raises(ValueError, match=r"factor 'trans'.*noise_cov.*NaN"):
        LinearGaussian("trans", y, [x], [np.ones((2, 3))], np.array([[1.0, np.nan], [0, 1]]))
    with pytest.raises(ValueError, match=r"factor 'trans'.*noise_cov.*not positive semi-definite"):
        LinearGaussian("trans", y, [x], [np.ones((2, 3))], np.diag([1.0, -1.0]))
    with pytest.raises(ValueError, match=r"factor 'prior'.*mean.*'x'"):
        GaussianPrior("prior", x, np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match=r"factor 'prior'.*cov.*NaN"):
        GaussianPrior("prior", x, np.zeros(3), np.full((3, 3), np.nan))


def test_rule_for_a_missing_edge_lists_the_defined_rules():
    y, x = GaussianVariable("y", 1), GaussianVariable("x", 1)
    f = LinearGaussian("obs", y, [x], [np.eye(1)], np.eye(1))
    with pytest.raises(ValueError, match=r"factor 'obs'.*no edge to variable 'z'.*\['y', 'x'\]"):
        f.message("z", {})
    with pytest.raises(ValueError, match=r"needs incoming messages from \['x'\]; missing \['x'\]"):
        f.message("y", {})
    prior = GaussianPrior("prior", x, np.zeros(1), np.eye(1))
    with pytest.raises(ValueError, match=r"no edge to variable 'y'"):
        prior.rule("y")


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dy=st.integers(1, 3), dx=st.integers(1, 3),
       batch=st.sampled_from([(), (3,), (2, 2)]))
def test_property_pull_back_matches_the_closed_form_and_batches(seed, dy, dx, batch):
    rng = np.random.default_rng(seed)
    y, x = GaussianVariable("y", dy), GaussianVariable("x", dx)
    A = rng.standard_normal((dy, dx))
    b = rng.standard_normal(dy)
    S = random_spd(rng, dy)
    f = LinearGaussian("lg", y, [x], [A], S, offset=b)
    n_null = int(rng.integers(0, dy))  # some exactly improper directions
    V = np.linalg.qr(rng.standard_normal((dy, dy)))[0]
    eig = np.concatenate([np.zeros(n_null), rng.uniform(0.1, 5, dy - n_null)])
    lam = np.broadcast_to((V * eig) @ V.T, (*batch, dy, dy))
    eta = rng.standard_normal((*batch, dy))
    msg = CanonicalGaussian(eta, 0.5 * (lam + np.swapaxes(lam, -1, -2)))
    got = f.message("x", {"y": msg})
    ref = _pull_back(msg, A, b, S)
    np.testing.assert_allclose(got.prec, ref.prec, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(got.eta, ref.eta, rtol=1e-9, atol=1e-10)


def test_push_forward_of_an_improper_input_is_the_growing_variance_limit():
    rng = np.random.default_rng(8)
    y, x = GaussianVariable("y", 2), GaussianVariable("x", 3)
    A = rng.standard_normal((2, 3))
    S = random_spd(rng, 2)
    b = rng.standard_normal(2)
    f = LinearGaussian("lg", y, [x], [A], S, offset=b)
    lam = np.diag([2.0, 1.0, 0.0])  # improper along e3
    eta = np.array([0.5, -0.3, 0.0])
    exact = f.message("y", {"x": CanonicalGaussian(eta, lam)})
    assert isinstance(exact, CanonicalGaussian)
    for s2, tol in ((1e5, 1e-4), (1e9, 1e-8)):
        approx = f.message("y", {"x": CanonicalGaussian(eta, lam + np.diag([0, 0, 1 / s2]))})
        assert_close(approx, exact, rtol=0, atol=tol * 10)
    # fully diffuse input through an invertible map: a diffuse output
    sq = LinearGaussian("sq", y, [GaussianVariable("z", 2)], [np.eye(2) * 2.0], S)
    out = sq.message("y", {"z": CanonicalGaussian(np.zeros(2), np.zeros((2, 2)))})
    np.testing.assert_allclose(out.prec, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.eta, 0.0, atol=1e-12)


def test_unchecked_declaration_skips_validation_only_when_asked():
    y, x = GaussianVariable("y", 2), GaussianVariable("x", 2)
    LinearGaussian("placeholder", y, [x], [np.eye(2)], np.eye(2), check=False)
    with pytest.raises(ValueError, match=r"factor 'checked'.*noise_cov"):
        LinearGaussian("checked", y, [x], [np.eye(2)], np.diag([1.0, -1.0]))
