"""Losses against closed forms, safe atomic checkpoints, resumption, refused inputs."""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from fgraph_models.isac.learning.checkpoints import load_state, save_state
from fgraph_models.isac.learning.training import TrainConfig, ckm_loss, gaussian_nll, train
from tests.models.isac.learned_fixtures import TINY_SIZES, tiny_config, tiny_dataset, tiny_models


def test_gaussian_nll_matches_the_paper_formula():
    rng = np.random.default_rng(0)
    log_var, err = rng.normal(size=(7, 2)), rng.normal(size=(7, 2))
    expected = sum(log_var[n, d] + err[n, d] ** 2 / np.exp(log_var[n, d])
                   for n in range(7) for d in range(2)) / (2 * 7)
    got = gaussian_nll(torch.tensor(log_var), torch.tensor(err))
    assert float(got) == pytest.approx(expected, rel=1e-12)
    # and torch's own Gaussian NLL (mean over the 2N entries, no constant) is half of ours·2/2N
    ref = torch.nn.GaussianNLLLoss(reduction="mean")(torch.zeros(7, 2), torch.tensor(err),
                                                    torch.exp(torch.tensor(log_var)))
    assert float(got) == pytest.approx(2 * float(ref), rel=1e-10)


def test_gaussian_nll_minimiser_is_the_mean_squared_error():
    """Closed form: for a constant σ², L_var is minimised at σ² = mean e² per axis."""
    rng = np.random.default_rng(1)
    err = torch.tensor(rng.normal(scale=[0.5, 2.0], size=(500, 2)))
    log_var = torch.log(err.square().mean(0)).repeat(500, 1).requires_grad_(True)
    gaussian_nll(log_var, err).backward()
    assert torch.allclose(log_var.grad.sum(0), torch.zeros(2, dtype=torch.float64), atol=1e-12)


def test_ckm_loss_matches_eq_loss_ckm():
    a, b = torch.randn(5, 2, dtype=torch.float64), torch.randn(5, 2, dtype=torch.float64)
    assert float(ckm_loss(a, b)) == pytest.approx(float(((a - b) ** 2).sum() / 10), rel=1e-12)


def test_checkpoint_round_trip(tmp_path):
    state = {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "epoch": 3, "note": "x"}
    save_state(tmp_path / "c.pt", state)
    back = load_state(tmp_path / "c.pt")
    assert back["epoch"] == 3 and torch.equal(back["model"]["w"], state["model"]["w"])
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary left behind


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_tampered_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "localizer.pt"
    with open(path, "wb") as f:
        pickle.dump({"model": _Exploit(marker)}, f, protocol=2)
    with pytest.raises(ValueError, match="refused"):
        load_state(path)
    assert not marker.exists()
    with pytest.raises(ValueError, match="does not exist"):
        load_state(tmp_path / "missing.pt")


def test_trained_folder_is_complete():
    out = tiny_models()
    names = sorted(p.name for p in out.iterdir())
    assert names == ["ckm.pt", "ckm.safetensors", "config.json", "localizer.pt"]
    state = load_state(out / "localizer.pt")
    assert state["stage"] == "stage2" and state["epoch"] == 1


def _params(path: Path) -> dict[str, torch.Tensor]:
    return load_state(path)["model"]


@pytest.mark.parametrize("k_balanced", [False, True])
def test_resume_equals_an_uninterrupted_run(tmp_path, monkeypatch, k_balanced):
    import fgraph_models.isac.learning.training as training

    data = tiny_dataset()
    options = {"k_balanced": k_balanced, "cosine_lr": k_balanced}
    full = train(data, tmp_path / "full", tiny_config(epochs=2, **options))
    resumed = tmp_path / "resumed"

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:  # killed right after stage-1 epoch 1 was checkpointed
        m.setattr(training, "_stage2", interrupt)
        with pytest.raises(KeyboardInterrupt):
            train(data, resumed, tiny_config(epochs=1, **options))
    assert load_state(resumed / "localizer.pt")["epoch"] == 1
    assert not (resumed / "ckm.pt").exists()
    train(data, resumed, tiny_config(epochs=2, **options))  # resumes at stage-1 epoch 2
    for name in ("localizer.pt", "ckm.pt"):
        a, b = _params(full / name), _params(resumed / name)
        assert a.keys() == b.keys()
        for key in a:
            assert torch.allclose(a[key].float(), b[key].float(), atol=1e-6), (name, key)


def test_a_damaged_checkpoint_is_named_moved_aside_and_trained_again(tmp_path, capsys):
    """Before: a truncated checkpoint stopped training with an error for good. Now it is named,
    kept as ``.corrupt`` and that part is trained again, to the same weights as a clean run."""
    data = tiny_dataset()
    clean = train(data, tmp_path / "clean", tiny_config(epochs=1))
    out = tmp_path / "m"
    train(data, out, tiny_config(epochs=1))
    good = (out / "localizer.pt").read_bytes()
    (out / "localizer.pt").write_bytes(good[: len(good) // 2])
    (out / "ckm.pt").unlink()
    train(data, out, tiny_config(epochs=1))
    err = capsys.readouterr().err
    assert f"checkpoint {out / 'localizer.pt'}" in err and "training that part again" in err
    assert (out / "localizer.pt.corrupt").is_file()
    a, b = _params(clean / "localizer.pt"), _params(out / "localizer.pt")
    for key in a:
        assert torch.allclose(a[key].float(), b[key].float(), atol=1e-6), key


def test_resuming_with_a_different_K_is_refused(tmp_path):
    out = tmp_path / "m"
    shutil.copytree(tiny_models(), out)
    with pytest.raises(ValueError, match="different model"):
        train(tiny_dataset(), out, tiny_config(k_values=(50, 100)))


def test_nan_channels_and_missing_data_are_refused(tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_dataset(), bad)
    with h5py.File(bad / "channels.h5", "r+") as f:
        cfr = f["stage1/cfr"][...]
        cfr[4, 0, 0] = np.nan
        f["stage1/cfr"][...] = cfr
    with pytest.raises(ValueError, match=r"\[stage1\]: cfr of sample 4 is NaN/inf"):
        train(bad, tmp_path / "m", tiny_config())
    with pytest.raises(ValueError, match=r"channels\.h5 does not exist"):
        train(tmp_path / "nowhere", tmp_path / "m2", tiny_config())
    assert TINY_SIZES["stage1"] == 24


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="backbone_depth"):
        TrainConfig(backbone_depth=50)
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="preset"):
        TrainConfig.preset("huge")
