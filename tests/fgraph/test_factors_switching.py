"""SwitchingGaussianObservation (the core's rules, run eagerly by ``factor.message``): the
backward message to the state, the per-k evidence, brute force, the callback."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph.categorical import Categorical, Support, gaussian_on_support
from fgraph.factors import SwitchingGaussianObservation
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.testing import assert_rule, check_rule_monte_carlo
from fgraph.variables import DiscreteVariable, GaussianVariable
from tests.fgraph.strategies import random_moment, random_spd

K_LABELS = (50, 100, 200, 400)
C_POS = np.hstack([np.eye(2), np.zeros((2, 2))])


def _table(labels):
    k = np.asarray(labels, dtype=float)
    base = np.array([[2.0, 0.4], [0.4, 1.0]])
    return base[None] * (100.0 / k)[:, None, None] + 0.05 * np.eye(2)


def _factor(nullspace_variance=None, calls=None):
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support(K_LABELS))

    def ckm(labels):
        if calls is not None:
            calls.append(np.asarray(labels))
        return _table(labels)

    f = SwitchingGaussianObservation("obs", y, s, k, C_POS, ckm, nullspace_variance)
    return f, y, s, k


def test_callback_is_called_once_with_all_labels():
    calls = []
    _factor(calls=calls)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0], K_LABELS)


def test_message_to_state_is_the_papers_backward_message():
    """⑤: N(s; [y_des; 0], diag(Σ_k w_k Λ_k, σ² I)), Λ_k = Q_goal⁻¹ + Σ(k), w ∝ p_k."""
    sigma2 = 1e6
    f, _y, _s, k = _factor(nullspace_variance=sigma2)
    y_des = np.array([3.0, -1.0])
    Q_goal = np.diag([0.5, 0.5])
    goal = MomentGaussian(y_des, np.linalg.inv(Q_goal))
    prior_k = gaussian_on_support(k.support, 0.0, 1e-5)
    w = prior_k.probs()
    lam_bar = np.einsum("k,kij->ij", w, np.linalg.inv(Q_goal) + _table(K_LABELS))
    P = np.zeros((4, 4))
    P[:2, :2] = lam_bar
    P[2:, 2:] = sigma2 * np.eye(2)
    expected = MomentGaussian(np.concatenate([y_des, [0.0, 0.0]]), P)
    assert_rule(f, "s", {"y": goal, "k": prior_k}, expected, rtol=1e-9, atol=1e-9)


def test_message_to_state_has_exact_zero_precision_on_the_nullspace():
    f, _y, _s, k = _factor()
    goal = random_moment(np.random.default_rng(0), 2)
    msg = f.message("s", {"y": goal, "k": gaussian_on_support(k.support, 0.0, 1e-4)})
    assert isinstance(msg, CanonicalGaussian)
    assert np.all(msg.prec[2:, :] == 0.0) and np.all(msg.prec[:, 2:] == 0.0)
    assert np.all(msg.eta[2:] == 0.0)
    # and it is the limit of the growing nullspace variance
    for s2 in (1e4, 1e8):
        f2, *_ = _factor(nullspace_variance=s2)
        approx = f2.message("s", {"y": goal, "k": gaussian_on_support(k.support, 0.0, 1e-4)})
        assert np.abs(approx.prec - msg.prec).max() <= 1.01 / s2


def test_message_to_state_is_the_moment_matched_mixture_against_monte_carlo():
    """The mixture Σ_k w_k N(Cs; m_y, Λ_k) = E_{y, k}[N(y; Cs, Σ_k)], moment-matched in
    observation space: N(Cs; m_y, Σ_k w_k Λ_k); its covariance against sampling of z = y + e."""
    rng = np.random.default_rng(1)
    f, _y, _s, k = _factor()
    gy = random_moment(rng, 2)
    mk = Categorical(k.support, np.log([0.1, 0.2, 0.3, 0.4]))
    lam = gy.cov + _table(K_LABELS)
    col = f.message("s", {"y": gy, "k": mk})
    z_cov = np.linalg.inv(col.prec[:2, :2])
    np.testing.assert_allclose(z_cov, np.einsum("k,kij->ij", mk.probs(), lam), atol=1e-12)
    np.testing.assert_allclose(z_cov @ col.eta[:2], gy.mean, atol=1e-12)
    n = 200_000
    ks = rng.choice(4, size=n, p=mk.probs())
    z = (gy.mean + rng.standard_normal((n, 2)) @ np.linalg.cholesky(gy.cov).T
         + (np.linalg.cholesky(_table(K_LABELS))[ks] @ rng.standard_normal((n, 2, 1)))[..., 0])
    emp = np.cov(z.T)
    se = np.sqrt((np.diag(z_cov)[:, None] * np.diag(z_cov)[None, :] + z_cov**2) / n)
    assert np.all(np.abs(emp - z_cov) < 6 * se)


def test_message_to_k_is_the_per_k_evidence_and_matches_monte_carlo():
    """⑧: log N(C m_s; m_y, P_y + Σ(k) + C P_s Cᵀ)."""
    rng = np.random.default_rng(2)
    f, _y, _s, k = _factor()
    gy, gs = random_moment(rng, 2), random_moment(rng, 4)
    V = gy.cov + _table(K_LABELS) + C_POS @ gs.cov @ C_POS.T
    r = C_POS @ gs.mean - gy.mean
    log_p = [-0.5 * (r @ np.linalg.solve(Vk, r) + np.linalg.slogdet(2 * np.pi * Vk)[1])
             for Vk in V]
    assert_rule(f, "k", {"y": gy, "s": gs}, Categorical(k.support, np.array(log_p)))
    check_rule_monte_carlo(f, "k", {"y": gy, "s": gs}, n_samples=200_000, seed=3)


def test_message_to_y_is_the_collapsed_mixture_and_matches_sampling():
    rng = np.random.default_rng(4)
    f, _y, _s, k = _factor()
    gs = random_moment(rng, 4)
    mk = Categorical(k.support, np.log([0.4, 0.3, 0.2, 0.1]))
    cov = C_POS @ gs.cov @ C_POS.T + np.einsum("k,kij->ij", mk.probs(), _table(K_LABELS))
    col = assert_rule(f, "y", {"s": gs, "k": mk}, MomentGaussian(C_POS @ gs.mean, cov))
    n = 200_000
    xs = gs.mean + rng.standard_normal((n, 4)) @ np.linalg.cholesky(gs.cov).T
    ks = rng.choice(4, size=n, p=mk.probs())
    chol = np.linalg.cholesky(_table(K_LABELS))[ks]
    ys = xs @ C_POS.T + (chol @ rng.standard_normal((n, 2, 1)))[..., 0]
    se = ys.std(0) / np.sqrt(n)
    assert np.all(np.abs(ys.mean(0) - col.mean) < 5 * se)
    emp = np.cov(ys.T)
    se_cov = np.sqrt((np.diag(col.cov)[:, None] * np.diag(col.cov)[None, :]
                      + col.cov**2) / n)
    assert np.all(np.abs(emp - col.cov) < 6 * se_cov)


def test_batched_equals_looped():
    rng = np.random.default_rng(5)
    f, _y, _s, k = _factor()
    gy, gs = random_moment(rng, 2, (3,)), random_moment(rng, 4, (3,))
    mk = Categorical(k.support, rng.standard_normal((3, 4)))
    to_k = f.message("k", {"y": gy, "s": gs})
    to_s = f.message("s", {"y": gy, "k": mk})
    for i in range(3):
        gyi, gsi = MomentGaussian(gy.mean[i], gy.cov[i]), MomentGaussian(gs.mean[i], gs.cov[i])
        mki = Categorical(k.support, mk.log_p[i])
        np.testing.assert_allclose(to_k.log_p[i], f.message("k", {"y": gyi, "s": gsi}).log_p,
                                   rtol=0, atol=1e-12)
        one = f.message("s", {"y": gyi, "k": mki})
        np.testing.assert_allclose(to_s.prec[i], one.prec, rtol=0, atol=1e-12)
        np.testing.assert_allclose(to_s.eta[i], one.eta, rtol=0, atol=1e-12)


def test_bad_callback_output_names_the_factor():
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support(K_LABELS))
    with pytest.raises(ValueError, match=r"factor 'obs3': covariance callback output.*K=4"):
        SwitchingGaussianObservation("obs3", y, s, k, C_POS, lambda labels: np.eye(2))
    with pytest.raises(ValueError, match=r"factor 'obs3': covariance callback output.*NaN"):
        SwitchingGaussianObservation("obs3", y, s, k, C_POS,
                                     lambda labels: np.full((4, 2, 2), np.nan))
    with pytest.raises(ValueError, match=r"factor 'obs3': C mapping 's' to 'y'"):
        SwitchingGaussianObservation("obs3", y, s, k, np.eye(2), _table(K_LABELS))
    with pytest.raises(ValueError, match=r"factor 'obs3': nullspace_variance"):
        SwitchingGaussianObservation("obs3", y, s, k, C_POS, _table(K_LABELS), -1.0)
    table = _table(K_LABELS)
    table[1] = -table[1]
    with pytest.raises(ValueError, match=r"factor 'obs3': covariance.*positive semi-definite"):
        SwitchingGaussianObservation("obs3", y, s, k, C_POS, table)


def test_table_instead_of_callback_and_random_spd_tables():
    rng = np.random.default_rng(6)
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support(K_LABELS))
    table = random_spd(rng, 2, (4,))
    f = SwitchingGaussianObservation("obs", y, s, k, C_POS, table)
    gy, gs = random_moment(rng, 2), random_moment(rng, 4)
    check_rule_monte_carlo(f, "k", {"y": gy, "s": gs}, n_samples=100_000, seed=7)


def _diagonal_pair(rng, batch, sigma2):
    """The same observation declared with diagonal Σₖ, once as diagonals, once dense."""
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support(K_LABELS))
    diag = rng.uniform(0.1, 2.0, (*batch, len(K_LABELS), 2))
    dense = np.zeros((*diag.shape, 2))
    dense[..., 0, 0], dense[..., 1, 1] = diag[..., 0], diag[..., 1]
    fd = SwitchingGaussianObservation("obs", y, s, k, C_POS, diag, sigma2, diagonal=True)
    ff = SwitchingGaussianObservation("obs", y, s, k, C_POS, dense, sigma2)
    return fd, ff, k


@pytest.mark.parametrize("batch", [(), (5,)])
@pytest.mark.parametrize("sigma2", [None, 1e4])
def test_diagonal_tables_give_the_dense_tables_messages(batch, sigma2):
    """``diagonal=True``: every rule gives exactly the messages of the dense table."""
    from fgraph.factors.evidence import one_hot

    rng = np.random.default_rng(len(batch))
    fd, ff, k = _diagonal_pair(rng, batch, sigma2)
    gy = MomentGaussian(rng.standard_normal((*batch, 2)), random_spd(rng, 2))
    gx = MomentGaussian(rng.standard_normal((*batch, 4)), random_spd(rng, 4, batch))
    msgs_k = [Categorical(k.support, rng.standard_normal((*batch, len(K_LABELS)))),
              one_hot(k, rng.integers(0, len(K_LABELS), batch))]
    for msg_k in msgs_k:
        a = fd.message("s", {"y": gy, "k": msg_k})
        b = ff.message("s", {"y": gy, "k": msg_k})
        np.testing.assert_array_equal(a.eta, b.eta)
        np.testing.assert_array_equal(a.prec, b.prec)
        a, b = fd.message("y", {"s": gx, "k": msg_k}), ff.message("y", {"s": gx, "k": msg_k})
        np.testing.assert_array_equal(a.cov, b.cov)
    a, b = fd.message("k", {"y": gy, "s": gx}), ff.message("k", {"y": gy, "s": gx})
    np.testing.assert_array_equal(a.log_p, b.log_p)
    values = {"y": rng.standard_normal((*batch, 2)), "s": rng.standard_normal((*batch, 4)),
              "k": rng.integers(0, len(K_LABELS), batch)}
    np.testing.assert_array_equal(fd.log_density(values), ff.log_density(values))
    # a new table of diagonals through a program's update path (unchecked)
    new = rng.uniform(0.1, 2.0, (*batch, len(K_LABELS), 2))
    p = fd.with_params(False, covariance=new)
    np.testing.assert_array_equal(p.table[..., 1, 1], new[..., 1])
    np.testing.assert_array_equal(p.table[..., 0, 1], 0.0)


def test_diagonal_tables_are_validated():
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support(K_LABELS))
    good = np.ones((len(K_LABELS), 2))
    for bad, match in ((-good, "negative"), (np.full_like(good, np.nan), "NaN|finite"),
                       (np.ones((len(K_LABELS), 3)), "shape|diagonals")):
        with pytest.raises(ValueError, match=match):
            SwitchingGaussianObservation("obs", y, s, k, C_POS, bad, diagonal=True)
