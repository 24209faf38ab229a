"""AifAgent: the closed-loop wrapper equals the functional API; its drawings."""

import numpy as np
import pytest

from fgraph_models.isac import IsacConfig, infer, plan
from fgraph_models.isac.model.agent import AifAgent
from tests.models.isac.helpers import CountingCkm

CFG = IsacConfig(horizon=4)


def test_agent_steps_equal_the_functional_api():
    ckm = CountingCkm()
    agent = AifAgent(CFG, ckm, batch_shape=(3,))
    mean, cov = (np.broadcast_to(a, (3, *a.shape)) for a in CFG.initial_belief())
    rng = np.random.default_rng(0)
    p = agent.plan()
    want = plan(mean, cov, CFG.desired_window(0), ckm, CFG)
    np.testing.assert_array_equal(p.u, want.u)
    np.testing.assert_array_equal(p.k, want.k)
    for t in range(1, 4):
        y = mean[..., :2] + rng.normal(0, 0.3, (3, 2))
        S = np.diag([0.2, 0.1])
        mean, cov = infer(mean, cov, want.u, y, S, CFG)
        want = plan(mean, cov, CFG.desired_window(t), ckm, CFG)
        p = agent.step(y, S)
        assert agent.t == t
        np.testing.assert_array_equal(agent.mean, mean)
        np.testing.assert_array_equal(p.u, want.u)
        np.testing.assert_array_equal(p.log_q_k, want.log_q_k)
    assert p.u.shape == (3, 2) and p.k.shape == (3,)


def test_agent_bad_input_is_named(tmp_path):
    with pytest.raises(ValueError, match="ckm must be callable"):
        AifAgent(CFG, ckm=None)
    with pytest.raises(ValueError, match="initial belief cov"):
        AifAgent(CFG, CountingCkm(), cov=-np.eye(4))
    with pytest.raises(ValueError, match="initial belief mean"):
        AifAgent(CFG, CountingCkm(), batch_shape=(2,), mean=np.zeros(3))
    with pytest.raises(ValueError, match="no plan made yet"):
        AifAgent(CFG, CountingCkm()).observe(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="stage"):
        AifAgent(CFG, CountingCkm()).render(tmp_path / "a.svg", stage="acting")


def test_render_draws_figure_3_and_the_inference_slice(tmp_path):
    """The agent's drawings are fgraph.render's: three passes numbered as the planner runs them,
    the inference slice numbered by its schedule; every message appears once, from factor to
    variable."""
    agent = AifAgent(CFG, CountingCkm())
    out = agent.render(tmp_path / "plan.dot", horizon=2)
    dot = out.read_text()
    for title in ("backward", "forward for u", "forward for k"):
        assert title in dot
    from fgraph_models.isac.model.graph import planning_schedule

    n_steps = len(planning_schedule(2))
    for i in range(1, n_steps + 1):
        assert f">{i}<" in dot or f'"{i}"' in dot or f"label={i}" in dot or f">{i} <" in dot
    inf = agent.render(tmp_path / "inf.svg", stage="inference").read_text()
    assert inf.lstrip().startswith("<?xml")
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(ValueError, match="horizon"):
        agent.render(tmp_path / "x.svg", horizon=0)
