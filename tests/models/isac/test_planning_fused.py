"""The planner on the fused planning program (:mod:`fgraph.fusion`) equals the planner on the
engine's run of the same schedule.

``plan`` runs the fused program (its scalar interpreter for one to three agents, its lane form
for four or more) for batches up to ``FUSED_MAX_BATCH`` (no limit by default); with that
limit at 0 it runs the engine (with the same compiled kernels). The plans agree to 1e-12 and
choose the same k, for the paper's constants, the exact limits and both ``ckm_at`` options;
the inspection quantities (read from the engine's messages on first use) are the engine's.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import kernels
from fgraph.fusion import FusedProgram
from fgraph_models.isac import IsacConfig, plan
from fgraph_models.isac.model import planning
from tests.models.isac.helpers import CountingCkm, random_belief, random_desired

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")

CFG = IsacConfig()
CONFIGS = [{}, {"sigma2": None, "sigma0_2": None}, {"sigma0_2": None}, {"ckm_at": "predicted"},
           {"horizon": 3, "subcarriers": (50, 200, 400)}]


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= tol * scale


def _plans(monkeypatch, cfg, batch, share_window=False, seed=0):
    rng = np.random.default_rng(seed)
    mean, cov = random_belief(rng, batch)
    desired = random_desired(rng, () if share_window else batch, horizon=cfg.horizon)
    ckm = CountingCkm(scale=2.0)
    calls = []
    original = FusedProgram.run
    monkeypatch.setattr(FusedProgram, "run", lambda self, u: calls.append(1) or original(self, u))
    fused = plan(mean, cov, desired, ckm, cfg)
    assert calls, "the plan did not run on the fused program"
    with monkeypatch.context() as m:
        m.setattr(planning, "FUSED_MAX_BATCH", 0)
        engine = plan(mean, cov, desired, ckm, cfg)
    assert len(calls) == (2 if cfg.ckm_at == "predicted" else 1)
    return fused, engine


@pytest.mark.parametrize("changes", CONFIGS)
@pytest.mark.parametrize("batch", [(), (3,), (4,), (2, 3)])
def test_fused_plan_equals_the_engine_plan(monkeypatch, changes, batch):
    cfg = CFG.replace(**changes) if changes else CFG
    fused, engine = _plans(monkeypatch, cfg, batch, seed=len(batch) + 7 * len(changes))
    np.testing.assert_array_equal(fused.k_horizon, engine.k_horizon)
    for name in ("u_horizon", "u_cov", "log_q_k_horizon", "efe_steps", "ckm_var"):
        _close(getattr(fused, name), getattr(engine, name))
    for name in ("forward_mean", "fuse_cov", "bw_precision", "predicted_positions"):
        _close(getattr(fused, name), getattr(engine, name))  # the inspection read-out


def test_agents_sharing_one_window(monkeypatch):
    fused, engine = _plans(monkeypatch, CFG, (5,), share_window=True, seed=3)
    np.testing.assert_array_equal(fused.k, engine.k)
    _close(fused.u, engine.u)
    _close(fused.log_q_k, engine.log_q_k)


def test_batches_above_the_limit_run_the_engine(monkeypatch):
    rng = np.random.default_rng(1)
    monkeypatch.setattr(planning, "FUSED_MAX_BATCH", 4)
    n = planning.FUSED_MAX_BATCH + 1
    mean, cov = random_belief(rng, (n,))
    desired = random_desired(rng, (n,))
    monkeypatch.setattr(FusedProgram, "run", lambda *a: pytest.fail("ran the fused program"))
    assert plan(mean, cov, desired, CountingCkm(), CFG).u.shape == (n, 2)


def test_large_batches_run_the_fused_program_by_default(monkeypatch):
    assert planning.FUSED_MAX_BATCH is None
    fused, engine = _plans(monkeypatch, CFG, (37,), seed=4)  # nine lane blocks and one lane
    np.testing.assert_array_equal(fused.k_horizon, engine.k_horizon)
    for name in ("u_horizon", "u_cov", "log_q_k_horizon", "efe_steps"):
        _close(getattr(fused, name), getattr(engine, name))


def test_the_planning_schedule_is_fused_for_every_config():
    rng = np.random.default_rng(2)
    for changes in CONFIGS:
        cfg = CFG.replace(**changes) if changes else CFG
        mean, cov = random_belief(rng)
        desired = random_desired(rng, horizon=cfg.horizon)
        var = planning.query_ckm(CountingCkm(), desired, cfg)
        updates = planning._updates(mean, cov, desired, var)
        assert planning.fused_program(cfg, cfg.horizon, updates) is not None, changes
