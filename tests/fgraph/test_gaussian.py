"""Gaussian messages, the public containers: conversions, density, bad input; and the core's
Gaussian rules and products on them against closed forms, a 2-D grid and the improper limit.

Grid integrals use the trapezoid rule on Gaussians whose mass lies well inside the grid;
for such integrands the rule converges exponentially, so 1e-8 tolerances are honest.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from scipy import integrate, stats

import fgraph.gaussian as G
from fgraph import (
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
)
from fgraph import compile as compile_schedule
from tests.fgraph.strategies import (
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


# --------------------------------------------------------------------------- containers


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
@given(moment_gaussians(), rngs)
def test_logpdf_matches_scipy(g, rng):
    x = rng.standard_normal((*g.batch_shape, g.dim))
    got = G.logpdf(g, x)
    for idx in np.ndindex(*g.batch_shape):
        ref = stats.multivariate_normal(g.mean[idx], g.cov[idx]).logpdf(x[idx])
        np.testing.assert_allclose(got[idx], ref, rtol=1e-10)

def test_batched_conversions_equal_looped():
    rng = np.random.default_rng(12)
    g, c = random_moment(rng, 3, (2, 3)), random_canonical(rng, 3, (2, 3))
    x = rng.standard_normal((2, 3, 3))
    to_c, to_m, lp = G.to_canonical(g), G.to_moment(c), G.logpdf(g, x)
    for idx in np.ndindex(2, 3):
        one = G.to_canonical(G.MomentGaussian(g.mean[idx], g.cov[idx]))
        np.testing.assert_allclose(to_c.prec[idx], one.prec, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(to_c.eta[idx], one.eta, rtol=1e-12, atol=1e-12)
        one = G.to_moment(G.CanonicalGaussian(c.eta[idx], c.prec[idx]))
        np.testing.assert_allclose(to_m.cov[idx], one.cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(to_m.mean[idx], one.mean, rtol=1e-12, atol=1e-12)
        one = G.logpdf(G.MomentGaussian(g.mean[idx], g.cov[idx]), x[idx])
        np.testing.assert_allclose(lp[idx], one, rtol=1e-12)
    assert G.diffuse(3, (2, 5)).batch_shape == (2, 5)
    np.testing.assert_array_equal(G.point_mass([1.0, 2.0]).cov, np.zeros((2, 2)))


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
    with pytest.raises(ValueError, match=r"logpdf of y: x has shape"):
        G.logpdf(random_moment(np.random.default_rng(14), 3), [1.0], name="y")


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


# --------------------------------------------------------------------------- the core's rules


def _lg_to_x(msg_y, A, b, S):
    """The core's LinearGaussian rule toward x, N(y; A x + b, S), for the message on y."""
    x, y = GaussianVariable("x", A.shape[1]), GaussianVariable("y", A.shape[0])
    return LinearGaussian("lg", y, [x], [A], S, offset=b, check=False).message("x", {"y": msg_y})


def _belief(*priors):
    """The core's product on x of the given GaussianPrior keyword sets (a compiled run)."""
    g = FactorGraph("product")
    x = GaussianVariable("x", 4)
    for i, kw in enumerate(priors):
        g.add(GaussianPrior(f"p{i}", x, **kw))
    sched = Schedule(tuple(Message(f"p{i}", "x") for i in range(len(priors))))
    return compile_schedule(g, sched).run_eager().belief("x")


def test_product_is_the_kalman_update():
    """prior × observation through C, by a compiled run: eqs. of the Kalman update."""
    rng = np.random.default_rng(7)
    d, m = 3, 2
    prior = random_moment(rng, d)
    C, R, y = rng.standard_normal((m, d)), random_spd(rng, m), rng.standard_normal(m)
    g = FactorGraph("kalman")
    xv, yv = GaussianVariable("x", d), GaussianVariable("y", m)
    g.add(GaussianPrior("prior", xv, prior.mean, prior.cov))
    g.add(LinearGaussian("obs", yv, [xv], [C], R))
    g.add(Evidence("y=", yv, y))
    sched = Schedule((Message("prior", "x"), Message("y=", "y"), Message("obs", "x")))
    post = compile_schedule(g, sched).run_eager().belief("x")
    Ri = np.linalg.inv(R)
    P = np.linalg.inv(np.linalg.inv(prior.cov) + C.T @ Ri @ C)
    mean = P @ (C.T @ Ri @ y + np.linalg.inv(prior.cov) @ prior.mean)
    np.testing.assert_allclose(post.cov, P, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(post.mean, mean, rtol=1e-8, atol=1e-10)


def test_product_against_2d_grid():
    rng = np.random.default_rng(4)
    a = random_moment(rng, 2, min_eig=0.3, max_eig=3.0)
    b = random_moment(rng, 2, min_eig=0.3, max_eig=3.0)
    t, X = grid_2d()
    _, mean, cov = grid_moments(t, X, G.logpdf(a, X) + G.logpdf(b, X))
    g = FactorGraph("product2")
    x = GaussianVariable("x", 2)
    g.add(GaussianPrior("a", x, a.mean, a.cov))
    g.add(GaussianPrior("b", x, b.mean, b.cov))
    sched = Schedule((Message("a", "x"), Message("b", "x")))
    post = compile_schedule(g, sched).run_eager().belief("x")
    np.testing.assert_allclose(mean, post.mean, atol=1e-8)
    np.testing.assert_allclose(cov, post.cov, atol=1e-8)


def test_pull_back_zero_noise_is_the_message_at_a_x_plus_b():
    """S = 0: the message is msg_y(A x + b) as a function of x, exactly."""
    rng = np.random.default_rng(1)
    msg = random_canonical(rng, 3, n_null=1)
    A, b = rng.standard_normal((3, 2)), rng.standard_normal(3)
    out = _lg_to_x(msg, A, b, np.zeros((3, 3)))
    xs = rng.standard_normal((5, 2))
    lhs = canonical_log_f(out, xs)
    rhs = canonical_log_f(msg, xs @ A.T + b)
    np.testing.assert_allclose(lhs - lhs[0], rhs - rhs[0], atol=1e-10)


def test_pull_back_singular_noise():
    """Rank-deficient noise S: exact against A^T (L^{-1} + S)^{-1} A for a proper message,
    and the limit of S + eps I (error ∝ eps) for an improper one."""
    rng = np.random.default_rng(17)
    u = rng.standard_normal((3, 1))
    S = u @ u.T  # rank 1
    A, b = rng.standard_normal((3, 2)), rng.standard_normal(3)
    msg = G.to_canonical(random_moment(rng, 3))
    out = _lg_to_x(msg, A, b, S)
    K = np.linalg.inv(np.linalg.inv(msg.prec) + S)
    m = np.linalg.solve(msg.prec, msg.eta)
    np.testing.assert_allclose(out.prec, A.T @ K @ A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.eta, A.T @ K @ (m - b), rtol=1e-9, atol=1e-12)
    improper = random_canonical(rng, 3, n_null=1)
    exact = _lg_to_x(improper, A, b, S)
    errs = []
    for eps in 1.0 / SIGMA2:
        approx = _lg_to_x(improper, A, b, S + eps * np.eye(3))
        errs.append(max(np.abs(approx.prec - exact.prec).max(),
                        np.abs(approx.eta - exact.eta).max()))
    _assert_converges_as_inverse_sigma2(errs)


def test_backward_recursion_through_a_transition():
    """P_bw = (A^T S^{-1} A)^{-1}, m_bw = P_bw A^T S^{-1} m_tot, S = P_tot + Q + B R^{-1} B^T:
    the pull-back through A with noise Q + B R^{-1} B^T (a control prior absorbed)."""
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    B = np.vstack([np.zeros((2, 2)), dt * np.eye(2)])
    Q, R = 1e-4 * np.eye(4), np.diag([0.1, 0.1])
    rng = np.random.default_rng(2)
    tot = random_moment(rng, 4)
    S = tot.cov + Q + B @ np.linalg.inv(R) @ B.T
    P_bw = np.linalg.inv(A.T @ np.linalg.inv(S) @ A)
    m_bw = P_bw @ A.T @ np.linalg.inv(S) @ tot.mean
    s, u, y = GaussianVariable("s", 4), GaussianVariable("u", 2), GaussianVariable("s1", 4)
    f = LinearGaussian("trans", y, [s, u], [A, B], Q)
    out = G.to_moment(f.message("s", {"s1": G.to_canonical(tot),
                                      "u": G.MomentGaussian(np.zeros(2), np.linalg.inv(R))}))
    np.testing.assert_allclose(out.cov, P_bw, rtol=1e-8)
    np.testing.assert_allclose(out.mean, m_bw, rtol=1e-8, atol=1e-12)


# --------------------------------------------------------------------------- improper limit

SIGMA2 = np.array([1e2, 1e4, 1e6, 1e8])


def _assert_converges_as_inverse_sigma2(errors):
    """errors[i] for SIGMA2[i] shrink by ~100x per 100x in sigma^2 (error ∝ 1/sigma^2)."""
    errors = np.asarray(errors)
    assert errors[0] > 0
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 50) & (ratios < 200)), ratios


def _diffuse_velocity(sigma2):
    """N(s; [m, 0], diag(Λ, σ² I2)) as GaussianPrior keywords; ``None``: the exact limit
    (zero precision on the velocity)."""
    Lam = np.array([[0.6, 0.1], [0.1, 0.4]])
    mean = np.array([1.0, -2.0, 0.0, 0.0])
    if sigma2 is None:
        prec = np.zeros((4, 4))
        prec[:2, :2] = np.linalg.inv(Lam)
        return {"mean": mean, "precision": prec}
    cov = np.zeros((4, 4))
    cov[:2, :2], cov[2:, 2:] = Lam, sigma2 * np.eye(2)
    return {"mean": mean, "cov": cov}


def test_improper_limit_product():
    rng = np.random.default_rng(10)
    bw = random_moment(rng, 4)
    other = {"mean": bw.mean, "cov": bw.cov}
    exact = _belief(_diffuse_velocity(None), other)
    errs = []
    for s2 in SIGMA2:
        approx = _belief(_diffuse_velocity(s2), other)
        errs.append(max(np.abs(approx.cov - exact.cov).max(),
                        np.abs(approx.mean - exact.mean).max()))
    _assert_converges_as_inverse_sigma2(errs)


def test_improper_limit_pull_back():
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    S = 1e-2 * np.eye(4)

    def msg(s2):
        kw = _diffuse_velocity(s2)
        if s2 is None:
            return G.CanonicalGaussian(kw["precision"] @ kw["mean"], kw["precision"])
        return G.to_canonical(G.MomentGaussian(kw["mean"], kw["cov"]))

    exact = _lg_to_x(msg(None), A, np.zeros(4), S)
    errs = []
    for s2 in SIGMA2:
        approx = _lg_to_x(msg(s2), A, np.zeros(4), S)
        errs.append(max(np.abs(approx.prec - exact.prec).max(),
                        np.abs(approx.eta - exact.eta).max()))
    _assert_converges_as_inverse_sigma2(errs)
    # and the exact message is exactly improper along the velocity after the transition
    assert np.linalg.matrix_rank(exact.prec) == 2
