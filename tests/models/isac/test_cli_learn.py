"""``isac train`` and ``isac evaluate`` end to end on a tiny synthetic dataset."""

from __future__ import annotations

import json

import pytest

from fgraph_models.isac.cli.main import main
from tests.models.isac.learned_fixtures import tiny_dataset


def test_train_then_evaluate(tmp_path):
    data, models, out = tiny_dataset(), tmp_path / "models", tmp_path / "eval"
    assert main(["train", "--data", str(data), "--out", str(models), "--preset", "tiny",
                 "--threads", "1"]) == 0
    assert (models / "ckm.safetensors").is_file()
    assert json.loads((models / "config.json").read_text())["complete"] is True
    assert main(["evaluate", "--data", str(data), "--models", str(models), "--out", str(out),
                 "--map-k", "200"]) == 0
    assert set(json.loads((out / "evaluation.json").read_text())) == {"per_k", "ckm"}
    assert (out / "variance_map_k200.png").is_file()


def test_missing_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"channels\.h5 does not exist"):
        main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m"), "--preset", "tiny"])
