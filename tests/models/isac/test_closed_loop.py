"""Closed loop: hand-checked 3-step bookkeeping, reproducibility, batched = per-run, errors."""

from types import SimpleNamespace

import numpy as np
import pytest

from fgraph_models.isac.model.ckm import AnalyticCkm
from fgraph_models.isac.model.closed_loop import RunSpec, run_streams, simulate
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.sensors.analytic import AnalyticSensor


class OffsetSensor:
    """y = true position + a fixed offset, Σ = I (deterministic, hand-checkable)."""

    def __init__(self, offset=(0.1, -0.2)):
        self.offset = np.asarray(offset)
        self.calls = 0

    def measure(self, positions, k, rng):
        self.calls += 1
        n = len(positions)
        return positions + self.offset, np.tile(np.eye(2), (n, 1, 1))


def constant_planner(u=(1.0, 0.0), k=100, efes=(1.0, 2.0, 3.0)):
    """A stub planner: constant (u, k), the EFE of call i is efes[i]."""
    calls = []

    def planner(mean, cov, desired, ckm, config):
        n = mean.shape[0]
        i = len(calls)
        calls.append((mean.copy(), desired.copy()))
        support = config.K()
        log_q = np.full((n, len(support)), -np.log(len(support)))
        T, nk = desired.shape[-2], len(support)
        return SimpleNamespace(
            u=np.tile(u, (n, 1)), k=np.full(n, k), log_q_k=log_q,
            efe=np.full(n, efes[i % len(efes)]), u_horizon=np.tile(u, (n, T, 1)),
            u_cov=np.tile(0.1 * np.eye(2), (n, T, 1, 1)),
            log_q_k_horizon=np.tile(log_q, (T, 1, 1)).swapaxes(0, 1),
            ckm_var=np.ones((n, T, nk, 2)))

    planner.calls = calls
    return planner


def test_three_step_bookkeeping_by_hand():
    cfg = IsacConfig(sigma_w=1e-12, n_steps=3)  # process noise negligible at this precision
    planner = constant_planner()
    res = simulate([RunSpec(0, "aif", 2)], cfg, OffsetSensor(), ckm=None, planner=planner)
    # s_0 = (-50, 0, 1, 0), u = (1, 0), Δt = 0.1: x_{t+1} = x_t + 0.1 v_t + 0.005, v += 0.1
    # x = -49.895, -49.78, -49.655; y^des = -49.9, -49.8, -49.7; y = x + (0.1, -0.2)
    dx = np.array([0.105, 0.12, 0.145])
    j_est = 0.5 * 0.5 * (dx**2 + 0.2**2).sum()
    j_ctrl = 3 * 0.5 * 0.1 * 1.0
    j_sens = 3 * 0.5 * 1e-6 * 100**2
    np.testing.assert_allclose(res.costs["J_est"], [j_est], rtol=1e-9)
    np.testing.assert_allclose(res.costs["J_ctrl"], [j_ctrl], rtol=1e-12)
    np.testing.assert_allclose(res.costs["J_sens"], [j_sens], rtol=1e-12)
    np.testing.assert_allclose(res.costs["J"], [j_est + j_ctrl + j_sens], rtol=1e-9)
    np.testing.assert_allclose(res.costs["efe"], [2.0], rtol=1e-12)
    assert res.records()[0]["J_est"] == pytest.approx(0.0416125, rel=1e-9)
    # the planner saw the windows y^des_{t+1 … t+T} for t = 0, 1, 2
    for t, (_, desired) in enumerate(planner.calls):
        np.testing.assert_allclose(desired, cfg.desired_window(t, 2))


def test_true_state_uses_the_run_process_stream():
    cfg = IsacConfig(n_steps=4)
    res = simulate([RunSpec(3, "aif", 1)], cfg, OffsetSensor(), None,
                   planner=constant_planner(u=(0.5, -0.5)), record=True)
    process = run_streams(3)[0]
    s = np.array(cfg.initial_state)
    for t in range(4):
        s = cfg.A() @ s + cfg.B() @ np.array([0.5, -0.5]) + cfg.sigma_w * process.standard_normal(4)
        np.testing.assert_allclose(res.states[0, t + 1], s, rtol=1e-13)
    np.testing.assert_allclose(res.observations[0], res.states[0, 1:, :2] + [0.1, -0.2])
    assert res.k.shape == (1, 4) and res.u.shape == (1, 4, 2)


@pytest.fixture(scope="module")
def analytic():
    cfg = IsacConfig()
    sensor = AnalyticSensor(subcarriers=cfg.subcarriers)
    return cfg, sensor, AnalyticCkm(sensor)


RUNS = [RunSpec(0, "aif", 3), RunSpec(1, "prior_k_aif_u", 5), RunSpec(0, "aif_k_greedy_u", 3),
        RunSpec(2, "fixed_k_50", 1), RunSpec(1, "fixed_k_400", 5), RunSpec(1, "aif", 5)]


def test_batched_loop_equals_per_run_loop(analytic):
    cfg, sensor, ckm = analytic
    batched = simulate(RUNS, cfg, sensor, ckm, n_steps=12)
    for i, run in enumerate(RUNS):
        alone = simulate([run], cfg, sensor, ckm, n_steps=12)
        for key, vals in alone.costs.items():
            np.testing.assert_allclose(batched.costs[key][i], vals[0], rtol=1e-11, err_msg=key)


def test_same_seed_same_numbers_other_seed_other_numbers(analytic):
    cfg, sensor, ckm = analytic
    a = simulate(RUNS, cfg, sensor, ckm, n_steps=8, record=True)
    b = simulate(RUNS, cfg, sensor, ckm, n_steps=8, record=True)
    for key in a.costs:
        np.testing.assert_array_equal(a.costs[key], b.costs[key])
    np.testing.assert_array_equal(a.states, b.states)
    c = simulate([RunSpec(9, "aif", 3)], cfg, sensor, ckm, n_steps=8)
    assert c.costs["J_est"][0] != a.costs["J_est"][0]


def test_one_plan_call_per_horizon_group_and_one_sensor_call_per_step(analytic):
    cfg = IsacConfig(n_steps=5)
    planner, sensor = constant_planner(), OffsetSensor()
    runs = [RunSpec(s, m, h) for s in range(2) for m in ("aif", "fixed_k_400") for h in (1, 4)]
    simulate(runs, cfg, sensor, None, planner=planner)
    assert len(planner.calls) == 5 * 2
    assert sorted({c[0].shape[0] for c in planner.calls}) == [4]
    assert sensor.calls == 5


def test_recorded_run_follows_the_reference(analytic):
    cfg, sensor, ckm = analytic
    res = simulate([RunSpec(0, "aif", 10)], cfg, sensor, ckm, n_steps=60, record=True)
    err = res.states[0, 1:, :2] - cfg.desired_positions(60)[1:]
    assert np.sqrt((err**2).sum(-1)).max() < 2.0
    assert set(np.unique(res.k)) <= set(cfg.subcarriers)
    np.testing.assert_allclose(res.beliefs[0, 0], cfg.initial_belief()[0])


@pytest.mark.parametrize(
    ("runs", "kwargs", "match"),
    [([RunSpec(0, "magic", 3)], {}, "unknown method"),
     ([RunSpec(0, "aif", 0)], {}, "horizon"),
     ([RunSpec(-1, "aif", 2)], {}, "seed"),
     ([RunSpec(0, "aif", 2)], {"n_steps": 0}, "n_steps"),
     ([], {}, "empty")],
)
def test_bad_input(runs, kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate(runs, IsacConfig(), OffsetSensor(), None, planner=constant_planner(), **kwargs)


def test_policy_k_outside_support_is_rejected():
    with pytest.raises(ValueError, match=r"outside the support|outside K"):
        simulate([RunSpec(0, "aif", 2)], IsacConfig(n_steps=2), AnalyticSensor(), None,
                 planner=constant_planner(k=75))


def test_baseline_efe_is_evaluated_at_the_executed_actions(analytic):
    from fgraph_models.isac.model.efe import efe_steps
    from fgraph_models.isac.model.planning import plan

    cfg, sensor, ckm = analytic
    mean, cov = cfg.initial_belief()
    window = cfg.desired_window(0, 4)
    p = plan(mean[None], cov[None], window, ckm, cfg.replace(horizon=4))
    res = simulate([RunSpec(0, "fixed_k_400", 4), RunSpec(0, "aif", 4),
                    RunSpec(0, "aif_k_greedy_u", 4)], cfg, sensor, ckm, n_steps=1)
    np.testing.assert_allclose(res.costs["efe"][1], p.efe[0], rtol=1e-12)
    log_q = p.log_q_k_horizon.copy()
    log_q[:, 0] = -np.inf
    log_q[:, 0, -1] = 0.0  # one-hot at k = 400
    with np.errstate(invalid="ignore"):
        fixed = efe_steps(mean[None], cov[None], p.u_horizon, p.u_cov, log_q, window[None],
                          p.ckm_var, cfg).sum()
    np.testing.assert_allclose(res.costs["efe"][0], fixed, rtol=1e-12)
    u = p.u_horizon.copy()
    u[:, 0] = (window[0] - mean[:2] - cfg.dt * mean[2:]) / (0.5 * cfg.dt**2)
    greedy = efe_steps(mean[None], cov[None], u, p.u_cov, p.log_q_k_horizon, window[None],
                       p.ckm_var, cfg).sum()
    np.testing.assert_allclose(res.costs["efe"][2], greedy, rtol=1e-10)


def test_policies_by_import_path_and_registry_run_like_the_built_in_key(analytic):
    """A policy named ``package.module:factory`` (what worker processes can import) and one
    given to register_policy run exactly like the built-in key they reproduce."""
    from fgraph_models.isac.model import policies

    cfg, sensor, ckm = analytic
    policies.register_policy("my_fixed_200", lambda: policies.FixedKPolicy(200))
    try:
        runs = [RunSpec(0, "fixed_k_200", 3), RunSpec(0, "my_fixed_200", 3),
                RunSpec(0, "tests.models.isac.helpers:fixed_k_200_factory", 3)]
        res = simulate(runs, cfg, sensor, ckm, n_steps=6)
        for key, vals in res.costs.items():
            assert vals[0] == vals[1] == vals[2], key
    finally:
        policies._REGISTERED.pop("my_fixed_200")


@pytest.mark.parametrize("key, message", [
    ("tests.models.isac.helpers:no_such_factory", "cannot import 'no_such_factory'"),
    ("no_such_module_xyz:factory", "cannot import 'factory' from 'no_such_module_xyz'"),
    ("tests.models.isac.helpers:not_a_policy_factory", "has no decide"),
    ("no_such_method", "unknown method 'no_such_method'"),
])
def test_bad_policy_keys_are_refused_by_name(key, message):
    from fgraph_models.isac.model.policies import make_policy

    with pytest.raises(ValueError, match=message):
        make_policy(key)


def test_register_policy_refuses_built_in_and_bad_keys():
    from fgraph_models.isac.model.policies import register_policy

    for key in ("aif", "fixed_k_50", "", "a:b"):
        with pytest.raises(ValueError, match="register_policy"):
            register_policy(key, lambda: None)
    with pytest.raises(ValueError, match="not callable"):
        register_policy("mine", 3)


def test_one_step_greedy_u_takes_u_from_a_horizon_1_plan_and_k_from_the_long_plan(analytic):
    """aif_k_greedy_u_h1: u_t is the first control of a horizon-1 plan (the independent
    transcription, reference.plan_one), k_{t+1} the run's own horizon-4 plan's."""
    from fgraph_models.isac.model import reference

    cfg, sensor, ckm = analytic
    mean, cov = cfg.initial_belief()
    window = cfg.desired_window(0, 4)
    res = simulate([RunSpec(0, "aif_k_greedy_u_h1", 4), RunSpec(0, "aif", 4)], cfg, sensor,
                   ckm, n_steps=1, record=True)
    one = reference.plan_one(mean, cov, window[:1], ckm, cfg.replace(horizon=1))
    four = reference.plan_one(mean, cov, window, ckm, cfg.replace(horizon=4))
    np.testing.assert_allclose(res.u[0, 0], one["u"], rtol=1e-9, atol=1e-12)
    assert res.k[0, 0] == four["k"] == res.k[1, 0]
    # the horizon-1 control differs from the long plan's (the test can tell them apart)
    assert np.abs(res.u[0, 0] - res.u[1, 0]).max() > 1e-6


def test_one_step_greedy_u_at_horizon_1_is_aif(analytic):
    cfg, sensor, ckm = analytic
    res = simulate([RunSpec(3, "aif_k_greedy_u_h1", 1), RunSpec(3, "aif", 1)], cfg, sensor,
                   ckm, n_steps=8, record=True)
    np.testing.assert_array_equal(res.u[0], res.u[1])
    np.testing.assert_array_equal(res.k[0], res.k[1])
    for key in ("J_est", "J_ctrl", "J_sens"):
        assert res.costs[key][0] == res.costs[key][1]


def test_a_policy_with_u_horizon_costs_one_more_plan_call_per_step():
    cfg = IsacConfig(n_steps=3)
    planner, sensor = constant_planner(), OffsetSensor()
    simulate([RunSpec(0, "aif", 4), RunSpec(0, "aif_k_greedy_u_h1", 4)], cfg, sensor, None,
             planner=planner)
    assert len(planner.calls) == 3 * 2
    assert [c[1].shape[0] for c in planner.calls[:2]] == [4, 1]  # the long plan, then T = 1
