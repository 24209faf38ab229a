"""LearnedGaussianObservation on fgraph.core: jax, numpy and torch callbacks inside compiled
programs against the closed-form Kalman update with the callback's (mean, covariance) at
the prior mean; named errors for NaN and non-PSD answers and for missing Jacobians."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from fgraph import Evidence, FactorGraph, GaussianPrior, GaussianVariable, Message, Schedule
from fgraph.core import NonFiniteMessage, compile
from fgraph.factors.learned import LearnedGaussianObservation

C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
M0 = np.array([[0.3, -0.2, 1.0], [1.5, 0.4, -1.0], [-0.7, 2.0, 0.5]])  # a batch of 3 priors
P0 = np.diag([0.4, 0.3, 0.2])
Y = np.array([0.9, -0.1])


def _cov(x):  # heteroscedastic: the noise grows with the distance from the origin
    r2 = x[..., 0] ** 2 + x[..., 1] ** 2
    return np.stack([np.stack([0.1 + 0.05 * r2, 0.02 + 0 * r2], -1),
                     np.stack([0.02 + 0 * r2, 0.2 + 0.02 * r2], -1)], -2)


def np_callback(x):
    return x @ C.T + 0.1, _cov(x)


def jax_callback(x):
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2
    cov = jnp.stack([jnp.stack([0.1 + 0.05 * r2, 0.02 + 0 * r2], -1),
                     jnp.stack([0.02 + 0 * r2, 0.2 + 0.02 * r2], -1)], -2)
    return x @ jnp.asarray(C).T + 0.1, cov


def torch_callback(x):
    import torch

    Ct = torch.tensor(C, dtype=x.dtype)
    return x @ Ct.T + 0.1, torch.from_numpy(_cov(x.numpy()))


def _graph(callback, kind, jacobian=None):
    g = FactorGraph("learned")
    x, y = GaussianVariable("x", 3), GaussianVariable("y", 2)
    g.add(GaussianPrior("prior", x, np.zeros(3), P0))
    g.add(LearnedGaussianObservation("obs", y, [x], callback, kind, jacobian))
    g.add(Evidence("y=", y, Y))
    return g


def _kalman(m0):
    """The update with R = Σ(m0) and the linear mean C x + 0.1."""
    R = _cov(m0)
    S = C @ P0 @ C.T + R
    K = P0 @ C.T @ np.linalg.inv(S)
    return m0 + K @ (Y - C @ m0 - 0.1), P0 - K @ S @ K.T


@pytest.mark.parametrize("kind", ["jax", "numpy", "torch"])
def test_callback_update_is_the_kalman_update_at_the_prior_mean(kind):
    if kind == "torch":
        pytest.importorskip("torch")
    cb = {"jax": jax_callback, "numpy": np_callback, "torch": torch_callback}[kind]
    g = _graph(cb, kind, None if kind == "jax" else [C])
    prog = compile(g, Schedule([Message("prior", "x"), Message("obs", "x")]))
    res = prog.run({"prior": {"mean": M0}})
    b = res.belief("x")
    for i in range(3):
        m, P = _kalman(M0[i])
        np.testing.assert_allclose(b.mean[i], m, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.broadcast_to(b.cov, (3, 3, 3))[i], P, rtol=1e-10,
                                   atol=1e-12)
    # toward y: the prediction N(C m + 0.1, C P Cᵀ + Σ(m))
    prog_y = compile(g, Schedule([Message("prior", "x"), Message("obs", "y")]))
    msg = prog_y.run({"prior": {"mean": M0}}).message("obs", "y")
    for i in range(3):
        np.testing.assert_allclose(msg.mean[i], C @ M0[i] + 0.1, rtol=1e-12)
        np.testing.assert_allclose(np.broadcast_to(msg.cov, (3, 2, 2))[i],
                                   C @ P0 @ C.T + _cov(M0[i]), rtol=1e-12)


def test_nan_and_non_psd_answers_name_the_factor_and_batch_element():
    def nan_cb(x):
        m, c = np_callback(x)
        m = m.copy()
        m[1, 0] = np.nan
        return m, c

    def non_psd_cb(x):
        m, c = np_callback(x)
        c = c.copy()
        c[2] = np.array([[1.0, 2.0], [2.0, 1.0]])
        return m, c

    for cb, elem in ((nan_cb, 1), (non_psd_cb, 2)):
        prog = compile(_graph(cb, "numpy", [C]), Schedule([Message("prior", "x"),
                                                           Message("obs", "x")]))
        with pytest.raises(NonFiniteMessage, match=rf"obs -> x .*batch element \({elem},\)"):
            prog.run({"prior": {"mean": M0}})


def test_numpy_callback_without_jacobian_sends_no_message_to_its_input():
    g = _graph(np_callback, "numpy")
    with pytest.raises(ValueError, match=r"factor 'obs'.*no rule toward 'x'"):
        compile(g, Schedule([Message("prior", "x"), Message("obs", "x")]))
    res = compile(g, Schedule([Message("prior", "x"), Message("obs", "y")])).run()
    np.testing.assert_allclose(res.message("obs", "y").mean, [0.1, 0.1], rtol=1e-12)


def test_bad_declarations_are_named_errors():
    x, y = GaussianVariable("x", 3), GaussianVariable("y", 2)
    with pytest.raises(ValueError, match="factor 'o': kind"):
        LearnedGaussianObservation("o", y, [x], np_callback, "tf")
    with pytest.raises(ValueError, match="factor 'o': jacobian for 'x'"):
        LearnedGaussianObservation("o", y, [x], np_callback, "numpy", [np.eye(3)])
