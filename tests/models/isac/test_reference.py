"""The oracle itself: the two transcriptions agree, and they match brute force."""

import numpy as np
import pytest

from fgraph_models.isac import IsacConfig
from fgraph_models.isac.model import reference as ref
from tests.models.isac.helpers import CountingCkm, random_belief, random_desired
from tests.models.isac.test_planning import _joint_gaussian_u

CFG = IsacConfig()


@pytest.mark.parametrize("seed", range(3))
def test_looped_and_batched_transcriptions_agree(seed):
    rng = np.random.default_rng(seed)
    mean, cov = random_belief(rng, (4,))
    desired = random_desired(rng, (4,))
    ckm = CountingCkm(scale=rng.uniform(0.3, 3.0))
    looped = ref.plan_looped(mean, cov, desired, ckm, CFG)
    batched = ref.plan_batched(mean, cov, desired, ckm, CFG)
    np.testing.assert_allclose(batched["u_horizon"], looped["u_horizon"], rtol=1e-8, atol=1e-12)
    assert np.array_equal(batched["k_horizon"], looped["k_horizon"])


def test_reference_control_is_the_joint_gaussian_marginal():
    rng = np.random.default_rng(11)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2], horizon=6)
    cfg = CFG.replace(horizon=6, sigma2=1e3, sigma0_2=1e3)
    out = ref.plan_one(mean, cov, desired, CountingCkm(), cfg)
    w = np.exp(cfg.log_prior_k())
    lam_bar = np.linalg.inv(cfg.Q_goal()) + np.einsum("k,tkd,de->tde", w, out["ckm_var"], np.eye(2))
    u = _joint_gaussian_u(mean, cov, desired, lam_bar, cfg)[0]
    assert np.abs(out["u"] - u).max() < 1e-9 * np.abs(u).max()


def test_sensing_evidence_against_monte_carlo():
    """μ⑧(k) = ∫∫ N(y; Cs, Σ_k) p_y(y) N(s; m^fuse, P^fuse) dy ds, estimated by sampling s:
    the ratios q(k)/q(k') of the transcription match within 5 standard errors."""
    rng = np.random.default_rng(3)
    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    out = ref.plan_one(mean, cov, desired, CountingCkm(scale=2.0), CFG)
    m, P = out["fuse_mean"][0], out["fuse_cov"][0]
    Qg_inv = np.linalg.inv(CFG.Q_goal())
    s = rng.multivariate_normal(m, P, size=200_000)
    log_w = CFG.log_prior_k()
    est, se = [], []
    for i in range(len(CFG.subcarriers)):
        S = Qg_inv + np.diag(out["ckm_var"][0, i])  # y integrated out in closed form
        d = s[:, :2] - desired[0]
        val = np.exp(-0.5 * np.einsum("nd,de,ne->n", d, np.linalg.inv(S), d)) / (
            2 * np.pi * np.sqrt(np.linalg.det(S)))
        est.append(np.exp(log_w[i]) * val.mean())
        se.append(np.exp(log_w[i]) * val.std(ddof=1) / np.sqrt(len(val)))
    est, se = np.array(est), np.array(se)
    q = np.exp(out["log_q_k"])
    assert q.max() < 0.9  # spread over K: the comparison is not trivial
    # the normalised q against the estimate, the normaliser taken from the estimate itself
    scale = est.sum() / q.sum()
    assert np.all(np.abs(q * scale - est) < 5 * se), (q * scale, est, se)
