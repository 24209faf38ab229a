import numpy as np
import pytest

from fgraph_models.isac import IsacConfig


def test_paper_defaults():
    c = IsacConfig()
    assert c.horizon == 10 and c.dt == 0.1 and c.sigma_w == 0.01 and c.n_steps == 1000
    assert c.q_goal == ((0.5, 0.0), (0.0, 0.5)) and c.r_goal == ((0.1, 0.0), (0.0, 0.1))
    assert c.alpha == 1e-6 and c.subcarriers == tuple(range(50, 401, 50))
    assert c.sigma2 == 1e6 and c.sigma0_2 == 1e6 and c.ckm_at == "desired"
    assert hash(c) == hash(IsacConfig())


def test_matrices():
    c = IsacConfig(dt=0.2)
    A, B = c.A(), c.B()
    s, u = np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, -1.0])
    # constant-acceleration kinematics over one step
    np.testing.assert_allclose(A @ s + B @ u, [1 + 0.2 * 3 + 0.5 * 0.04 * 0.5,
                                               2 + 0.2 * 4 - 0.5 * 0.04, 3 + 0.1, 4 - 0.2])
    np.testing.assert_allclose(c.Q(), 1e-4 * np.eye(4))
    np.testing.assert_allclose(c.C() @ s, [1.0, 2.0])
    w = np.exp(c.log_prior_k())
    expected = np.exp(-0.5e-6 * np.arange(50, 401, 50) ** 2)
    np.testing.assert_allclose(w, expected / expected.sum())


def test_desired_trajectory_holds_at_end():
    c = IsacConfig()
    d = c.desired_positions()
    assert d.shape == (1001, 2)
    np.testing.assert_allclose(d[0], [-50, 0])
    np.testing.assert_allclose(d[500], [0, 0], atol=1e-12)
    np.testing.assert_allclose(d[1000], [50, 0])
    np.testing.assert_allclose(c.desired_position(1500), [50, 0])
    np.testing.assert_allclose(np.diff(d[:, 0]), 0.1)
    w = c.desired_window(np.array([0, 995]))
    assert w.shape == (2, 10, 2)
    np.testing.assert_allclose(w[0, 0], [-49.9, 0])
    np.testing.assert_allclose(w[1, -1], [50, 0])
    np.testing.assert_allclose(w[1, 4], [50, 0])


@pytest.mark.parametrize("field, value, match", [
    ("horizon", 0, "horizon"), ("dt", -1.0, "dt"), ("sigma2", -1.0, "sigma2"),
    ("sigma0_2", float("nan"), "sigma0_2"), ("q_goal", (1.0, -1.0), "q_goal"),
    ("subcarriers", (100, 50), "subcarriers"), ("ckm_at", "nowhere", "ckm_at"),
    ("initial_belief_cov", (1.0, 1.0, -1.0, 1.0), "initial_belief_cov"),
    ("initial_state", (0.0, 0.0), "initial_state"), ("alpha", -1.0, "alpha"),
])
def test_bad_fields_are_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        IsacConfig(**{field: value})


def test_exact_limit_and_full_matrices():
    c = IsacConfig(sigma2=None, sigma0_2=None, q_goal=[[1.0, 0.2], [0.2, 1.0]])
    assert c.sigma2 is None and c.sigma0_2 is None
    np.testing.assert_allclose(c.Q_goal(), [[1.0, 0.2], [0.2, 1.0]])
    _m, P = c.initial_belief()
    np.testing.assert_allclose(P, np.diag([1.0, 1.0, 0.1, 0.1]))
