"""The report: every number comes from the run's JSON files; sections, figures, bad input."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest

from fgraph_models.isac.experiments import report
from fgraph_models.isac.store import write_json_atomic


def _fixture(tmp_path: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = {"methods": {
        "aif": {"J_est": {"mean": 123.456, "std": 7.891}, "J_ctrl": {"mean": 2.345, "std": 0.1},
                "J_sens": {"mean": 41.5, "std": 0.25}, "J": {"mean": 167.301, "std": 8.0},
                "efe": {"mean": -1.2345, "std": 0.0123}},
        "fixed_k_50": {"J_est": {"mean": 999.125, "std": 1.0}, "J_ctrl": {"mean": 0.5, "std": 0},
                       "J_sens": {"mean": 1.25, "std": 0.0}, "J": {"mean": 1000.875, "std": 1.0},
                       "efe": {"mean": 3.25, "std": 0.5}}},
        "config": {"n_steps": 500}}
    horizon = {"horizons": [1, 10], "methods": {
        "aif": {"avg_cost": [{"mean": 0.987, "std": 0.01}, {"mean": 0.1234, "std": 0.02}]},
        "prior_k_aif_u": {"avg_cost": [{"mean": 1.111, "std": 0.1}, {"mean": 0.2222, "std": 0}]}}}
    evaluation = {"per_k": {"400": {"rmse": 0.777, "nll": 1.5, "z2_x": 0.95, "z2_y": 1.05,
                                    "coverage_1sigma": 0.688, "coverage_2sigma": 0.951},
                            "50": {"rmse": 4.321, "nll": 3.5, "z2_x": 1.2, "z2_y": 0.8,
                                   "coverage_1sigma": 0.6, "coverage_2sigma": 0.9}},
                  "ckm": {"r2": 0.876, "log_var_rmse": 0.321}}
    paths = {}
    for name, obj in (("table", table), ("horizon", horizon), ("evaluation", evaluation)):
        paths[name] = tmp_path / f"{name}.json"
        write_json_atomic(paths[name], obj)
    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1])
    paths["trajectory"] = tmp_path / "trajectory.png"
    fig.savefig(paths["trajectory"])
    plt.close(fig)
    stages = {"table": {"wall_s": 12.5, "key": "abc", "executor": "local",
                        "finished_utc": "2026-01-01T00:00:00Z",
                        "versions": {"numpy": "9.9.9", "machine": "Test CPU", "cpu_count": "2"},
                        "summary": {"seeds": {"closed-loop run seeds": [0, 1, 2]}}},
              "horizon": {"wall_s": 30.0, "key": "def", "versions": {"dask": "1.2.3"}}}
    return {"paths": paths, "stages": stages, "table": table}


def _build(tmp_path: Path, fx: dict, evaluation: bool = True):
    p = fx["paths"]
    return report.build_report(tmp_path / "out", table_path=p["table"],
                               horizon_path=p["horizon"], trajectory_png=p["trajectory"],
                               evaluation_path=p["evaluation"] if evaluation else None,
                               config={"name": "unit", "seed": 5, "sensor": "raytraced"},
                               stages=fx["stages"])


def test_every_number_comes_from_the_files(tmp_path: Path) -> None:
    fx = _fixture(tmp_path)
    md_path, html_path = _build(tmp_path, fx)
    md, html = md_path.read_text(), html_path.read_text()
    expected = ["123.46 ± 7.89", "2.35 ± 0.10", "41.50 ± 0.25", "167.30 ± 8.00",
                "-1.234 ± 0.012", "999.12 ± 1.00", "0.3346",  # J/N = 167.301 / 500
                "0.987 ± 0.010", "0.123 ± 0.020", "0.222",
                "0.777", "4.321", "0.950", "1.050", "0.688", "0.951", "0.876", "0.321",
                "12.5", "30.0", "42.5 s", "9.9.9", "1.2.3", "Test CPU", "[0, 1, 2]",
                # the paper's own values, beside ours
                "110.01", "1357.73", "-1.453", "1.029", "0.188", "0.1507"]
    for text in expected:
        assert text in md, text
        assert text in html, text
    for section in report.SECTIONS:
        assert f"## {section}" in md
        assert f"<h2>{section}</h2>" in html
    assert md.index("| 50 |") < md.index("| 400 |")  # k sorted numerically
    # a changed file changes the report: nothing is cached or hard-coded
    fx["table"]["methods"]["aif"]["J_est"]["mean"] = 654.321
    write_json_atomic(fx["paths"]["table"], fx["table"])
    md2 = _build(tmp_path, fx)[0].read_text()
    assert "654.32 ± 7.89" in md2 and "123.46" not in md2


def test_html_is_self_contained_with_decodable_figures(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    html = _build(tmp_path, _fixture(tmp_path))[1].read_text()
    sources = re.findall(r'src="([^"]*)"', html)
    assert len(sources) == 2 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert "http://" not in html and "https://" not in html
    for src in sources:
        png = base64.b64decode(src.split(",", 1)[1])
        image = mpimg.imread(__import__("io").BytesIO(png), format="png")
        assert image.shape[0] > 50 and image.shape[1] > 50 and np.ptp(image) > 0
    md = (tmp_path / "out" / "report.md").read_text()
    for link in re.findall(r"\]\(([^)]+)\)", md):
        assert (tmp_path / "out" / link).is_file(), link


def test_analytic_runs_say_calibration_was_not_run(tmp_path: Path) -> None:
    md = _build(tmp_path, _fixture(tmp_path), evaluation=False)[0].read_text()
    assert "Not run: this configuration uses the analytic sensor" in md


def test_bad_inputs_are_named(tmp_path: Path) -> None:
    fx = _fixture(tmp_path)
    fx["paths"]["table"].unlink()
    with pytest.raises(ValueError, match=r"table file .*table\.json does not exist"):
        _build(tmp_path, fx)
    fx = _fixture(tmp_path)
    fx["paths"]["horizon"].write_text(json.dumps({"horizons": [1, 2, 3], "methods": {
        "aif": {"avg_cost": [{"mean": 1, "std": 0}]}}}))
    with pytest.raises(ValueError, match=r"aif\.avg_cost has 1 entries for 3 horizons"):
        _build(tmp_path, fx)
    fx = _fixture(tmp_path)
    fx["paths"]["evaluation"].write_text("{not json")
    with pytest.raises(ValueError, match=r"evaluation\.json is not valid JSON"):
        _build(tmp_path, fx)
    fx = _fixture(tmp_path)
    fx["paths"]["trajectory"].unlink()
    with pytest.raises(ValueError, match="trajectory figure"):
        _build(tmp_path, fx)


def test_k_trace_is_reported_from_trajectory_json(tmp_path: Path) -> None:
    fx = _fixture(tmp_path)
    x = [-40.0, -20.0, 0.0, 20.0, 40.0]
    trajectory = {"method": "aif", "seed": 0, "n_steps": 5, "J": 12.5,
                  "k_counts": {"50": 0, "200": 3, "300": 2},
                  "k_trace": {"x": x, "k": [200, 300, 300, 200, 200], "rmse": [0.4, 0.9, 1.3,
                                                                             0.2, 0.3],
                              "error_k": 200, "draws": 7, "spearman": 0.8660254}}
    path = tmp_path / "trajectory.json"
    write_json_atomic(path, trajectory)
    p = fx["paths"]
    md_path, _ = report.build_report(
        tmp_path / "out", table_path=p["table"], horizon_path=p["horizon"],
        trajectory_png=p["trajectory"], evaluation_path=p["evaluation"],
        config={"name": "unit", "seed": 5, "sensor": "raytraced"}, stages=fx["stages"],
        trajectory_path=path)
    md = md_path.read_text()
    assert "Spearman correlation of k with the local error: +0.866" in md
    assert "k = 200: 3, k = 300: 2" in md and "k = 50" not in md.split("steps per k")[0][-60:]
    assert "(7 noise draws each, k = 200)" in md
    # 5 points in 5 stretches of 16 m: the middle one holds x = 0 with k 300 and 1.3 m
    assert "| -8.0 … 8.0 | 1 | 300.0 | 1.300 | 1.300 |" in md
    trajectory["k_trace"]["spearman"] = None
    write_json_atomic(path, trajectory)
    md_path, _ = report.build_report(
        tmp_path / "out2", table_path=p["table"], horizon_path=p["horizon"],
        trajectory_png=p["trajectory"], evaluation_path=p["evaluation"],
        config={"name": "unit", "seed": 5, "sensor": "raytraced"}, stages=fx["stages"],
        trajectory_path=path)
    assert "undefined (one of them is constant)" in md_path.read_text()


def test_trajectory_figure_with_the_k_trace_panel(tmp_path: Path) -> None:
    from fgraph_models.isac.experiments.figures import plot_trajectory
    from fgraph_models.isac.model.ckm import AnalyticCkm
    from fgraph_models.isac.model.config import IsacConfig
    from fgraph_models.isac.sensors.analytic import AnalyticSensor

    cfg = IsacConfig(n_steps=20)
    states = np.zeros((21, 4))
    states[:, 0] = cfg.desired_positions(20)[:, 0]
    k = np.array([200] * 10 + [300] * 10)
    trace = {"x": states[1::4, 0].tolist(), "k": k[::4].tolist(),
             "rmse": [0.1, 0.2, 0.5, 0.6, 0.7], "error_k": 200, "spearman": 0.7}
    paths = plot_trajectory(states, k, AnalyticCkm(AnalyticSensor()), cfg, tmp_path / "t",
                            resolution=4.0, k_trace=trace)
    plain = plot_trajectory(states, k, AnalyticCkm(AnalyticSensor()), cfg, tmp_path / "p",
                            resolution=4.0)
    import matplotlib.image as mpimg

    with_trace, without = mpimg.imread(paths[0]), mpimg.imread(plain[0])
    assert with_trace.shape[0] > 1.4 * without.shape[0]  # the extra panel below
