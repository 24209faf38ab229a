"""Gaussian messages: closed forms, brute force (grids, quadrature, Monte Carlo), the
improper limit, batching and bad input.

Grid integrals use the trapezoid rule on Gaussians whose mass lies well inside the grid;
for such integrands the rule converges exponentially, so 1e-8 tolerances are honest.
Monte Carlo checks use a fixed seed and a bound of 5 standard errors.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

import fgraph.gaussian as G
from tests.fgraph.strategies import (
    canonical_gaussians,
    moment_gaussians,
    random_canonical,
    random_moment,
    random_psd,
    random_spd,
    rngs,
)

PROPS = settings(max_examples=25, deadline=None)


def grid_2d(half_width=12.0, n=601):
    t = np.linspace(-half_width, half_width, n)
    X = np.stack(np.meshgrid(t, t, indexing="ij"), axis=-1)  # (n, n, 2)
    return t, X


def integrate_2d(t, F):
    return integrate.trapezoid(integrate.trapezoid(F, t, axis=1), t, axis=0)


def grid_moments(t, X, log_f):
    """Normaliser, mean and covariance of exp(log_f) on a 2-D grid."""
    shift = log_f.max()
    f = np.exp(log_f - shift)
    Z = integrate_2d(t, f)
    mean = np.array([integrate_2d(t, f * X[..., i]) for i in range(2)]) / Z
    D = X - mean
    cov = np.array(
        [[integrate_2d(t, f * D[..., i] * D[..., j]) for j in range(2)] for i in range(2)]
    ) / Z
    return np.log(Z) + shift, mean, cov


def canonical_log_f(c, X):
    """log exp(-1/2 x^T L x + eta^T x) on points X (..., d)."""
    return -0.5 * np.einsum("...i,ij,...j->...", X, c.prec, X) + X @ c.eta


# --------------------------------------------------------------------------- closed forms


@PROPS
@given(moment_gaussians())
def test_moment_canonical_roundtrip(g):
    c = G.to_canonical(g)
    np.testing.assert_allclose(c.prec, np.linalg.inv(g.cov), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(c.eta, np.linalg.solve(g.cov, g.mean[..., None])[..., 0],
                               rtol=1e-9, atol=1e-9)
    back = G.to_moment(c)
    np.testing.assert_allclose(back.mean, g.mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(back.cov, g.cov, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(back.cov, np.swapaxes(back.cov, -1, -2))


@PROPS
@given(st.data())
def test_product_is_kalman_update(data):
    """prior x observation-through-C in canonical form = eqs. kf_update_cov/kf_update_mean."""
    rng = data.draw(rngs)
    d, m = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 3))
    prior = random_moment(rng, d)
    C = rng.standard_normal((m, d))
    R = random_spd(rng, m)
    y = rng.standard_normal(m)
    # The likelihood N(y; C x, R) as a message to x: N(.; y, R) pulled back through C.
    like = G.affine_backward(G.to_canonical(G.MomentGaussian(y, R)), C)
    post = G.to_moment(G.product(G.to_canonical(prior), like))
    Ri = np.linalg.inv(R)
    P = np.linalg.inv(np.linalg.inv(prior.cov) + C.T @ Ri @ C)
    mean = P @ (C.T @ Ri @ y + np.linalg.inv(prior.cov) @ prior.mean)
    np.testing.assert_allclose(post.cov, P, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(post.mean, mean, rtol=1e-8, atol=1e-10)


@PROPS
@given(st.data())
def test_affine_backward_matches_inverse_formula(data):
    """For proper msg_y: prec_x = A^T (L^{-1} + S)^{-1} A, eta_x = A^T (L^{-1}+S)^{-1} (m - b)."""
    rng = data.draw(rngs)
    d, m = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 4))
    msg = random_moment(rng, m)
    A, b, S = rng.standard_normal((m, d)), rng.standard_normal(m), random_spd(rng, m)
    out = G.affine_backward(G.to_canonical(msg), A, b, S)
    K = np.linalg.inv(msg.cov + S)
    np.testing.assert_allclose(out.prec, A.T @ K @ A, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(out.eta, A.T @ K @ (msg.mean - b), rtol=1e-8, atol=1e-10)


def test_affine_backward_zero_noise_is_pullback():
    """S = 0: the message is msg_y(A x + b) as a function of x, exactly."""
    rng = np.random.default_rng(1)
    msg = random_canonical(rng, 3, n_null=1)
    A, b = rng.standard_normal((3, 2)), rng.standard_normal(3)
    out = G.affine_backward(msg, A, b, np.zeros((3, 3)))
    xs = rng.standard_normal((5, 2))
    lhs = canonical_log_f(out, xs)
    rhs = canonical_log_f(msg, xs @ A.T + b)
    np.testing.assert_allclose(lhs - lhs[0], rhs - rhs[0], atol=1e-10)


def test_affine_backward_singular_noise():
    """Rank-deficient noise S: exact against A^T (L^{-1} + S)^{-1} A for a proper message,
    and the limit of S + eps I (error ∝ eps) for an improper one."""
    rng = np.random.default_rng(17)
    u = rng.standard_normal((3, 1))
    S = u @ u.T  # rank 1
    A, b = rng.standard_normal((3, 2)), rng.standard_normal(3)
    msg = G.to_canonical(random_moment(rng, 3))
    out = G.affine_backward(msg, A, b, S)
    K = np.linalg.inv(np.linalg.inv(msg.prec) + S)
    m = np.linalg.solve(msg.prec, msg.eta)
    np.testing.assert_allclose(out.prec, A.T @ K @ A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.eta, A.T @ K @ (m - b), rtol=1e-9, atol=1e-12)
    improper = random_canonical(rng, 3, n_null=1)
    exact = G.affine_backward(improper, A, b, S)
    errs = []
    for eps in 1.0 / SIGMA2:
        approx = G.affine_backward(improper, A, b, S + eps * np.eye(3))
        errs.append(max(np.abs(approx.prec - exact.prec).max(),
                        np.abs(approx.eta - exact.eta).max()))
    _assert_converges_as_inverse_sigma2(errs)


def test_paper_backward_recursion():
    """Sec. subsubsec:backwd_msg: P_bw = (A^T S^{-1} A)^{-1}, m_bw = P_bw A^T S^{-1} m_tot,
    S = P_tot + Q + B R^{-1} B^T, is affine_backward through A with noise Q + B R^{-1} B^T."""
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    B = np.vstack([np.zeros((2, 2)), dt * np.eye(2)])
    Q, R = 1e-4 * np.eye(4), np.diag([0.1, 0.1])
    rng = np.random.default_rng(2)
    tot = random_moment(rng, 4)
    S = tot.cov + Q + B @ np.linalg.inv(R) @ B.T
    P_bw = np.linalg.inv(A.T @ np.linalg.inv(S) @ A)
    m_bw = P_bw @ A.T @ np.linalg.inv(S) @ tot.mean
    out = G.to_moment(G.affine_backward(G.to_canonical(tot), A, None,
                                        Q + B @ np.linalg.inv(R) @ B.T))
    np.testing.assert_allclose(out.cov, P_bw, rtol=1e-8)
    np.testing.assert_allclose(out.mean, m_bw, rtol=1e-8, atol=1e-12)


@PROPS
@given(canonical_gaussians(d=st.integers(2, 5)), st.data())
def test_marginal_canonical_matches_moment_marginal(c, data):
    dims = data.draw(st.lists(st.integers(0, c.dim - 1), min_size=1, max_size=c.dim - 1,
                              unique=True))
    got = G.to_moment(G.marginal(c, dims))
    ref = G.marginal(G.to_moment(c), dims)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-8, atol=1e-9)


@PROPS
@given(moment_gaussians(d=st.integers(2, 5), batch_shape=st.just(())), st.data())
def test_condition_matches_canonical_route(g, data):
    """Conditioning in canonical form is reading off a block: prec_aa, eta_a - prec_ab v."""
    obs = data.draw(st.lists(st.integers(0, g.dim - 1), min_size=1, max_size=g.dim - 1,
                             unique=True))
    keep = [i for i in range(g.dim) if i not in obs]
    v = np.random.default_rng(len(obs)).standard_normal(len(obs))
    got = G.condition(g, obs, v)
    c = G.to_canonical(g)
    L = c.prec[np.ix_(keep, keep)]
    eta = c.eta[keep] - c.prec[np.ix_(keep, obs)] @ v
    np.testing.assert_allclose(got.cov, np.linalg.inv(L), rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(got.mean, np.linalg.solve(L, eta), rtol=1e-8, atol=1e-9)


@PROPS
@given(st.integers(1, 5), rngs)
def test_log_evidence_identity_with_log_normalizers(d, rng):
    """log int N_a N_b = logZ(a*b) - logZ(a) - logZ(b) in canonical form; and symmetric."""
    a, b = random_moment(rng, d, (3,)), random_moment(rng, d, (3,))
    ca, cb = G.to_canonical(a), G.to_canonical(b)
    ref = G.log_normalizer(G.product(ca, cb)) - G.log_normalizer(ca) - G.log_normalizer(cb)
    np.testing.assert_allclose(G.log_evidence(a, b), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(G.log_evidence(a, b), G.log_evidence(b, a), rtol=1e-12)


@PROPS
@given(moment_gaussians(), rngs)
def test_logpdf_matches_scipy(g, rng):
    x = rng.standard_normal((*g.batch_shape, g.dim))
    got = G.logpdf(g, x)
    for idx in np.ndindex(*g.batch_shape):
        ref = stats.multivariate_normal(g.mean[idx], g.cov[idx]).logpdf(x[idx])
        np.testing.assert_allclose(got[idx], ref, rtol=1e-10)


def test_product_with_diffuse_is_identity_and_point_mass_has_zero_cov():
    c = random_canonical(np.random.default_rng(3), 3)
    out = G.product(c, G.diffuse(3))
    np.testing.assert_array_equal(out.prec, c.prec)
    np.testing.assert_array_equal(out.eta, c.eta)
    pm = G.point_mass([1.0, 2.0])
    np.testing.assert_array_equal(pm.cov, np.zeros((2, 2)))
    moved = G.affine(pm, np.array([[1.0, 1.0]]), np.array([0.5]))
    np.testing.assert_allclose(moved.mean, [3.5])
    np.testing.assert_array_equal(moved.cov, [[0.0]])


# --------------------------------------------------------------------------- brute force


def test_product_and_log_evidence_against_2d_grid():
    rng = np.random.default_rng(4)
    a = random_moment(rng, 2, min_eig=0.3, max_eig=3.0)
    b = random_moment(rng, 2, min_eig=0.3, max_eig=3.0)
    t, X = grid_2d()
    logZ, mean, cov = grid_moments(t, X, G.logpdf(a, X) + G.logpdf(b, X))
    post = G.to_moment(G.product(G.to_canonical(a), G.to_canonical(b)))
    np.testing.assert_allclose(mean, post.mean, atol=1e-8)
    np.testing.assert_allclose(cov, post.cov, atol=1e-8)
    np.testing.assert_allclose(logZ, G.log_evidence(a, b), atol=1e-8)


def test_log_normalizer_against_2d_grid():
    rng = np.random.default_rng(5)
    c = G.to_canonical(random_moment(rng, 2, min_eig=0.3, max_eig=3.0))
    t, X = grid_2d()
    logZ, _, _ = grid_moments(t, X, canonical_log_f(c, X))
    np.testing.assert_allclose(logZ, G.log_normalizer(c), atol=1e-8)


def test_log_evidence_against_quad_1d():
    a, b = G.moment([0.3], [[0.5]]), G.moment([-1.2], [[2.0]])
    val, _ = integrate.quad(
        lambda x: np.exp(G.logpdf(a, [x]) + G.logpdf(b, [x])), -np.inf, np.inf,
        epsabs=1e-14, epsrel=1e-12,
    )
    np.testing.assert_allclose(G.log_evidence(a, b), np.log(val), rtol=1e-10)


def test_affine_against_monte_carlo():
    rng = np.random.default_rng(6)
    g = random_moment(rng, 3)
    A, b, S = rng.standard_normal((2, 3)), rng.standard_normal(2), random_spd(rng, 2)
    n = 200_000
    x = rng.multivariate_normal(g.mean, g.cov, n)
    y = x @ A.T + b + rng.multivariate_normal(np.zeros(2), S, n)
    out = G.affine(g, A, b, S)
    se_mean = np.sqrt(np.diag(out.cov) / n)
    assert np.all(np.abs(y.mean(0) - out.mean) < 5 * se_mean)
    var = np.diag(out.cov)
    se_cov = np.sqrt((np.outer(var, var) + out.cov**2) / n)
    assert np.all(np.abs(np.cov(y.T) - out.cov) < 5 * se_cov)


@pytest.mark.parametrize("lam", [0.0, 0.7])
def test_affine_backward_against_quad_1d(lam):
    """int exp(-lam y^2/2 + eta y) N(y; a x + b, s2) dy, as a function of x, by quadrature;
    lam = 0 is the exactly improper incoming message."""
    eta, a, b, s2 = 0.4, 1.3, -0.2, 0.5
    msg = G.canonical([eta], [[lam]])
    out = G.affine_backward(msg, np.array([[a]]), np.array([b]), np.array([[s2]]))

    def log_f(x):
        val, _ = integrate.quad(
            lambda y: np.exp(-0.5 * lam * y**2 + eta * y
                             + stats.norm.logpdf(y, a * x + b, np.sqrt(s2))),
            -np.inf, np.inf, epsabs=0, epsrel=1e-12,
        )
        return np.log(val)

    xs = np.array([-1.0, 0.5, 2.0])
    brute = np.array([log_f(x) for x in xs])
    closed = canonical_log_f(out, xs[:, None])
    np.testing.assert_allclose(brute - brute[0], closed - closed[0], atol=1e-9)


def test_affine_backward_improper_msg_against_2d_grid():
    rng = np.random.default_rng(7)
    msg = random_canonical(rng, 2, n_null=1)  # one exactly improper direction
    msg = G.CanonicalGaussian(msg.eta, msg.prec / np.abs(msg.prec).max())
    A, b = 0.5 * rng.standard_normal((2, 2)), 0.3 * rng.standard_normal(2)
    S = random_spd(rng, 2, min_eig=0.5, max_eig=2.0)
    out = G.affine_backward(msg, A, b, S)
    t, Y = grid_2d(half_width=16.0, n=801)
    log_msg = canonical_log_f(msg, Y)
    xs = rng.standard_normal((4, 2))
    brute = []
    for x in xs:
        log_f = log_msg + G.logpdf(G.MomentGaussian(A @ x + b, S), Y)
        brute.append(np.log(integrate_2d(t, np.exp(log_f))))
    brute = np.array(brute)
    closed = canonical_log_f(out, xs)
    np.testing.assert_allclose(brute - brute[0], closed - closed[0], atol=1e-8)


def test_marginal_canonical_against_2d_grid():
    rng = np.random.default_rng(8)
    c = G.to_canonical(random_moment(rng, 2, min_eig=0.3, max_eig=3.0))
    out = G.marginal(c, [0])
    t = np.linspace(-14, 14, 2001)
    xs = np.array([-1.0, 0.0, 0.7, 1.5])
    brute = []
    for x0 in xs:
        pts = np.stack([np.full_like(t, x0), t], axis=-1)
        brute.append(np.log(integrate.trapezoid(np.exp(canonical_log_f(c, pts)), t)))
    brute = np.array(brute)
    closed = canonical_log_f(out, xs[:, None])
    np.testing.assert_allclose(brute - brute[0], closed - closed[0], atol=1e-9)


def test_condition_against_2d_grid():
    rng = np.random.default_rng(9)
    g = random_moment(rng, 3, min_eig=0.3, max_eig=3.0)
    v = 0.4
    t, X = grid_2d()
    pts = np.stack([X[..., 0], np.full(X.shape[:-1], v), X[..., 1]], axis=-1)
    _, mean, cov = grid_moments(t, X, G.logpdf(g, pts))
    out = G.condition(g, [1], [v])
    np.testing.assert_allclose(mean, out.mean, atol=1e-8)
    np.testing.assert_allclose(cov, out.cov, atol=1e-8)


# --------------------------------------------------------------------------- improper limit

SIGMA2 = np.array([1e2, 1e4, 1e6, 1e8])


def _assert_converges_as_inverse_sigma2(errors):
    """errors[i] for SIGMA2[i] shrink by ~100x per 100x in sigma^2 (error ∝ 1/sigma^2)."""
    errors = np.asarray(errors)
    assert errors[0] > 0
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 50) & (ratios < 200)), ratios


def _diffuse_velocity_message(sigma2):
    """The paper's mu_5 (sec. subsubsec:backwd_msg): N(s; [y_des, 0], diag(Lambda, s2 I2))."""
    Lam = np.array([[0.6, 0.1], [0.1, 0.4]])
    mean = np.array([1.0, -2.0, 0.0, 0.0])
    if sigma2 is None:  # the exact limit: zero precision on the velocity
        prec = np.zeros((4, 4))
        prec[:2, :2] = np.linalg.inv(Lam)
        return G.CanonicalGaussian(prec @ mean, prec)
    cov = np.zeros((4, 4))
    cov[:2, :2], cov[2:, 2:] = Lam, sigma2 * np.eye(2)
    return G.to_canonical(G.moment(mean, cov))


def test_improper_limit_product():
    rng = np.random.default_rng(10)
    bw = G.to_canonical(random_moment(rng, 4))
    exact = G.to_moment(G.product(_diffuse_velocity_message(None), bw))
    errs = []
    for s2 in SIGMA2:
        approx = G.to_moment(G.product(_diffuse_velocity_message(s2), bw))
        errs.append(max(np.abs(approx.cov - exact.cov).max(),
                        np.abs(approx.mean - exact.mean).max()))
    _assert_converges_as_inverse_sigma2(errs)


def test_improper_limit_affine_backward():
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    S = 1e-2 * np.eye(4)
    exact = G.affine_backward(_diffuse_velocity_message(None), A, None, S)
    errs = []
    for s2 in SIGMA2:
        approx = G.affine_backward(_diffuse_velocity_message(s2), A, None, S)
        errs.append(max(np.abs(approx.prec - exact.prec).max(),
                        np.abs(approx.eta - exact.eta).max()))
    _assert_converges_as_inverse_sigma2(errs)
    # and the exact message is exactly improper along the velocity after the transition
    assert np.linalg.matrix_rank(exact.prec) == 2


def test_improper_limit_marginal_with_singular_integrated_block():
    """A zero-precision direction inside the integrated-out dims (pseudo-inverse path)."""
    rng = np.random.default_rng(11)
    v = np.array([0.0, 0.6, 0.8])  # null direction within dims {1, 2}
    P = np.eye(3) - np.outer(v, v)
    prec = P @ random_spd(rng, 3) @ P
    prec = 0.5 * (prec + prec.T)
    eta = prec @ rng.standard_normal(3)
    exact = G.marginal(G.CanonicalGaussian(eta, prec), [0])
    errs = []
    for s2 in SIGMA2:
        reg = G.CanonicalGaussian(eta, prec + np.eye(3) / s2)
        approx = G.marginal(reg, [0])
        errs.append(max(np.abs(approx.prec - exact.prec).max(),
                        np.abs(approx.eta - exact.eta).max()))
    _assert_converges_as_inverse_sigma2(errs)


def test_marginal_of_coupled_improper_direction_is_an_error():
    """Coupling a zero-precision direction to the kept dims needs an indefinite precision."""
    bad = G.CanonicalGaussian(np.zeros(2), np.array([[1.0, 0.5], [0.5, 0.0]]))
    with pytest.raises(ValueError, match=r"marginal of belief on s: integrating out dims \[1\] "
                                         r"is ill-posed: the precision is indefinite"):
        G.marginal(bad, [0], name="belief on s")
    negative = G.CanonicalGaussian(np.zeros((2, 3)), np.stack([np.eye(3), np.diag([1, 1, -1.0])]))
    with pytest.raises(ValueError, match=r"ill-posed at batch index \(1,\)"):
        G.marginal(negative, [0], name="belief on s")
    # within rounding of PSD, a tiny coupling is accepted and treated as zero
    tiny = G.CanonicalGaussian(np.zeros(2), np.array([[1.0, 1e-12], [1e-12, 0.0]]))
    np.testing.assert_allclose(G.marginal(tiny, [0]).prec, [[1.0]])


# --------------------------------------------------------------------------- batching


def _batched_vs_looped(fn, *batched_args, batch=(2, 3)):
    out = fn(*batched_args)
    for idx in np.ndindex(*batch):
        single = fn(*[_index(a, idx) for a in batched_args])
        for got, ref in zip(_leaves(out), _leaves(single)):
            np.testing.assert_allclose(got[idx], ref, rtol=1e-12, atol=1e-12)


def _index(a, idx):
    if isinstance(a, G.MomentGaussian):
        return G.MomentGaussian(a.mean[idx], a.cov[idx])
    if isinstance(a, G.CanonicalGaussian):
        return G.CanonicalGaussian(a.eta[idx], a.prec[idx])
    return a[idx]


def _leaves(x):
    if isinstance(x, G.MomentGaussian):
        return [x.mean, x.cov]
    if isinstance(x, G.CanonicalGaussian):
        return [x.eta, x.prec]
    return [np.asarray(x)]


def test_batched_equals_looped():
    rng = np.random.default_rng(12)
    bs = (2, 3)
    g, h = random_moment(rng, 3, bs), random_moment(rng, 3, bs)
    c, d = random_canonical(rng, 3, bs), random_canonical(rng, 3, bs, n_null=1)
    A, b, S = rng.standard_normal((*bs, 2, 3)), rng.standard_normal((*bs, 2)), \
        random_spd(rng, 2, bs)
    Ab, Sb = rng.standard_normal((*bs, 3, 2)), random_spd(rng, 3, bs)
    v, x = rng.standard_normal((*bs, 1)), rng.standard_normal((*bs, 3))
    _batched_vs_looped(G.to_canonical, g)
    _batched_vs_looped(G.to_moment, c)
    _batched_vs_looped(G.product, c, d)
    _batched_vs_looped(lambda m: G.marginal(m, [2, 0]), c)
    _batched_vs_looped(lambda m: G.marginal(m, [1]), d)
    _batched_vs_looped(lambda m: G.marginal(m, [0, 2]), g)
    _batched_vs_looped(G.affine, g, A, b, S)
    _batched_vs_looped(G.affine_backward, d, Ab, rng.standard_normal((*bs, 3)), Sb)
    _batched_vs_looped(lambda m, val: G.condition(m, [1], val), g, v)
    _batched_vs_looped(G.log_normalizer, c)
    _batched_vs_looped(G.log_evidence, g, h)
    _batched_vs_looped(G.logpdf, g, x)


def test_batch_dims_broadcast():
    rng = np.random.default_rng(13)
    a, b = random_canonical(rng, 2, (3, 1)), random_canonical(rng, 2, (1, 4))
    out = G.product(a, b)
    assert out.batch_shape == (3, 4)
    for i, j in itertools.product(range(3), range(4)):
        np.testing.assert_allclose(out.prec[i, j], a.prec[i, 0] + b.prec[0, j], rtol=1e-15)
    shared_A = rng.standard_normal((2, 2))  # one A for a whole batch of messages
    g = random_moment(rng, 2, (5,))
    assert G.affine(g, shared_A, noise_cov=np.eye(2)).cov.shape == (5, 2, 2)
    assert G.diffuse(3, (2, 5)).batch_shape == (2, 5)


def test_shared_covariance_stays_unbatched_and_equals_broadcast():
    """A covariance/precision shared by a batch of means is factorised once and the result's
    covariance stays unbatched (the data-independent recursion is computed once)."""
    rng = np.random.default_rng(16)
    cov, means = random_spd(rng, 3), rng.standard_normal((7, 3))
    prec = np.linalg.inv(cov)
    full = np.broadcast_to(cov, (7, 3, 3))
    shared_m, full_m = G.MomentGaussian(means, cov), G.MomentGaussian(means, full)
    shared_c = G.CanonicalGaussian(means, prec)
    full_c = G.CanonicalGaussian(means, np.broadcast_to(prec, (7, 3, 3)))
    A, S = rng.standard_normal((3, 3)), random_spd(rng, 3)
    pairs = [
        (G.to_canonical(shared_m), G.to_canonical(full_m)),
        (G.marginal(shared_c, [0, 2]), G.marginal(full_c, [0, 2])),
        (G.affine_backward(shared_c, A, np.ones(3), S),
         G.affine_backward(full_c, A, np.ones(3), S)),
        (G.condition(shared_m, [1], means[:, :1]), G.condition(full_m, [1], means[:, :1])),
        (G.affine(shared_m, A, None, S), G.affine(full_m, A, None, S)),
    ]
    for shared, ref in pairs:
        a, b = _leaves(shared), _leaves(ref)
        assert a[1].ndim == 2, type(shared)  # covariance / precision not broadcast
        np.testing.assert_allclose(a[0], b[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.broadcast_to(a[1], b[1].shape), b[1], rtol=1e-12,
                                   atol=1e-12)


# --------------------------------------------------------------------------- bad input


def test_moment_rejects_bad_covariances_by_name():
    with pytest.raises(ValueError, match=r"prior s_0 \(cov\): contains NaN"):
        G.moment([0.0, 0.0], [[1.0, np.nan], [np.nan, 1.0]], name="prior s_0")
    with pytest.raises(ValueError, match=r"prior s_0 \(cov\): not symmetric"):
        G.moment([0.0, 0.0], [[1.0, 0.2], [0.0, 1.0]], name="prior s_0")
    with pytest.raises(ValueError, match=r"prior s_0 \(cov\): covariance is not positive semi"):
        G.moment([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], name="prior s_0")
    with pytest.raises(ValueError, match=r"prior s_0 \(cov\): expected shape .*d=3"):
        G.moment([0.0, 0.0, 0.0], np.eye(2), name="prior s_0")
    with pytest.raises(ValueError, match=r"prior s_0 \(mean\): contains an infinite"):
        G.moment([np.inf, 0.0], np.eye(2), name="prior s_0")
    with pytest.raises(ValueError, match=r"do not broadcast"):
        G.moment(np.zeros((3, 2)), np.broadcast_to(np.eye(2), (4, 2, 2)), name="prior s_0")


def test_canonical_rejects_negative_precision_by_name():
    with pytest.raises(ValueError, match=r"goal \(prec\): precision is not positive semi"):
        G.canonical([0.0, 0.0], [[1.0, 0.0], [0.0, -1.0]], name="goal")
    G.canonical([0.0, 0.0], np.zeros((2, 2)), name="goal")  # improper is fine


def test_conversions_name_singular_and_improper_messages():
    with pytest.raises(ValueError, match=r"clamped u: covariance is not positive definite"):
        G.to_canonical(G.point_mass([1.0, 2.0]), name="clamped u")
    with pytest.raises(ValueError, match=r"mu_10: precision .*improper"):
        G.to_moment(G.diffuse(2), name="mu_10")
    precs = np.stack([np.eye(2), np.eye(2), np.zeros((2, 2))])
    batch = G.CanonicalGaussian(np.zeros((3, 2)), precs)
    with pytest.raises(ValueError, match=r"mu_10: .*at batch index \(2,\)"):
        G.to_moment(batch, name="mu_10")
    with pytest.raises(ValueError, match=r"mu_10: precision .*improper message has no normal"):
        G.log_normalizer(G.diffuse(2), name="mu_10")


def test_operations_reject_wrong_shapes_and_dims():
    g = random_moment(np.random.default_rng(14), 3)
    with pytest.raises(ValueError, match=r"affine: A has shape \(2, 2\)"):
        G.affine(g, np.eye(2))
    with pytest.raises(ValueError, match=r"affine_backward: A has shape"):
        G.affine_backward(G.diffuse(2), np.eye(3))
    with pytest.raises(ValueError, match=r"marginal of s_1: dims \[3\] out of range"):
        G.marginal(g, [3], name="s_1")
    with pytest.raises(ValueError, match=r"condition of s_1: value has shape"):
        G.condition(g, [0, 1], [1.0], name="s_1")
    with pytest.raises(ValueError, match=r"condition of s_1: covariance of the observed"):
        G.condition(G.point_mass([0.0, 1.0]), [0], [1.0], name="s_1")
    with pytest.raises(ValueError, match=r"product: message 1 has dimension 2"):
        G.product(G.diffuse(3), G.diffuse(2))
    with pytest.raises(ValueError, match=r"product: message 1 is a MomentGaussian"):
        G.product(G.diffuse(3), g)
    with pytest.raises(ValueError, match=r"logpdf of y: x has shape"):
        G.logpdf(g, [1.0], name="y")


def test_as_forms_pass_through():
    c = random_canonical(np.random.default_rng(15), 2)
    assert G.as_canonical(c) is c
    m = G.as_moment(c)
    assert G.as_moment(m) is m
    np.testing.assert_allclose(G.as_canonical(m).prec, c.prec, rtol=1e-10)
    P = random_psd(np.random.default_rng(0), 3, 1)
    assert np.linalg.matrix_rank(P) == 1


def test_messages_doc_snippets_run(capsys):
    """docs/concepts/messages.md: every python block runs, in order, as one script."""
    import pathlib
    import re

    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "concepts" / "messages.md"
    code = "\n".join(re.findall(r"```python\n(.*?)```", doc.read_text(), re.S))
    exec(compile(code, str(doc), "exec"), {})
    out = capsys.readouterr().out
    assert "sigma^2 = 1e+06: max |prec - exact| = 1.0e-06" in out
    assert "goal prior on y (cov): covariance is not positive semi-definite" in out
