"""Nonlinear factors on fgraph.core against independent oracles: filterpy 2.0's EKF, UKF and
CKF, GTSAM's batch MAP (Levenberg–Marquardt) for the iterated extended smoother, Monte Carlo
for sigma-point moments, the exact linear-Gaussian rules for a linear f; named errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fgraph import (
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    forward_backward_schedule,
    forward_schedule,
)
from fgraph.core import compile
from fgraph.core import messages as M
from fgraph.core.rules.nonlinear import linearized
from fgraph.factors.nonlinear import Nonlinear
from fgraph_models import range_bearing as rb

N = 8
M0 = np.array([0.5, -0.3, 5.5, 0.3])
P0 = np.diag([1.0, 1.0, 0.5, 0.5])
R = np.diag([0.5 ** 2, 0.02 ** 2])
STATION = np.array(rb.BASE_STATION)


@pytest.fixture(scope="module")
def data():
    return rb.simulate(N, np.random.default_rng(3), R=R)


def hx(x):
    d = x[:2] - STATION
    return np.array([np.hypot(d[0], d[1]), np.arctan2(d[1], d[0])])


def H_jac(x):
    d = x[:2] - STATION
    r2 = d @ d
    r = np.sqrt(r2)
    return np.array([[d[0] / r, d[1] / r, 0, 0], [-d[1] / r2, d[0] / r2, 0, 0]])


def _filterpy(kind, Y, alpha=0.5, beta=2.0, kappa=0.0):
    from filterpy.kalman import (
        CubatureKalmanFilter,
        ExtendedKalmanFilter,
        MerweScaledSigmaPoints,
        UnscentedKalmanFilter,
        spherical_radial_sigmas,
    )

    F, Q = rb.cv_model()

    def fx(x, dt):
        return F @ x

    if kind == "linearize":
        kf = ExtendedKalmanFilter(4, 2)
        kf.F, kf.Q = F, Q
    elif kind == "unscented":
        kf = UnscentedKalmanFilter(4, 2, 0.1, hx, fx, MerweScaledSigmaPoints(4, alpha, beta, kappa))
        kf.Q = Q
    else:
        kf = CubatureKalmanFilter(4, 2, 0.1, hx, fx)
        kf.Q = Q
    kf.x, kf.P, kf.R = M0.copy(), P0.copy(), R.copy()
    ms, Ps = [], []
    for t in range(len(Y)):
        if t > 0:
            kf.predict()
        if kind == "linearize":
            kf.update(Y[t], H_jac, hx)
        else:
            # filterpy 2.0.0's UKF and CKF updates reuse the sigma points predict()
            # propagated through fx (they miss Q, and are zeros before the first predict);
            # redraw them from the predicted (x, P), as the textbook filters' updates do
            if kind == "unscented":
                kf.sigmas_f = kf.points_fn.sigma_points(kf.x, kf.P)
                kf.update(Y[t])
            else:  # filterpy's CKF keeps x and z as columns
                kf.x = kf.x.reshape(4, 1)
                kf.sigmas_f = spherical_radial_sigmas(kf.x, kf.P)
                kf.update(Y[t][:, None])
                kf.x = kf.x.ravel()
        ms.append(kf.x.copy())
        Ps.append(kf.P.copy())
    return np.array(ms), np.array(Ps)


@pytest.mark.parametrize("method", ["linearize", "unscented", "cubature"])
def test_filters_equal_filterpy(data, method):
    _, Y = data
    m, P = rb.filter(Y, M0, P0, R, method=method, alpha=0.5, eager=True)
    m_ref, P_ref = _filterpy(method, Y, alpha=0.5)
    np.testing.assert_allclose(m, m_ref, rtol=1e-8, atol=1e-8 * np.abs(m_ref).max())
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-8 * np.abs(P_ref).max())


def test_jit_equals_eager(data):
    _, Y = data
    a = rb.filter(Y, M0, P0, R, method="unscented", alpha=0.5)
    b = rb.filter(Y, M0, P0, R, method="unscented", alpha=0.5, eager=True)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-12)


def _map_objective(X, Y):
    F, Q = rb.cv_model()
    Qi, Ri, P0i = (jnp.asarray(np.linalg.inv(A)) for A in (Q, R, P0))
    r0 = X[0] - M0
    J = 0.5 * r0 @ P0i @ r0
    dx = X[1:] - X[:-1] @ F.T
    J = J + 0.5 * jnp.sum((dx @ Qi) * dx)
    res = jax.vmap(rb.range_bearing)(X) - Y
    res = res.at[:, 1].set(jnp.pi - jnp.mod(jnp.pi - res[:, 1], 2 * jnp.pi))
    return J + 0.5 * jnp.sum((res @ Ri) * res)


def _gtsam_map(Y, X_init):
    gtsam = pytest.importorskip("gtsam")
    F, Q = rb.cv_model()
    graph = gtsam.NonlinearFactorGraph()
    keys = [gtsam.symbol("x", t) for t in range(len(Y))]

    def prior_err(this, values, H):
        if H is not None:
            H[0] = np.eye(4)
        return values.atVector(this.keys()[0]) - M0

    def trans_err(this, values, H):
        a, b = values.atVector(this.keys()[0]), values.atVector(this.keys()[1])
        if H is not None:
            H[0] = -F
            H[1] = np.eye(4)
        return b - F @ a

    def obs_err(t):
        def err(this, values, H):
            x = values.atVector(this.keys()[0])
            r = hx(x) - Y[t]
            r[1] = np.pi - np.mod(np.pi - r[1], 2 * np.pi)
            if H is not None:
                H[0] = H_jac(x)
            return r
        return err

    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(P0), [keys[0]], prior_err))
    for t in range(len(Y)):
        if t > 0:
            graph.add(gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(Q),
                                         [keys[t - 1], keys[t]], trans_err))
        graph.add(gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(R), [keys[t]],
                                     obs_err(t)))
    init = gtsam.Values()
    for t, k in enumerate(keys):
        init.insert(k, np.asarray(X_init[t], float))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    params.setMaxIterations(200)
    out = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()
    return np.array([out.atVector(k) for k in keys])


def test_iterated_extended_smoother_is_gtsam_map(data):
    _, Y = data
    m_eks, _ = rb.smooth(Y, M0, P0, R, eager=True)
    m, _, iters = rb.iterated_smooth(Y, M0, P0, R, max_iter=50, tol=1e-11, eager=True)
    assert 1 < iters < 50
    ref = _gtsam_map(Y, m_eks)
    np.testing.assert_allclose(m, ref, rtol=0, atol=1e-6)
    grad = jax.grad(_map_objective)
    g_ours = np.abs(np.asarray(grad(jnp.asarray(m), jnp.asarray(Y)))).max()
    g_start = np.abs(np.asarray(grad(jnp.asarray(m_eks), jnp.asarray(Y)))).max()
    assert g_ours <= 1e-8 * g_start
    assert _map_objective(jnp.asarray(m), Y) <= _map_objective(jnp.asarray(m_eks), Y)


def _lin(method, fn, mean, cov, **kw):
    p = {"noise_cov": jnp.zeros((fn(jnp.zeros(mean.shape[0])).shape[0],) * 2)[..., None]}
    g = M.Moment(jnp.asarray(mean)[:, None], jnp.asarray(cov)[..., None])
    lin = linearized(p, [g], fn, method, kw.get("alpha", 1.0), kw.get("beta", 0.0),
                     kw.get("kappa", 0.0), None)
    A, b, om = (np.asarray(x)[..., 0] for x in (lin["matrices"][0], lin["offset"],
                                                lin["noise_cov"]))
    y_hat = A @ mean + b
    S = A @ cov @ A.T + om
    C = cov @ A.T
    return y_hat, S, C


def test_cubature_moments_against_monte_carlo():
    """Cubature is exact for the mean and cross-covariance of a quadratic f; compared with
    2·10⁶ samples within 5 standard errors."""
    def fn(x):
        return jnp.stack([x[0] * x[1] + 0.5 * x[0], x[1] ** 2 - x[0]])

    mean, cov = np.array([0.4, -0.7]), np.array([[0.5, 0.2], [0.2, 0.3]])
    y_hat, _, C = _lin("cubature", fn, mean, cov)
    rng = np.random.default_rng(1)
    xs = rng.multivariate_normal(mean, cov, 2_000_000)
    ys = np.asarray(jax.vmap(fn)(jnp.asarray(xs)))
    se = ys.std(0) / np.sqrt(len(xs))
    assert np.all(np.abs(y_hat - ys.mean(0)) < 5 * se)
    cross = (xs - mean)[:, :, None] * (ys - ys.mean(0))[:, None, :]
    se_c = cross.std(0) / np.sqrt(len(xs))
    assert np.all(np.abs(C - cross.mean(0)) < 5 * se_c)


def test_unscented_moments_against_monte_carlo():
    """The unscented transform with n + λ = 3 (α = 1, κ = 2, β = 0) matches a scalar
    Gaussian's moments to the fourth, so a quadratic f's mean and variance are exact."""
    def fn(x):
        return jnp.stack([0.7 * x[0] ** 2 - x[0] + 0.2])

    mean, cov = np.array([0.3]), np.array([[0.8]])
    y_hat, S, _ = _lin("unscented", fn, mean, cov, alpha=1.0, beta=0.0, kappa=2.0)
    rng = np.random.default_rng(2)
    xs = rng.normal(mean[0], np.sqrt(cov[0, 0]), 4_000_000)[:, None]
    ys = np.asarray(jax.vmap(fn)(jnp.asarray(xs)))[:, 0]
    n = len(ys)
    assert abs(y_hat[0] - ys.mean()) < 5 * ys.std() / np.sqrt(n)
    var_se = np.sqrt(np.var((ys - ys.mean()) ** 2) / n)
    assert abs(S[0, 0] - ys.var()) < 5 * var_se


def _linear_chain(n_steps, nonlinear_method=None):
    F, Q = rb.cv_model()
    C = np.array([[1.0, 0.2, 0.0, 0.0], [0.0, 1.0, 0.3, 0.0]])
    d = np.array([0.5, -1.0])
    g = FactorGraph("lin")
    xs = [GaussianVariable(f"x{t}", 4) for t in range(n_steps)]
    g.add(GaussianPrior("prior", xs[0], M0, P0))
    for t in range(n_steps):
        if t:
            g.add(LinearGaussian(f"trans{t}", xs[t], [xs[t - 1]], [F], Q))
        y = GaussianVariable(f"y{t}", 2)
        if nonlinear_method is None:
            g.add(LinearGaussian(f"obs{t}", y, [xs[t]], [C], R, offset=d))
        else:
            g.add(Nonlinear(f"obs{t}", y, [xs[t]], lambda x: jnp.asarray(C) @ x + d, R,
                            nonlinear_method, alpha=0.7))
        g.add(Evidence(f"y{t}=", y, np.array([1.0 + t, 0.5 * t])))
    return g, [x.name for x in xs]


@pytest.mark.parametrize("method", ["linearize", "unscented", "cubature"])
def test_linear_f_reproduces_linear_gaussian_rules(method):
    g_ref, chain = _linear_chain(4)
    g, _ = _linear_chain(4, method)
    ref = compile(g_ref, forward_backward_schedule(g_ref, chain)).run_eager()
    out = compile(g, forward_backward_schedule(g, chain)).run_eager()
    for v in chain:
        a, b = out.belief(v), ref.belief(v)
        np.testing.assert_allclose(a.mean, b.mean, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-10, atol=1e-10)


def _bearing_graph(obs, wrap):
    g = FactorGraph("bearing")
    x = GaussianVariable("x", 2)
    y = GaussianVariable("y", 1)
    g.add(GaussianPrior("prior", x, np.array([-5.0, 0.05]), 0.01 * np.eye(2)))
    g.add(Nonlinear("obs", y, [x], lambda v: jnp.arctan2(v[1:2], v[0:1]), np.eye(1) * 1e-2,
                    wrap=[0] if wrap else None))
    g.add(Evidence("y=", y, np.array([obs])))
    return g


def test_wrap_takes_bearing_residuals_in_minus_pi_pi():
    """Prediction near π; an observation just past −π is the same as one just past π."""
    pi = np.pi
    a = compile(g := _bearing_graph(-pi + 0.01, True), forward_schedule(g, ["x"])).run_eager()
    b = compile(g := _bearing_graph(pi + 0.01, False), forward_schedule(g, ["x"])).run_eager()
    c = compile(g := _bearing_graph(pi + 0.01 + 2 * pi, True),
                forward_schedule(g, ["x"])).run_eager()
    np.testing.assert_allclose(a.belief("x").mean, b.belief("x").mean, rtol=1e-12)
    np.testing.assert_allclose(c.belief("x").mean, b.belief("x").mean, rtol=1e-12)
    naive = compile(g := _bearing_graph(-pi + 0.01, False), forward_schedule(g, ["x"])).run_eager()
    assert np.abs(naive.belief("x").mean - b.belief("x").mean).max() > 0.1


def test_non_differentiable_f_is_a_named_error():
    x, y = GaussianVariable("x", 2), GaussianVariable("y", 1)

    def host(v):
        return jax.pure_callback(lambda a: np.asarray(np.sin(a[:1])),
                                 jax.ShapeDtypeStruct((1,), jnp.float64), v)

    with pytest.raises(ValueError, match=r"factor 'obs'.*cannot differentiate f"):
        Nonlinear("obs", y, [x], host, np.eye(1))
    Nonlinear("obs", y, [x], host, np.eye(1), method="cubature")  # no derivative needed
    with pytest.raises(ValueError, match=r"factor 'obs'.*cannot be traced"):
        Nonlinear("obs", y, [x], lambda v: np.asarray(v)[:1], np.eye(1))
    with pytest.raises(ValueError, match=r"factor 'obs'.*shape \(1,\)"):
        Nonlinear("obs", y, [x], lambda v: v, np.eye(1))
    with pytest.raises(ValueError, match=r"factor 'obs'.*noise_cov"):
        Nonlinear("obs", y, [x], lambda v: v[:1], -np.eye(1))
    with pytest.raises(ValueError, match="method"):
        Nonlinear("obs", y, [x], lambda v: v[:1], np.eye(1), method="ekf")


def test_iterated_schedule_settles_and_reports_sweeps(data):
    _, Y = data
    m, _, it = rb.iterated_smooth(Y, M0, P0, R, method="cubature", max_iter=40, tol=1e-10,
                                  eager=True)
    assert it < 40
    m2, _, _ = rb.iterated_smooth(Y, M0, P0, R, method="cubature", max_iter=it + 5,
                                  tol=0.0, eager=True)
    np.testing.assert_allclose(m, m2, atol=1e-8)



@pytest.mark.parametrize("method", ["linearize", "unscented", "cubature"])
def test_clamped_second_input_enters_f_as_a_constant(method):
    """A linear f of (x, u) with u observed equals the linear-Gaussian factor (α = 0.5: the
    default α = 1e-3 weighs the centre point by about −10⁶ and loses about 6 digits)."""
    Cx, Du = np.array([[1.0, 0.5], [0.0, 2.0]]), np.array([[0.3], [-1.0]])

    def graph(nonlinear):
        g = FactorGraph("two")
        x, u, y = (GaussianVariable("x", 2), GaussianVariable("u", 1), GaussianVariable("y", 2))
        g.add(GaussianPrior("prior", x, np.array([0.2, -0.4]), np.diag([0.5, 0.3])))
        g.add(Evidence("u=", u, np.array([0.7])), Evidence("y=", y, np.array([0.4, 1.1])))
        if nonlinear:
            g.add(Nonlinear("obs", y, [x, u], lambda a, b: jnp.asarray(Cx) @ a
                            + jnp.asarray(Du) @ b, np.eye(2) * 0.2, method, alpha=0.5))
        else:
            g.add(LinearGaussian("obs", y, [x, u], [Cx, Du], np.eye(2) * 0.2))
        return g

    beliefs = []
    for nl in (True, False):
        g = graph(nl)
        beliefs.append(compile(g, forward_schedule(g, ["x"])).run_eager().belief("x"))
    np.testing.assert_allclose(beliefs[0].mean, beliefs[1].mean, rtol=1e-10)
    np.testing.assert_allclose(beliefs[0].cov, beliefs[1].cov, rtol=1e-10)
