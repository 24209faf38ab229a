"""``infer`` against the literal transcription of eqs. kf_update_cov / kf_update_mean."""

import numpy as np
import pytest

from fgraph_models.isac import IsacConfig, infer
from fgraph_models.isac.model import reference as ref
from tests.models.isac.helpers import random_belief, random_spd

CFG = IsacConfig()


@pytest.mark.parametrize("seed", range(5))
def test_infer_matches_reference_batched(seed):
    rng = np.random.default_rng(seed)
    mean, cov = random_belief(rng, (5, 3))
    u = rng.normal(0, 1, (5, 3, 2))
    y = mean[..., :2] + rng.normal(0, 1, (5, 3, 2))
    obs_cov = random_spd(rng, (5, 3), 2, scale=0.5)
    got_m, got_P = infer(mean, cov, u, y, obs_cov, CFG)
    want_m, want_P = ref.infer_looped(mean, cov, u, y, obs_cov, CFG)
    np.testing.assert_allclose(got_m, want_m, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got_P, want_P, rtol=1e-9, atol=1e-14)
    assert np.array_equal(got_P, np.swapaxes(got_P, -1, -2))


def test_infer_against_joint_gaussian_conditioning():
    """Brute force: build the joint of (s_t, y_t) and condition on y_t."""
    rng = np.random.default_rng(3)
    mean, cov = random_belief(rng)
    u, y, S = rng.normal(size=2), rng.normal(size=2), random_spd(rng, (), 2)
    A, B, Q, C = CFG.A(), CFG.B(), CFG.Q(), CFG.C()
    mp, Pp = A @ mean + B @ u, A @ cov @ A.T + Q
    Syy = C @ Pp @ C.T + S
    m_cond = mp + Pp @ C.T @ np.linalg.solve(Syy, y - C @ mp)
    P_cond = Pp - Pp @ C.T @ np.linalg.solve(Syy, C @ Pp)
    got_m, got_P = infer(mean, cov, u, y, S, CFG)
    np.testing.assert_allclose(got_m, m_cond, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got_P, P_cond, rtol=1e-9, atol=1e-14)


def test_infer_bad_input_is_named():
    rng = np.random.default_rng(0)
    mean, cov = random_belief(rng)
    u, y, S = np.zeros(2), np.zeros(2), np.eye(2)
    with pytest.raises(ValueError, match="belief mean"):
        infer(mean[:2], cov, u, y, S, CFG)
    with pytest.raises(ValueError, match="belief cov"):
        infer(mean, -cov, u, y, S, CFG)
    with pytest.raises(ValueError, match="obs_cov"):
        infer(mean, cov, u, y, -S, CFG)
    with pytest.raises(ValueError, match="obs_cov"):
        infer(mean, cov, u, y, np.eye(3), CFG)
    with pytest.raises(ValueError, match=r"^y"):
        infer(mean, cov, u, np.array([np.nan, 0.0]), S, CFG)
    with pytest.raises(ValueError, match=r"^u"):
        infer(mean, cov, np.zeros(3), y, S, CFG)


def _spd_matrices(rng, n, d=4):
    X = rng.standard_normal((n, d, d))
    return X @ X.swapaxes(-1, -2) + 0.1 * np.eye(d)


def _verdict(fn):
    try:
        fn()
    except ValueError as exc:
        return str(exc)
    return None


def test_check_spd_verdicts_against_the_eigenvalues():
    """check_spd accepts exactly the finite, symmetric matrices whose smallest eigenvalue is
    >= 0 (PSD; > 0 when strict), and names the first failure."""
    from fgraph_models.isac.model.inference import check_spd

    rng = np.random.default_rng(11)
    good = _spd_matrices(rng, 50)
    singular = np.zeros((3, 4, 4))  # PSD, singular (point masses): accepted, not strict
    low_rank = rng.standard_normal((5, 4, 1))
    asym = good.copy()
    asym[7, 0, 1] += 1.0
    nan = good.copy()
    nan[3, 2, 2] = np.nan
    inf = good.copy()
    inf[1, 0, 0] = np.inf
    neg = good.copy()
    neg[9] = -neg[9]
    cases = [(good, None), (good[0], None), (singular, "definite"),
             (low_rank @ low_rank.swapaxes(-1, -2), "definite"), (asym, "not symmetric"),
             (nan, "NaN or inf"), (inf, "NaN or inf"), (neg, "not positive"),
             (np.broadcast_to(good[0], (6, 4, 4)), None)]
    for cov, failure in cases:
        for strict in (False, True):
            with np.errstate(invalid="ignore"):  # inf − inf in the symmetry test
                got = _verdict(lambda cov=cov, strict=strict: check_spd(cov, "c",
                                                                         strict=strict))
            if failure is None or (failure == "definite" and not strict):
                assert got is None, got
                eig = np.linalg.eigvalsh(cov)[..., 0].min()
                assert eig > 0 if strict else eig >= -1e-9 * np.abs(cov).max()
            elif failure == "definite":
                assert got.startswith("c is not positive definite"), got
            else:
                assert failure in got, got
    assert _verdict(lambda: check_spd(neg, "c")).startswith("c is not positive semi-definite")
