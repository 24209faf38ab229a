"""Experiments: JSON shapes, shards merging exactly, resume from finished shards."""

import json

import numpy as np
import pytest

from fgraph_models.isac.experiments.paper import (
    config_dict,
    horizon_runs,
    run_horizon,
    run_shard,
    run_sharded,
    run_table,
    summarize_horizon,
    summarize_table,
    table_markdown,
    table_runs,
)
from fgraph_models.isac.model.ckm import AnalyticCkm
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.costs import COST_KEYS
from fgraph_models.isac.sensors.analytic import AnalyticSensor

METHODS = ("aif", "prior_k_aif_u", "aif_k_greedy_u")


@pytest.fixture(scope="module")
def setup():
    cfg = IsacConfig(n_steps=6, horizon=3)
    sensor = AnalyticSensor(subcarriers=cfg.subcarriers)
    return cfg, sensor, AnalyticCkm(sensor)


def test_table_shape_and_values(setup):
    cfg, sensor, ckm = setup
    table = run_table(cfg, sensor, ckm, seeds=[0, 1], methods=METHODS, info={"sensor": "x"})
    assert set(table) == {"methods", "config"}
    assert list(table["methods"]) == list(METHODS)
    for vals in table["methods"].values():
        assert set(vals) == set(COST_KEYS)
        for stat in vals.values():
            assert set(stat) == {"mean", "std"} and all(np.isfinite(list(stat.values())))
        np.testing.assert_allclose(vals["J"]["mean"], vals["J_est"]["mean"]
                                   + vals["J_ctrl"]["mean"] + vals["J_sens"]["mean"])
    assert table["config"]["seeds"] == [0, 1] and table["config"]["sensor"] == "x"
    assert table["config"]["n_steps"] == 6
    json.dumps(table)  # JSON-ready
    md = table_markdown(table)
    assert "| aif |" in md and "| aif (paper) | 110.01" in md


def test_shards_merge_exactly(setup):
    cfg, sensor, ckm = setup
    runs = table_runs([0, 1, 2], METHODS, cfg.horizon)
    whole = run_shard(runs, cfg, sensor, ckm)
    parts = run_shard(runs[:4], cfg, sensor, ckm) + run_shard(runs[4:], cfg, sensor, ckm)
    info = config_dict(cfg)
    a, b = summarize_table(whole, METHODS, info), summarize_table(parts, METHODS, info)
    for m in METHODS:
        for key in COST_KEYS:
            np.testing.assert_allclose(a["methods"][m][key]["mean"], b["methods"][m][key]["mean"],
                                       rtol=1e-12)
    assert run_table(cfg, sensor, ckm, [0, 1, 2], METHODS)["methods"] == a["methods"]


def test_horizon_shape_and_avg_cost(setup):
    cfg, sensor, ckm = setup
    res = run_horizon(cfg, sensor, ckm, seeds=[0, 1], methods=METHODS[:2], horizons=[1, 4])
    assert res["horizons"] == [1, 4]
    assert list(res["methods"]) == list(METHODS[:2])
    for vals in res["methods"].values():
        assert len(vals["avg_cost"]) == 2
        assert all(set(v) == {"mean", "std"} for v in vals["avg_cost"])
    records = run_shard(horizon_runs([0, 1], ["aif"], [4]), cfg, sensor, ckm)
    expected = np.mean([r["J"] / cfg.n_steps for r in records])
    np.testing.assert_allclose(res["methods"]["aif"]["avg_cost"][1]["mean"], expected,
                               rtol=1e-12)


def test_sharded_run_resumes_from_finished_shards(setup, tmp_path):
    cfg, sensor, ckm = setup
    runs = table_runs([0, 1], ["aif"], cfg.horizon)
    first = run_sharded(runs, cfg, sensor, ckm, tmp_path, shard_size=1)
    files = sorted(tmp_path.glob("shard-*.json"))
    assert len(files) == 2
    # a finished shard is loaded, not recomputed: tamper with one and see the value come back
    data = json.loads(files[0].read_text())
    data["records"][0]["J"] = -1.0
    files[0].write_text(json.dumps(data))
    again = run_sharded(runs, cfg, sensor, ckm, tmp_path, shard_size=1)
    assert sorted(r["J"] for r in again) != sorted(r["J"] for r in first)
    assert -1.0 in [r["J"] for r in again]
    assert not list(tmp_path.glob(".*tmp"))  # nothing half-written left behind
    other = run_sharded(runs, cfg.replace(alpha=2e-6), sensor, ckm, tmp_path, shard_size=1)
    assert -1.0 not in [r["J"] for r in other]  # another config: other shard files


def test_bad_input(setup):
    cfg, sensor, ckm = setup
    with pytest.raises(ValueError, match="seeds"):
        run_table(cfg, sensor, ckm, seeds=[])
    with pytest.raises(ValueError, match="distinct"):
        table_runs([1, 1], METHODS, 3)
    with pytest.raises(ValueError, match="unknown method"):
        table_runs([0], ["nope"], 3)
    with pytest.raises(ValueError, match="horizons"):
        horizon_runs([0], METHODS, [0])
    with pytest.raises(ValueError, match="no records"):
        summarize_horizon([], ["aif"], [1], {})


def test_figures_accept_a_sensor_or_a_ckm_and_write_png_and_pdf(setup, tmp_path):
    from fgraph_models.isac.experiments.figures import plot_horizon, plot_trajectory
    from fgraph_models.isac.experiments.paper import run_trajectory

    cfg, sensor, ckm = setup
    rec = run_trajectory(cfg, sensor, ckm, seed=0)
    for name, the_map in (("sensor", sensor), ("ckm", ckm)):
        paths = plot_trajectory(rec.states[0], rec.k[0], the_map, cfg, tmp_path / name)
        assert [p.suffix for p in paths] == [".png", ".pdf"]
        assert all(p.stat().st_size > 0 for p in paths)
    res = {"horizons": [1, 3], "methods": {"aif": {"avg_cost": [
        {"mean": 1.0, "std": 0.1}, {"mean": 0.2, "std": 0.05}]}}}
    assert all(p.exists() for p in plot_horizon(res, tmp_path / "h"))
    assert not list(tmp_path.glob(".*"))  # no temp files left
