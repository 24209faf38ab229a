"""AifAgent: the closed-loop wrapper equals the functional API; its drawings."""

import numpy as np
import pytest

from fgraph_models.isac import IsacConfig, infer, plan
from fgraph_models.isac.model.agent import AifAgent, planning_message_numbers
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


def test_agent_bad_input_is_named():
    with pytest.raises(ValueError, match="ckm must be callable"):
        AifAgent(CFG, ckm=None)
    with pytest.raises(ValueError, match="initial belief cov"):
        AifAgent(CFG, CountingCkm(), cov=-np.eye(4))
    with pytest.raises(ValueError, match="initial belief mean"):
        AifAgent(CFG, CountingCkm(), batch_shape=(2,), mean=np.zeros(3))
    with pytest.raises(ValueError, match="no plan made yet"):
        AifAgent(CFG, CountingCkm()).observe(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="stage"):
        AifAgent(CFG, CountingCkm()).render(stage="acting")


def test_render_planning_has_the_paper_numbering(tmp_path):
    agent = AifAgent(CFG, CountingCkm())
    src = agent.render(stage="planning", horizon=2, path=tmp_path / "plan.svg")
    dot = src.source
    # Fig. 3(a): ⑤ observation → s, ⑥ from the future into s, ⑦ into the transition, ⑩ back
    assert '"observation2" -- "s2" [label="⑤₂"]' in dot
    assert '"terminal" -- "s2" [label="⑥₂"]' in dot
    assert '"transition1" -- "s2" [label="⑦₂"]' in dot
    assert '"transition1" -- "s1" [label="⑩₂ ⑥₁"]' in dot
    assert '"transition0" -- "s0" [label="⑩₁"]' in dot
    svg = (tmp_path / "plan.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "⑤₂" in svg
    assert not list(tmp_path.glob(".*.tmp"))
    labels = planning_message_numbers(3)
    assert len(labels) == 25 and labels[("transition1", "s1")] == "⑩₂ ⑥₁"


def test_render_inference_numbers_its_schedule(tmp_path):
    src = AifAgent(CFG, CountingCkm()).render(stage="inference", path=tmp_path / "inf.dot",
                                              fmt="dot")
    text = (tmp_path / "inf.dot").read_text()
    assert text == src.source
    assert '"belief" -- "s_prev" [label="①"]' in text
    assert '"observation" -- "s" [label="③"]' in text


def test_render_forward_panels(tmp_path):
    agent = AifAgent(CFG, CountingCkm())
    dot_b = agent.render(horizon=2, panel="b").source
    assert '"transition0" -- "u0" [label="⑩₁"]' in dot_b
    assert '"transition0" -- "s0" [label="⑧₁"]' in dot_b
    dot_c = agent.render(horizon=2, panel="c", path=tmp_path / "c.pdf", fmt="pdf").source
    assert '"observation1" -- "k1" [label="⑧₁"]' in dot_c
    assert '"transition0" -- "s1" [label="③₁"]' in dot_c
    assert (tmp_path / "c.pdf").read_bytes().startswith(b"%PDF")
    with pytest.raises(ValueError, match="panel"):
        agent.render(panel="d")
