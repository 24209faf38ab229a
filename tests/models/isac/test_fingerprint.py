"""Cache keys that know the code: a changed source recomputes, per stage, and says so."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fgraph_models
from fgraph_models.isac.experiments.fingerprint import code_fingerprint, module_closure

MODELS = Path(fgraph_models.__file__).parent
PLANNER = "fgraph_models.isac.model.planning"


def test_closures_follow_what_each_piece_of_work_imports() -> None:
    loop = module_closure(["fgraph_models.isac.experiments.runs"])
    assert PLANNER in loop and "fgraph_models.isac.model.costs" in loop
    assert "fgraph.graph" in loop  # the library it runs on counts too
    for stage_code in (["fgraph_models.isac.learning.training"],
                       ["fgraph_models.isac.radio.dataset",
                        "fgraph_models.isac.experiments.pipeline.dataset_stage"]):
        closure = module_closure(stage_code)
        assert PLANNER not in closure, stage_code  # a planner change keeps these current
        assert "fgraph_models.isac" in closure  # the package __init__ counts, not its exports
    assert code_fingerprint(["fgraph_models.isac.experiments.runs"]) == code_fingerprint(
        ["fgraph_models.isac.experiments.runs"])
    with pytest.raises(ValueError, match="not a module"):
        module_closure(["fgraph_models.isac.no_such_module"])


def _copy_of_the_models(tmp_path: Path) -> Path:
    """A copy of the installed ``fgraph_models`` that a subprocess imports instead."""
    root = tmp_path / "src"
    shutil.copytree(MODELS, root / "fgraph_models",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _isac(root: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "fgraph_models.isac.cli.main", *args],
                          env=env, capture_output=True, text=True, timeout=600, cwd=root)


def _double_the_sensing_cost(root: Path) -> None:
    costs = root / "fgraph_models" / "isac" / "model" / "costs.py"
    text = costs.read_text()
    assert "return 0.5 * float(alpha) * k**2" in text
    costs.write_text(text.replace("return 0.5 * float(alpha) * k**2",
                                  "return 1.0 * float(alpha) * k**2"))


def test_a_doubled_sensing_cost_in_the_source_is_recomputed(tmp_path: Path) -> None:
    """``isac table --out DIR`` rerun into the same folder after J_sens doubled in the code
    prints the new J_sens, not the cached one."""
    root = _copy_of_the_models(tmp_path)
    out = tmp_path / "table"
    args = ("table", "--sensor", "analytic", "--steps", "3", "--horizon", "2", "--seeds", "2",
            "--methods", "fixed_k_400", "--out", str(out), "--no-progress")
    first = _isac(root, *args)
    assert first.returncode == 0, first.stderr
    before = json.loads((out / "table.json").read_text())["methods"]["fixed_k_400"]
    again = _isac(root, *args)  # same code: the stored shards are used
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "table.json").read_text())["methods"]["fixed_k_400"] == before
    _double_the_sensing_cost(root)
    changed = _isac(root, *args)
    assert changed.returncode == 0, changed.stderr
    after = json.loads((out / "table.json").read_text())["methods"]["fixed_k_400"]
    assert after["J_sens"]["mean"] == pytest.approx(2 * before["J_sens"]["mean"], rel=1e-12)
    assert after["J_est"] == before["J_est"]


def test_reproduce_reruns_only_the_stages_whose_code_changed(tmp_path: Path) -> None:
    """A changed cost function reruns the closed-loop stages (and the report that reads them),
    says that the code changed, and recomputes; nothing is skipped as current."""
    root = _copy_of_the_models(tmp_path)
    out = tmp_path / "run"
    args = ("reproduce", "--preset", "tiny", "--set", 'sensor="analytic"', "--out", str(out),
            "--workers", "1", "--no-progress")
    first = _isac(root, *args)
    assert first.returncode == 0, first.stderr
    table = json.loads((out / "table.json").read_text())["methods"]["fixed_k_400"]
    same = _isac(root, *args)
    assert same.returncode == 0, same.stderr
    assert same.stdout.count("skipped") == 4  # table, horizon, trajectory, report
    _double_the_sensing_cost(root)
    changed = _isac(root, *args)
    assert changed.returncode == 0, changed.stderr
    statuses = {line.split()[0]: line.split()[1] for line in changed.stdout.splitlines()
                if line.startswith("  ")}
    assert statuses == {"table": "ran", "horizon": "ran", "trajectory": "ran", "report": "ran"}
    assert "code changed" in changed.stderr
    new = json.loads((out / "table.json").read_text())["methods"]["fixed_k_400"]
    assert new["J_sens"]["mean"] == pytest.approx(2 * table["J_sens"]["mean"], rel=1e-12)
