"""The planner with fgraph's compiled kernels equals the planner on the numpy paths.

``fgraph.kernels.ENABLED`` switched off makes every rule (and the EFE) take the numpy path it
had before the kernels; the plans agree to 1e-12, batched and unbatched, for the exact limits
and both ``ckm_at`` options. The EFE kernel is checked against its numpy formula directly,
including one-hot q(k) (−inf log-probabilities) and inputs shared by the batch.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import kernels
from fgraph_models.isac import IsacConfig, plan
from fgraph_models.isac.model.efe import _efe_compiled, _efe_numpy
from tests.models.isac.helpers import CountingCkm, random_belief, random_desired

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")

CFG = IsacConfig()


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    finite = np.isfinite(b)
    assert np.array_equal(finite, np.isfinite(a))
    scale = max(1.0, float(np.abs(b[finite]).max()))
    assert np.abs(a[finite] - b[finite]).max() <= tol * scale


@pytest.mark.parametrize("batch", [(), (6,), (2, 3), (70,)])  # (70,): the lane kernels
@pytest.mark.parametrize("changes", [{}, {"sigma2": None, "sigma0_2": None},
                                     {"sigma2": None}, {"ckm_at": "predicted"}])
def test_plan_with_kernels_equals_numpy_paths(monkeypatch, batch, changes):
    cfg = CFG.replace(**changes) if changes else CFG
    rng = np.random.default_rng(len(batch) + 10 * len(changes))
    mean, cov = random_belief(rng, batch)
    desired = random_desired(rng, batch)
    ckm = CountingCkm(scale=2.0)
    fast = plan(mean, cov, desired, ckm, cfg)
    with monkeypatch.context() as m:
        m.setattr(kernels, "ENABLED", False)
        slow = plan(mean, cov, desired, ckm, cfg)
    assert np.array_equal(fast.k_horizon, slow.k_horizon)
    for name in ("u_horizon", "u_cov", "log_q_k_horizon", "efe_steps", "bw_precision",
                 "bw_eta", "forward_mean", "forward_cov", "fuse_mean", "fuse_cov"):
        _close(getattr(fast, name), getattr(slow, name), 1e-9 if name.startswith("bw") else
               1e-11)


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_efe_kernel_equals_numpy_formula(batch):
    rng = np.random.default_rng(7 + len(batch))
    T, nK = 6, len(CFG.subcarriers)
    mean, cov = random_belief(rng, batch)
    u_mean = rng.standard_normal((*batch, T, 2))
    X = rng.standard_normal((*batch, T, 2, 2))
    u_cov = X @ X.swapaxes(-1, -2) + 0.1 * np.eye(2)
    logits = rng.standard_normal((*batch, T, nK))
    log_q = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    log_q[..., 0, :] = -np.inf  # a decided k: one-hot
    log_q[..., 0, 3] = 0.0
    desired = rng.standard_normal((T, 2))  # shared by the batch
    var = rng.uniform(0.1, 2.0, (T, nK, 2))
    with np.errstate(invalid="ignore"):
        slow = _efe_numpy(mean, cov, u_mean, u_cov, log_q, desired, var, CFG)
    fast = _efe_compiled(mean, cov, u_mean, u_cov, log_q, desired, var, CFG)
    _close(fast, slow)
    # and with every input batched (broadcast views are read without copying)
    full = (*batch, T)
    fast_b = _efe_compiled(mean, cov, u_mean, u_cov, log_q,
                           np.broadcast_to(desired, (*full, 2)),
                           np.broadcast_to(var, (*full, nK, 2)).copy(), CFG)
    _close(fast_b, slow)


@pytest.mark.parametrize("batch", [(70,), (7, 11)])
@pytest.mark.parametrize("changes", [{}, {"sigma2": None, "sigma0_2": None},
                                     {"ckm_at": "predicted"}])
@pytest.mark.parametrize("shared", [False, True])
def test_one_pass_readout_equals_the_separate_passes(batch, changes, shared):
    """The plan's read-out and EFE in one compiled pass over the fused run's columns give the
    numbers of extract_actions + efe_unchecked (the gathers and passes it replaces) to the
    bit."""
    from fgraph_models.isac.model.efe import efe_unchecked
    from fgraph_models.isac.model.plan_readout import extract_actions, extract_actions_with_efe
    from fgraph_models.isac.model.planning import _run, _updates, planning_program, query_ckm

    cfg = CFG.replace(**changes) if changes else CFG
    rng = np.random.default_rng(31 + len(batch))
    mean, cov = random_belief(rng, batch)
    desired = random_desired(rng, () if shared else batch)
    T = desired.shape[-2]
    var = query_ckm(CountingCkm(scale=2.0), desired, cfg)
    updates = _updates(mean, cov, desired, var)
    result = _run(planning_program(cfg, T), cfg, T, updates, batch)
    fast, steps = extract_actions_with_efe(result, T, batch, mean, cov, desired, var, cfg)
    slow = extract_actions(result, T, batch)
    slow_steps = efe_unchecked(mean, cov, slow["u_horizon"], slow["u_cov"],
                               slow["log_q_k_horizon"], np.broadcast_to(desired, (*batch, T, 2)),
                               np.broadcast_to(var, (*batch, *var.shape[-3:])), cfg, slow["q_k"])
    assert fast.keys() == slow.keys()
    for name in fast:
        assert fast[name].shape == slow[name].shape, name
        assert np.array_equal(fast[name], slow[name]), name
    assert steps.shape == (*batch, T) and np.array_equal(steps, slow_steps)
    if changes.get("ckm_at") != "predicted":  # (which re-plans at the predicted positions)
        # plan takes this path: its EFE steps are these
        assert np.array_equal(plan(mean, cov, desired, CountingCkm(scale=2.0), cfg).efe_steps,
                              steps)


def test_one_pass_readout_applies_to_fused_runs_of_many_agents_only(monkeypatch):
    """A few agents (q(k) normalised by numpy's reductions) and the engine's results keep the
    separate passes (the function answers None)."""
    from fgraph_models.isac.model import planning
    from fgraph_models.isac.model.plan_readout import extract_actions_with_efe
    from fgraph_models.isac.model.planning import _run, _updates, planning_program, query_ckm

    rng = np.random.default_rng(4)
    for batch, fused in (((3,), True), ((70,), False)):
        mean, cov = random_belief(rng, batch)
        desired = random_desired(rng, batch)
        var = query_ckm(CountingCkm(), desired, CFG)
        updates = _updates(mean, cov, desired, var)
        with monkeypatch.context() as m:
            if not fused:
                m.setattr(planning, "FUSED_MAX_BATCH", 0)
            result = _run(planning_program(CFG, 10), CFG, 10, updates, batch)
        assert extract_actions_with_efe(result, 10, batch, mean, cov, desired, var, CFG) is None


def test_each_kernel_is_compiled_once():
    """Whatever the inputs (batched or not, read-only, broadcast), the rules hand the kernels
    one array type, so numba compiles each kernel once (~1 s each), not once per variant."""
    from fgraph import kernels_lanes, kernels_linear, kernels_switching
    from fgraph_models.isac.model import efe_kernels, inference, plan_readout

    rng = np.random.default_rng(3)
    ckm = CountingCkm()
    for batch in [(), (4,), (kernels_lanes.MIN_BATCH,)]:
        mean, cov = random_belief(rng, batch)
        desired = random_desired(rng, batch)
        mean.flags.writeable = False
        plan(mean, cov, np.broadcast_to(desired, desired.shape), ckm, CFG)
        plan(mean, cov, desired, ckm, CFG.replace(sigma2=None, sigma0_2=None))
    dispatchers = [getattr(kernels_linear, n) for n in
                   ("_pull_back4", "_pull_back_moment4", "_fuse4", "_fuse2", "_affine4",
                    "_affine4x4")]
    dispatchers += [getattr(kernels_lanes, n) for n in
                    ("_pull_back_4x4", "_pull_back_4x2", "_fuse4", "_affine4")]
    dispatchers += [getattr(kernels_switching, n) for n in
                    ("_obs_lift2", "_obs_lift2_4", "_obs_lift2_4d", "_obs_evidence2",
                     "_obs_evidence2_4", "_obs_evidence2_4d")]
    dispatchers += [efe_kernels.efe_kernel, efe_kernels.readout_kernel,
                    efe_kernels.normalise_efe_kernel, inference._spd_passes,
                    plan_readout._shifted_rows, plan_readout._row_sum,
                    plan_readout._normalise_rows]
    for d in dispatchers:
        assert len(d.signatures) <= 1, (d, d.signatures)


def test_log_normalized_kernels_equal_numpy(monkeypatch):
    from fgraph_models.isac.model.plan_readout import _log_normalized

    rng = np.random.default_rng(2)
    log_p, prior = rng.normal(0.0, 30.0, (70, 10, 8)), rng.normal(0.0, 3.0, (10, 8))
    for args in ((log_p,), (log_p, prior)):
        fast = _log_normalized(*args)
        with monkeypatch.context() as m:
            m.setattr(kernels, "ENABLED", False)
            slow = _log_normalized(*args)
        for a, b in zip(fast, slow):
            _close(a, b, 1e-13)
        _close(np.exp(fast[0]).sum(-1), np.ones((70, 10)), 1e-14)
        _close(fast[1], np.exp(fast[0]), 1e-14)


@pytest.mark.parametrize("lead", [(), (70,), (2, 3)])
def test_control_covariance_kernel_equals_numpy(monkeypatch, lead):
    from fgraph_models.isac.model.plan_readout import _control_covariance

    rng = np.random.default_rng(9)
    X = rng.standard_normal((*lead, 10, 2, 2))
    prec, prior = X @ X.swapaxes(-1, -2), np.broadcast_to(np.eye(2), (10, 2, 2))
    fast = _control_covariance(prec, prior)
    with monkeypatch.context() as m:
        m.setattr(kernels, "ENABLED", False)
        slow = _control_covariance(prec, prior)
    assert np.array_equal(fast, slow)
    _close(fast, np.linalg.inv(prec + prior), 1e-12)

