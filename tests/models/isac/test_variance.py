"""``isac variance``: the spread by source against hand-worked and Monte Carlo values, bad
input named before anything runs, and the tiny study end to end (budget stop, resume, skip)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fgraph_models.isac.experiments.variance import (
    VarianceStudy,
    summarize_variance,
    variance_markdown,
)

REPO = Path(__file__).resolve().parents[3]


def _models(J: dict[str, np.ndarray], rmse: float = 0.5) -> dict[int, dict]:
    """Per-model records from cost matrices ``J[method] (R, S)`` (J_est = J, others 0)."""
    R, S = next(iter(J.values())).shape
    return {r: {"records": [{"seed": s, "method": m, "J": float(J[m][r, s]),
                             "J_est": float(J[m][r, s]), "J_ctrl": 0.0, "J_sens": 0.0}
                            for m in J for s in range(S)],
                "evaluation": {"per_k": {"200": {"rmse": rmse}, "400": {"rmse": rmse}}}}
            for r in range(R)}


def test_spread_by_source_by_hand():
    aif = np.array([[1.0, 3.0], [5.0, 7.0]])
    J = {"aif": aif, "prior_k_aif_u": 2 * aif, "fixed_k_50": aif + 1.0,
         "fixed_k_400": np.array([[0.5, 4.0], [6.0, 9.0]])}
    study = VarianceStudy([0, 1], 2, 10, list(J))
    out = summarize_variance(_models(J), study)
    j = out["methods"]["aif"]["J"]
    # within-model sample variances 2 and 2; model means 2 and 6
    assert j["mean"] == 4.0
    assert j["sd_closed_loop_seed"] == pytest.approx(np.sqrt(2.0), rel=1e-12)
    assert j["sd_between_model_means"] == pytest.approx(np.sqrt(8.0), rel=1e-12)
    assert j["sd_training_seed"] == pytest.approx(np.sqrt(8.0 - 2.0 / 2), rel=1e-12)
    assert j["per_model"]["1"]["runs"] == [5.0, 7.0]
    v0, v1 = out["verdicts"]["0"], out["verdicts"]["1"]
    # model 0: fixed_k_400 mean 2.25 against fixed_k_50's 3; AIF 2 → −11.1 %, lower on seed 1
    assert v0["best_fixed"] == "fixed_k_400" and v0["best_fixed_J"] == 2.25
    assert v0["gap_rel"] == pytest.approx(-0.25 / 2.25, rel=1e-12)
    assert v0["aif_lower_on_seeds"] == 1
    assert v1["best_fixed"] == "fixed_k_50" and v1["aif_lower_on_seeds"] == 2
    assert v0["J_est_reduction_vs_prior_k"] == pytest.approx(0.5, rel=1e-12)
    md = variance_markdown(out)
    assert "| AIF (proposed) | 4.00 | " in md and "-11.1 %" in md and "1 of 2" in md


def test_spread_by_source_recovers_known_components_by_monte_carlo():
    """J[r, s] = μ + a_r + e_rs with sd(a) = 3, sd(e) = 1: over 400 models × 50 seeds the
    estimates land within a few standard errors of the truth (≈ 0.11 and 0.004 here)."""
    rng = np.random.default_rng(7)
    R, S = 400, 50
    aif = 10 + 3.0 * rng.standard_normal((R, 1)) + 1.0 * rng.standard_normal((R, S))
    J = {"aif": aif, "fixed_k_400": aif + 1.0}
    out = summarize_variance(_models(J), VarianceStudy(range(R), S, 10, list(J)))
    j = out["methods"]["aif"]["J"]
    assert j["sd_closed_loop_seed"] == pytest.approx(1.0, abs=0.02)
    assert j["sd_training_seed"] == pytest.approx(3.0, abs=0.35)
    assert out["gap_rel"]["max"] < 0  # AIF is lower by 1 on every run


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"training_seeds": [0]}, "at least 2 distinct"),
    ({"training_seeds": [1, 1]}, "at least 2 distinct"),
    ({"seeds": 1}, "--seeds must be at least 2"),
    ({"n_steps": 0}, "--n-steps"),
    ({"methods": ["aif", "prior_k_aif_u"]}, "fixed_k"),
])
def test_bad_study_sizes_are_named(kwargs, match):
    args = {"training_seeds": [0, 1], "seeds": 2, "n_steps": 5, "methods": ["aif", "fixed_k_50"],
            **kwargs}
    with pytest.raises(ValueError, match=match):
        VarianceStudy(**args)


def test_missing_runs_are_named():
    J = {"aif": np.ones((2, 2)), "fixed_k_50": np.ones((2, 2))}
    models = _models(J)
    models[1]["records"] = [r for r in models[1]["records"] if r["seed"] == 0]
    with pytest.raises(ValueError, match=r"training seed 1 has no 'aif' runs for .*\[1\]"):
        summarize_variance(models, VarianceStudy([0, 1], 2, 5, list(J)))


def _cli(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "fgraph_models.isac.cli.main", "variance", "--preset", "tiny",
            "--training-seeds", "2", "--seeds", "2", "--n-steps", "3", "--methods",
            "aif,prior_k_aif_u,fixed_k_50,fixed_k_400", "--workers", "2", "--no-progress",
            "--out", str(out), *extra]


def test_cli_refuses_bad_arguments_before_running(tmp_path: Path):
    for extra, message in ((["--training-seeds", "1"], "--training-seeds must be at least 2"),
                           (["--budget-min", "0"], "--budget-min must be positive"),
                           (["--methods", "aif,magic"], "magic")):
        args = _cli(tmp_path / "v", *extra)
        # the later option wins in argparse: the bad value replaces the default one
        proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert message in proc.stderr
        assert not (tmp_path / "v").exists()


@pytest.mark.slow
def test_tiny_study_stops_at_its_budget_resumes_and_then_skips(tmp_path: Path):
    pytest.importorskip("sionna.rt")
    out = tmp_path / "study"
    stopped = subprocess.run(_cli(out, "--budget-min", "0.001"), cwd=REPO, capture_output=True,
                             text=True, timeout=900)
    assert stopped.returncode == 3, stopped.stderr[-3000:]
    partial = json.loads((out / "variance.json").read_text())
    assert not partial["complete"] and "time budget" in partial["stopped"]
    assert partial["training_seeds"] == []
    assert list((out / "stages" / "dataset").glob("*/MANIFEST.json"))  # the first stage ran
    assert not (out / "stages" / "training").exists()
    done = subprocess.run(_cli(out), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "variance.json").read_text())
    assert summary["complete"] and summary["training_seeds"] == [0, 1]
    assert len(list((out / "stages" / "training").glob("*/MANIFEST.json"))) == 2
    assert len(list((out / "stages" / "dataset").glob("*/MANIFEST.json"))) == 1  # shared
    runs = summary["methods"]["aif"]["J"]["per_model"]
    assert runs["0"]["runs"] != runs["1"]["runs"]  # two different trained models
    manifests = {p: p.stat().st_mtime_ns for p in out.glob("stages/*/*/MANIFEST.json")}
    again = subprocess.run(_cli(out), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in manifests} == manifests  # nothing reran
    rerun = json.loads((out / "variance.json").read_text())
    for key in ("methods", "verdicts", "gap_rel"):
        assert rerun[key] == summary[key]
