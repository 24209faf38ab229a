"""The learned callbacks: F_loc's batched predict and the numpy CKM (== torch)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from fgraph_models.isac.learning.callbacks import load_ckm, load_localizer
from fgraph_models.isac.learning.checkpoints import load_state
from fgraph_models.isac.learning.nets import LocalizationCkm
from fgraph_models.isac.learning.noise import add_noise
from fgraph_models.isac.learning.training import ckm_inputs
from fgraph_models.isac.radio.dataset import load_split, noise_variance
from tests.models.isac.learned_fixtures import tiny_dataset, tiny_models

K = (50, 100, 150, 200, 250, 300, 350, 400)


def test_localizer_predicts_positions_and_positive_variances():
    loc = load_localizer(tiny_models(), K)
    test = load_split(tiny_dataset(), "test")
    rng = np.random.default_rng(0)
    noisy = add_noise(test.cfr, noise_variance(tiny_dataset()), rng)
    k = rng.choice(K, len(test))
    pos, var = loc.predict(noisy, k)
    assert pos.shape == var.shape == (len(test), 2)
    assert np.all(np.isfinite(pos)) and np.all(var > 0)
    # batching does not change the answer, and each sample only sees its own band
    loc.batch_size = 3
    pos3, var3 = loc.predict(noisy, k)
    assert np.allclose(pos, pos3, atol=1e-5) and np.allclose(var, var3, rtol=1e-5)
    one, _ = loc.predict(noisy[:1], k[:1])
    assert np.allclose(one, pos[:1], atol=1e-5)


def test_localizer_refuses_bad_input():
    loc = load_localizer(tiny_models())
    cfr = load_split(tiny_dataset(), "test").cfr[:2].copy()
    with pytest.raises(ValueError, match=r"outside the support"):
        loc.predict(cfr, np.array([50, 75]))
    cfr[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="cfr_noisy has NaN"):
        loc.predict(cfr, np.array([50, 50]))


def test_checkpoint_for_a_different_K_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"trained for K = \[50, 100, .*requested"):
        load_localizer(tiny_models(), (50, 100, 200))
    with pytest.raises(ValueError, match="trained for K"):
        load_ckm(tiny_models(), (50, 400))
    with pytest.raises(ValueError, match="does not exist"):
        load_ckm(tmp_path / "nothing")


def test_numpy_ckm_equals_the_torch_ckm():
    models = tiny_models()
    ckm = load_ckm(models, K)
    net = LocalizationCkm()
    net.load_state_dict(load_state(models / "ckm.pt")["model"])
    rng = np.random.default_rng(2)
    positions = np.column_stack([rng.uniform(-50, 50, 80), rng.uniform(-10, 10, 80)])
    k = rng.choice(K, 80)
    with torch.no_grad():
        ref = net(torch.from_numpy(ckm_inputs(positions, k, ckm.centre, ckm.scale))).numpy()
    assert np.allclose(ckm.log_variances(positions, k), ref, atol=1e-5)
    assert np.allclose(ckm(positions, k), np.exp(ref), rtol=1e-4)
    with pytest.raises(ValueError, match="outside the support"):
        ckm(positions[:1], np.array([60]))
    with pytest.raises(ValueError, match=r"positions must have shape \(n, 2\)"):
        ckm(positions[:, :1], k)


def test_corrupt_ckm_weights_are_refused(tmp_path):
    out = tmp_path / "m"
    shutil.copytree(tiny_models(), out)
    (out / "ckm.safetensors").write_bytes(b"\x80\x04not a safetensors file")
    with pytest.raises(ValueError, match="corrupt"):
        load_ckm(out)
    (out / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_localizer(out)
