"""Evaluation metrics against closed forms and Monte Carlo, and the evaluation.json shape."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from fgraph_models.isac.learning.evaluation import (
    METRICS,
    evaluate,
    localization_metrics,
    regression_scores,
)
from tests.models.isac.learned_fixtures import tiny_dataset, tiny_models


def test_metrics_closed_form():
    err = np.array([[1.0, -2.0], [0.5, 0.0]])
    var = np.array([[1.0, 4.0], [0.25, 2.0]])
    m = localization_metrics(err, var)
    assert m["rmse"] == pytest.approx(np.sqrt((1 + 4 + 0.25) / 2))
    assert m["z2_x"] == pytest.approx(1.0) and m["z2_y"] == pytest.approx(0.5)
    nll = -np.mean(stats.norm.logpdf(err, scale=np.sqrt(var)).sum(axis=1))
    assert m["nll"] == pytest.approx(nll)
    assert m["coverage_1sigma"] == pytest.approx(1.0)  # |e| ≤ σ holds (with equality) everywhere
    with pytest.raises(ValueError, match="var must be positive"):
        localization_metrics(err, -var)


def test_calibrated_gaussian_errors_monte_carlo():
    rng = np.random.default_rng(0)
    n = 20000
    sigma = rng.uniform(0.2, 3.0, size=(n, 2))
    m = localization_metrics(rng.standard_normal((n, 2)) * sigma, sigma**2)
    se_z2 = np.sqrt(2.0 / n)  # var(χ²₁) = 2
    assert abs(m["z2_x"] - 1) < 5 * se_z2 and abs(m["z2_y"] - 1) < 5 * se_z2
    p1, p2 = stats.norm.cdf(1) - stats.norm.cdf(-1), stats.norm.cdf(2) - stats.norm.cdf(-2)
    assert abs(m["coverage_1sigma"] - p1) < 5 * np.sqrt(p1 * (1 - p1) / (2 * n))
    assert abs(m["coverage_2sigma"] - p2) < 5 * np.sqrt(p2 * (1 - p2) / (2 * n))


def test_regression_scores_closed_form():
    target = np.array([0.0, 1.0, 2.0, 3.0])
    assert regression_scores(target, target) == {"r2": 1.0, "log_var_rmse": 0.0}
    s = regression_scores(np.full(4, 1.5), target)
    assert s["r2"] == pytest.approx(0.0) and s["log_var_rmse"] == pytest.approx(np.sqrt(1.25))


def test_evaluation_json_has_exactly_the_contract_shape(tmp_path):
    result = evaluate(tiny_dataset(), tiny_models(), tmp_path, map_ks=(50, 400))
    on_disk = json.loads((tmp_path / "evaluation.json").read_text())
    assert on_disk == result
    assert set(on_disk) == {"per_k", "ckm"}
    assert list(on_disk["per_k"]) == ["50", "100", "150", "200", "250", "300", "350", "400"]
    for metrics in on_disk["per_k"].values():
        assert set(metrics) == set(METRICS)
        assert all(np.isfinite(v) for v in metrics.values())
    assert set(on_disk["ckm"]) == {"r2", "log_var_rmse"}
    assert (tmp_path / "evaluation.md").read_text().startswith("# Held-out evaluation")
    for k in (50, 400):
        assert (tmp_path / f"variance_map_k{k}.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="map_ks"):
        evaluate(tiny_dataset(), tiny_models(), tmp_path, map_ks=(75,))
