"""The closed-form EFE (eq. efe) against a Monte Carlo estimate of its defining expectation."""

import numpy as np
import pytest

from fgraph_models.isac import IsacConfig, efe_steps, k_index, plan
from tests.models.isac.helpers import CountingCkm, random_belief, random_desired

CFG = IsacConfig()


def _log_normal(x, mean, cov):
    d = x.shape[-1]
    diff = x - mean
    sol = np.linalg.solve(cov, diff[..., None])[..., 0]
    return -0.5 * (d * np.log(2 * np.pi) + np.linalg.slogdet(cov)[1] + (diff * sol).sum(-1))


def _monte_carlo_efe(rng, mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var, config, n):
    """Sample q_t = q(s_t) Π q(u) q(k) p(s'|s,u) p(y|s',k) and average the log-ratio of eq. efe.

    Returns per-step sample means and standard errors.
    """
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    Qg_inv, R_inv = np.linalg.inv(config.Q_goal()), np.linalg.inv(config.R_goal())
    log_pk = config.log_prior_k()
    T = u_mean.shape[0]
    s = rng.multivariate_normal(mean, cov, size=n)
    steps = np.zeros((n, T))
    for j in range(T):
        u = rng.multivariate_normal(u_mean[j], u_cov[j], size=n)
        q_k = np.exp(log_q_k[j])
        idx = rng.choice(len(q_k), size=n, p=q_k / q_k.sum())
        s_next = s @ A.T + u @ B.T + rng.multivariate_normal(np.zeros(4), Q, size=n)
        obs_cov = ckm_var[j, idx][..., None] * np.eye(2)  # (n, 2, 2)
        y = s_next @ C.T + np.einsum("nde,ne->nd", np.linalg.cholesky(obs_cov),
                                     rng.standard_normal((n, 2)))
        log_trans = _log_normal(s_next, s @ A.T + u @ B.T, Q)
        log_obs = _log_normal(y, s_next @ C.T, obs_cov)
        log_q = _log_normal(u, u_mean[j], u_cov[j]) + log_q_k[j, idx] + log_trans + log_obs
        log_model = log_trans + log_obs  # P_g2
        log_goal = (_log_normal(u, np.zeros(2), R_inv) + _log_normal(y, desired[j], Qg_inv)
                    + log_pk[idx])
        steps[:, j] = log_q - log_model - log_goal
        s = s_next
    return steps.mean(0), steps.std(0, ddof=1) / np.sqrt(n), steps.sum(1)


@pytest.mark.parametrize("seed", [0, 1])
def test_efe_matches_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    p = plan(mean, cov, desired, CountingCkm(scale=2.0), CFG)
    q_max = np.exp(p.log_q_k_horizon).max(-1)
    assert q_max.min() < 0.9  # q(k) is spread: the sensing term is exercised
    n = 40_000
    mc_mean, mc_se, totals = _monte_carlo_efe(
        np.random.default_rng(1000 + seed), mean, cov, p.u_horizon, p.u_cov, p.log_q_k_horizon,
        desired, p.ckm_var, CFG, n)
    # 5 standard errors per step (T = 10 comparisons): a false alarm has probability ~6e-6
    assert np.all(np.abs(p.efe_steps - mc_mean) < 5 * mc_se), (p.efe_steps, mc_mean, mc_se)
    total_se = totals.std(ddof=1) / np.sqrt(n)
    assert abs(p.efe - totals.mean()) < 5 * total_se
    np.testing.assert_allclose(p.efe, p.efe_steps.sum(), rtol=1e-12)


def test_efe_for_decided_actions_and_baselines():
    """A one-hot q(k) (a decided k) and another control give a different, still exact, EFE."""
    rng = np.random.default_rng(5)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    p = plan(mean, cov, desired, CountingCkm(scale=2.0), CFG)
    idx = k_index(p.k_horizon, CFG)
    one_hot = np.where(np.arange(8) == idx[:, None], 0.0, -np.inf)
    u_other = p.u_horizon + 0.5
    got = efe_steps(mean, cov, u_other, p.u_cov, one_hot, desired, p.ckm_var, CFG)
    mc_mean, mc_se, _ = _monte_carlo_efe(np.random.default_rng(9), mean, cov, u_other, p.u_cov,
                                          one_hot, desired, p.ckm_var, CFG, 40_000)
    assert np.all(np.abs(got - mc_mean) < 5 * mc_se)
    # the planned control minimises the expected cost given the same q(u) covariance
    base = efe_steps(mean, cov, p.u_horizon, p.u_cov, one_hot, desired, p.ckm_var, CFG)
    assert base.sum() < got.sum()


def test_k_outside_support_is_named():
    with pytest.raises(ValueError, match="k=75 is not in K"):
        k_index(np.array([50, 75]), CFG)


def test_efe_bad_shapes_are_named():
    rng = np.random.default_rng(0)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    p = plan(mean, cov, desired, CountingCkm(), CFG)
    args = [mean, cov, p.u_horizon, p.u_cov, p.log_q_k_horizon, desired, p.ckm_var, CFG]
    for i, name in ((3, "u_cov"), (4, "log_q_k"), (5, "desired"), (6, "ckm_var")):
        bad = list(args)
        bad[i] = bad[i][..., :1]
        with pytest.raises(ValueError, match=name):
            efe_steps(*bad)
    bad = list(args)
    bad[4] = np.full_like(p.log_q_k_horizon, 0.5)
    with pytest.raises(ValueError, match="log_q_k must be normalised"):
        efe_steps(*bad)


@pytest.mark.parametrize("T", [1, 7, 20])
def test_open_loop_functionals_equal_the_recursion(T):
    """C m̄ and C P̄ Cᵀ of the open-loop chain from its linear functions (the compiled
    kernel's form) equal the recursion m ← A m + B m^u, P ← A P Aᵀ + Q + B P^u Bᵀ."""
    from fgraph_models.isac.model.efe import open_loop

    cfg = IsacConfig()
    rng = np.random.default_rng(T)
    m, X = rng.standard_normal(4), rng.standard_normal((4, 4))
    P = X @ X.T + 0.1 * np.eye(4)
    um = rng.standard_normal((T, 2))
    Y = rng.standard_normal((T, 2, 2))
    uc = Y @ Y.swapaxes(-1, -2) + 0.1 * np.eye(2)
    ol = open_loop(cfg, T)
    A, B, Q, C = cfg.A(), cfg.B(), cfg.Q(), cfg.C()
    m_r, P_r = m.copy(), P.copy()
    for j in range(T):
        m_r = A @ m_r + B @ um[j]
        P_r = A @ P_r @ A.T + Q + B @ uc[j] @ B.T
        pos = ol.F[j] @ m + sum(ol.H[j - i] @ um[i] for i in range(j + 1))
        pos_cov = (ol.F[j] @ P @ ol.F[j].T + ol.W[j]
                   + sum(ol.Hs[j, i] @ uc[i] @ ol.Hs[j, i].T for i in range(T)))
        np.testing.assert_allclose(pos, C @ m_r, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(pos_cov, C @ P_r @ C.T, rtol=1e-13, atol=1e-12)
    assert not ol.F.flags.writeable and not ol.W.flags.writeable
