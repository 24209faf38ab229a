"""Policies: AIF passes the plan through; baselines as documented."""

import numpy as np
import pytest

from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.policies import (
    METHODS,
    PlanRows,
    greedy_control,
    make_policy,
)
from fgraph_models.isac.sensors import RowStreams

CFG = IsacConfig()


def _plan(n=3):
    rng = np.random.default_rng(0)
    log_q = np.log(rng.dirichlet(np.ones(8), size=n))
    return PlanRows(u=rng.normal(size=(n, 2)), k=np.array([50, 200, 400])[:n], log_q_k=log_q)


def _streams(n, seed=0):
    return RowStreams([np.random.default_rng([seed, i]) for i in range(n)])


def test_aif_executes_the_plan():
    plan, mean = _plan(), np.zeros((3, 4))
    d = make_policy("aif").decide(plan, mean, np.zeros((3, 2)), _streams(3), CFG)
    np.testing.assert_array_equal(d.u, plan.u)
    np.testing.assert_array_equal(d.k, plan.k)
    assert d.follows_plan


def test_greedy_control_is_the_deadbeat_position_controller():
    rng = np.random.default_rng(1)
    mean, target = rng.normal(size=(5, 4)), rng.normal(size=(5, 2))
    u = greedy_control(mean, target, CFG)
    dt = CFG.dt
    by_hand = (target - mean[:, :2] - dt * mean[:, 2:]) / (0.5 * dt**2)
    np.testing.assert_allclose(u, by_hand, rtol=1e-12)
    A, B, C = CFG.A(), CFG.B(), CFG.C()
    np.testing.assert_allclose((mean @ A.T + u @ B.T) @ C.T, target, atol=1e-12)
    d = make_policy("aif_k_greedy_u").decide(_plan(), mean[:3], target[:3],
                                             _streams(3), CFG)
    np.testing.assert_allclose(d.u, by_hand[:3], rtol=1e-12)
    assert not d.follows_plan


def test_prior_k_draws_follow_p_k():
    n = 4000
    plan = PlanRows(u=np.zeros((n, 2)), k=np.full(n, 400), log_q_k=np.zeros((n, 8)))
    cfg = IsacConfig(alpha=2e-5)  # a non-flat prior: p_k from 0.97 to 0.20 (unnormalised)
    d = make_policy("prior_k_aif_u").decide(plan, np.zeros((n, 4)), np.zeros((n, 2)),
                                            _streams(n), cfg)
    p = np.exp(cfg.log_prior_k())
    counts = np.array([(d.k == k).sum() for k in cfg.subcarriers])
    se = np.sqrt(n * p * (1 - p))
    assert np.all(np.abs(counts - n * p) < 5 * se)
    np.testing.assert_allclose(np.exp(d.log_q_k[0]), p)
    np.testing.assert_array_equal(d.u, plan.u)


def test_prior_k_same_streams_same_draws():
    plan = _plan()
    pol = make_policy("prior_k_aif_u")
    a = pol.decide(plan, np.zeros((3, 4)), np.zeros((3, 2)), _streams(3, 5), CFG).k
    b = pol.decide(plan, np.zeros((3, 4)), np.zeros((3, 2)), _streams(3, 5), CFG).k
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("k", [50, 400, 150])
def test_fixed_k(k):
    plan = _plan()
    d = make_policy(f"fixed_k_{k}").decide(plan, np.zeros((3, 4)), np.zeros((3, 2)),
                                           _streams(3), CFG)
    np.testing.assert_array_equal(d.k, k)
    np.testing.assert_array_equal(d.u, plan.u)
    q = np.exp(d.log_q_k)
    np.testing.assert_array_equal(q[:, CFG.subcarriers.index(k)], 1.0)


def test_method_keys_and_bad_input():
    assert METHODS == ("aif", "prior_k_aif_u", "aif_k_greedy_u", "fixed_k_50", "fixed_k_400")
    for m in METHODS:
        assert make_policy(m).key == m
    with pytest.raises(ValueError, match="unknown method 'greedy'"):
        make_policy("greedy")
    with pytest.raises(ValueError, match="outside K"):
        make_policy("fixed_k_75").decide(_plan(), np.zeros((3, 4)), np.zeros((3, 2)),
                                         _streams(3), CFG)


def test_methods_come_from_the_registry_and_installed_plugins(tmp_path, monkeypatch):
    """An installed plugin (an entry point of ``fgraph_models.isac.methods``) is a method key
    like a built-in one; a key naming code is refused without ``allow_plugins`` and never
    imported by the check."""
    import sys

    from fgraph_models.isac.model.policies import FixedKPolicy, make_policy, method_problem

    (tmp_path / "myplug.py").write_text(
        "from fgraph_models.isac.model.policies import FixedKPolicy\n"
        "def make():\n    return FixedKPolicy(100)\n")
    info = tmp_path / "myplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[fgraph_models.isac.methods]\ncautious = myplug:make\n")
    assert "unknown method 'cautious'" in method_problem("cautious")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert method_problem("cautious") is None
    policy = make_policy("cautious")
    assert isinstance(policy, FixedKPolicy) and policy.k == 100
    before = set(sys.modules)
    assert "--allow-plugins" in method_problem("os:abort")
    assert method_problem("os:abort", allow_plugins=True) is None
    assert method_problem("nosuchpkg_xyz:make", allow_plugins=True) is None  # not imported
    assert "nosuchpkg_xyz" not in set(sys.modules) - before
    assert method_problem(["aif"]) is not None and method_problem("fixed_k_200") is None
