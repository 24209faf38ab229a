"""Pipeline presets: Table I's methods, the ``medium`` preset's sizes, a label for every method."""

from __future__ import annotations

import pytest

from fgraph_models.isac.experiments.pipeline import presets
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.policies import make_policy


@pytest.mark.parametrize("name", sorted(presets.PRESETS))
def test_table_has_every_fixed_allocation_and_both_greedy_controls(name):
    config = presets.load(name)
    methods = config["table"]["methods"]
    for k in IsacConfig().subcarriers:
        assert f"fixed_k_{k}" in methods
    assert {"aif", "prior_k_aif_u", "aif_k_greedy_u", "aif_k_greedy_u_h1"} <= set(methods)
    for m in methods:
        make_policy(m)


def test_medium_preset_sizes():
    from fgraph_models.isac.learning.training import TrainConfig
    from fgraph_models.isac.radio.dataset_presets import get_preset

    config = presets.load("medium")
    data = get_preset(config["dataset"]["preset"])
    assert data.stage1 + data.stage2 == 15000 and data.test > 0
    medium = TrainConfig.preset(config["training"]["preset"])
    quick = TrainConfig.preset("quick")
    assert medium.width > quick.width and medium.backbone_depth >= quick.backbone_depth
    assert config["isac"]["n_steps"] == 1000 and config["table"]["seeds"] == 5
    assert config["horizon"]["seeds"] == 10
    assert config["trajectory"]["n_steps"] == 1000 and config["trajectory"]["error_points"] > 0


def test_quick_horizon_keeps_the_paper_methods_and_medium_adds_the_one_step_greedy():
    assert presets.load("quick")["horizon"]["methods"] == list(presets.PAPER_METHODS)
    assert presets.load("medium")["horizon"]["methods"] == list(presets.HORIZON_METHODS)


def test_every_method_has_a_label():
    from fgraph_models.isac.experiments import figures, report

    for m in presets.METHODS:
        assert m in report.METHOD_LABELS and m in figures.METHOD_LABELS


@pytest.mark.parametrize(("field", "value", "match"), [
    ("error_points", -1, "trajectory.error_points"), ("error_draws", 0, "trajectory.error_draws"),
    ("error_k", 75, r"trajectory.error_k = 75 is not in K"),
])
def test_bad_k_trace_settings_are_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        presets.merge(presets.preset("tiny"), {"trajectory": {field: value}})
