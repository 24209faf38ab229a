"""The channel dataset: layout, metadata, outdoor positions, resumption after a kill, bad files."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sionna.rt")
h5py = pytest.importorskip("h5py")

from fgraph_models.isac.radio.dataset import (  # noqa: E402
    WORK_DIR_NAME,
    generate_dataset,
    load_split,
    make_tiny_dataset,
    read_metadata,
    scene_config_from_metadata,
)
from fgraph_models.isac.radio.dataset_presets import PRESETS, SPLITS, get_preset  # noqa: E402
from fgraph_models.isac.radio.scene import (  # noqa: E402
    SceneConfig,
    default_footprints,
    sample_outdoor_positions,
)

REPO = Path(__file__).resolve().parents[3]
SIZES = {"stage1": 12, "stage2": 6, "test": 6}  # 24 positions, 6 chunks of 4
SPP = 5000
CHUNK = 4
SEED = 11


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run (single-threaded tracing: bitwise reproducible)."""
    out = tmp_path_factory.mktemp("uninterrupted")
    return make_tiny_dataset(out, seed=SEED, sizes=SIZES, samples_per_src=SPP, chunk_size=CHUNK)


def test_layout_shapes_and_finite(reference):
    assert reference.name == "channels.h5"
    with h5py.File(reference, "r") as h5:
        assert sorted(h5) == sorted(SPLITS)
        for split, n in SIZES.items():
            assert h5[split]["positions"].shape == (n, 2)
            assert h5[split]["positions"].dtype == np.float64
            assert h5[split]["cfr"].shape == (n, 16, 400)
            assert h5[split]["cfr"].dtype == np.complex64
    for split, n in SIZES.items():
        data = load_split(reference, split)
        assert len(data) == n
        assert np.isfinite(data.cfr.view(np.float32)).all()
        assert (np.abs(data.cfr).max(axis=(1, 2)) > 0).all()
    assert not (reference.parent / WORK_DIR_NAME).exists()


def test_positions_outdoor_disjoint_and_from_the_seed(reference):
    pos = np.concatenate([load_split(reference, s).positions for s in SPLITS])
    fp = default_footprints()
    assert not fp.contains(pos).any()
    assert len(np.unique(pos, axis=0)) == len(pos)  # splits do not overlap
    expected = sample_outdoor_positions(len(pos), np.random.default_rng(SEED), fp)
    np.testing.assert_array_equal(pos, expected)


def test_metadata_is_complete(reference):
    meta = read_metadata(reference.parent)
    assert meta["seed"] == SEED
    assert meta["split_sizes"] == SIZES
    assert meta["scene_scene"] == "simple_street_canyon"
    assert meta["scene_bs_position"] == [-32.0, 12.0, 35.0]
    assert meta["scene_num_bs_antennas"] == 16
    assert meta["scene_carrier_frequency_hz"] == 3e9
    assert meta["scene_max_depth"] == 3 and meta["scene_diffraction"] is True
    assert meta["scene_samples_per_src"] == SPP
    assert meta["scene_me_height"] == 1.5
    assert meta["num_subcarriers"] == 400 and meta["subcarrier_spacing_hz"] == 250e3
    np.testing.assert_allclose(meta["subcarrier_offsets_hz"], (np.arange(400) - 200) * 250e3)
    assert meta["bs_element_offsets_m"].shape == (16, 3)
    assert meta["tx_power_dbm"] == 23.0 and meta["noise_psd_dbm_hz"] == -174.0
    assert meta["power_allocation"] == "uniform"
    np.testing.assert_allclose(meta["noise_variance_per_subcarrier"],
                               1e-3 * 10 ** (-17.4) * 250e3 / (10 ** (-0.7) / 400), rtol=1e-9)
    for pkg in ("sionna-rt", "mitsuba", "drjit", "numpy", "h5py"):
        assert meta["package_versions"][pkg] not in ("", "not installed")
    assert meta["rt_variant"].endswith("mono_polarized")
    config = scene_config_from_metadata(reference)
    assert config == replace(SceneConfig(), samples_per_src=SPP)


def _kill_after_first_chunk(out: Path) -> None:
    cmd = [sys.executable, "-m", "fgraph_models.isac.cli.data", "--out", str(out),
           "--preset", "tiny",
           "--positions", str(sum(SIZES.values())), "--seed", str(SEED),
           "--samples-per-src", str(SPP), "--chunk-size", str(CHUNK), "--threads", "1",
           "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    first = out / WORK_DIR_NAME / "chunk_00000.npy"
    deadline = time.monotonic() + 120
    while not first.exists():
        if proc.poll() is not None:
            raise AssertionError(f"dataset job ended early: {proc.stderr.read().decode()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("no chunk written within 120 s")
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stderr.close()


def test_resume_after_kill_matches_uninterrupted_run(reference, tmp_path):
    assert get_preset("tiny").scaled(sum(SIZES.values())) == SIZES
    out = tmp_path / "killed"
    _kill_after_first_chunk(out)
    work = out / WORK_DIR_NAME
    chunks = sorted(work.glob("chunk_*.npy"))
    assert not (out / "channels.h5").exists()
    assert 1 <= len(chunks) < 6, "the job was not interrupted"
    path = make_tiny_dataset(out, seed=SEED, sizes=SIZES, samples_per_src=SPP, chunk_size=CHUNK)
    assert not work.exists()
    for split in SPLITS:
        a, b = load_split(reference, split), load_split(path, split)
        np.testing.assert_array_equal(b.positions, a.positions)
        np.testing.assert_array_equal(b.cfr, a.cfr)
    # a rerun of a finished job is a no-op; a different plan is refused, naming the setting
    assert make_tiny_dataset(out, seed=SEED, sizes=SIZES, samples_per_src=SPP,
                             chunk_size=CHUNK) == path
    with pytest.raises(ValueError, match="'seed'"):
        make_tiny_dataset(out, seed=SEED + 1, sizes=SIZES, samples_per_src=SPP,
                          chunk_size=CHUNK)


def test_a_damaged_chunk_is_moved_aside_and_traced_again(reference, tmp_path, capsys):
    out = tmp_path / "killed"
    _kill_after_first_chunk(out)
    first = out / WORK_DIR_NAME / "chunk_00000.npy"
    data = first.read_bytes()
    first.write_bytes(data[: len(data) // 2])  # truncated
    path = make_tiny_dataset(out, seed=SEED, sizes=SIZES, samples_per_src=SPP, chunk_size=CHUNK)
    assert "dataset chunk" in capsys.readouterr().err
    for split in SPLITS:
        np.testing.assert_array_equal(load_split(path, split).cfr,
                                      load_split(reference, split).cfr)


def test_partial_work_with_another_plan_is_refused(tmp_path):
    work = tmp_path / WORK_DIR_NAME
    work.mkdir()
    (work / "plan.json").write_text(json.dumps({"seed": 0}))
    config = replace(SceneConfig(), samples_per_src=SPP)
    with pytest.raises(ValueError, match=r"plan\.json was made with a different"):
        generate_dataset(tmp_path, SIZES, seed=SEED, config=config, progress=False)


def test_missing_and_corrupt_files(reference, tmp_path):
    with pytest.raises(ValueError, match=r"nowhere/channels\.h5 does not exist"):
        load_split(tmp_path / "nowhere", "stage1")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "channels.h5").write_bytes(b"this is not hdf5" * 64)
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        load_split(junk, "stage1")
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    data = reference.read_bytes()
    (truncated / "channels.h5").write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=r"truncated|corrupt"):
        load_split(truncated, "test")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    with h5py.File(foreign / "channels.h5", "w") as h5:
        h5["x"] = 1
    with pytest.raises(ValueError, match="not an fgraph channel dataset"):
        read_metadata(foreign)
    with pytest.raises(ValueError, match="split must be one of"):
        load_split(reference, "train")


def test_nan_channel_is_named(reference, tmp_path):
    bad = tmp_path / "nan"
    bad.mkdir()
    shutil.copy(reference, bad / "channels.h5")
    with h5py.File(bad / "channels.h5", "r+") as h5:
        h5["stage2"]["cfr"][3, 5, 17] = np.complex64(np.nan)
    with pytest.raises(ValueError, match=r"\[stage2\]: cfr of sample 3 is NaN"):
        load_split(bad, "stage2")
    load_split(bad, "stage1")  # the other splits still load
    assert not np.isfinite(load_split(bad, "stage2", check_finite=False).cfr[3]).all()


def _copy_with(reference: Path, where: Path, edit) -> Path:
    where.mkdir()
    shutil.copy(reference, where / "channels.h5")
    with h5py.File(where / "channels.h5", "r+") as h5:
        edit(h5)
    return where


def test_one_loader_with_the_stricter_checks(reference, tmp_path):
    """The unified loader keeps both former loaders' checks: the training loader's empty-split
    refusal and the dataset loader's format and dtype checks (either one alone let a case
    through)."""
    def empty(h5):
        del h5["test"]
        group = h5.create_group("test")
        group.create_dataset("positions", shape=(0, 2), dtype=np.float64)
        group.create_dataset("cfr", shape=(0, 16, 400), dtype=np.complex64)

    def complex128(h5):
        cfr = h5["stage1"]["cfr"][...].astype(np.complex128)
        del h5["stage1"]["cfr"]
        h5["stage1"]["cfr"] = cfr

    def unformatted(h5):
        del h5.attrs["format"]

    with pytest.raises(ValueError, match=r"\[test\] is empty"):
        load_split(_copy_with(reference, tmp_path / "empty", empty), "test")
    with pytest.raises(ValueError, match="expected complex64, got complex128"):
        load_split(_copy_with(reference, tmp_path / "c128", complex128), "stage1")
    with pytest.raises(ValueError, match="not an fgraph channel dataset"):
        load_split(_copy_with(reference, tmp_path / "plain", unformatted), "stage1")
    with pytest.raises(ValueError, match="holds no sample"):
        load_split(reference, "stage1", indices=np.array([], dtype=np.int64))
    first = load_split(reference, "stage1", indices=slice(0, 2))
    assert len(first) == 2 and first.cfr.dtype == np.complex64


def test_presets_and_bad_sizes(tmp_path):
    paper = get_preset("paper")
    assert (paper.stage1, paper.stage2) == (15000, 5000) and paper.test > 0
    for preset in PRESETS.values():
        sizes = preset.scaled(1000)
        assert sum(sizes.values()) == 1000 and min(sizes.values()) >= 1
    with pytest.raises(ValueError, match="unknown dataset preset"):
        get_preset("huge")
    with pytest.raises(ValueError, match=r"sizes\['test'\]"):
        generate_dataset(tmp_path, {"stage1": 4, "stage2": 4, "test": 0}, seed=0)
    with pytest.raises(ValueError, match="expected keys"):
        generate_dataset(tmp_path, {"train": 4}, seed=0)
