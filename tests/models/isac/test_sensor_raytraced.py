"""Ray-traced sensor: one batched trace, fresh noise of the stated variance, F_loc on each band."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("sionna.rt")

from fgraph_models.isac.radio.channels import NoiseModel, band
from fgraph_models.isac.radio.scene import SceneConfig, StreetCanyon
from fgraph_models.isac.sensors import RowStreams, Sensor, make_sensor
from fgraph_models.isac.sensors.raytraced import RaytracedSensor

POSITIONS = np.array([[-45.0, 0.0], [-10.0, 3.0], [5.0, -6.0], [25.0, 1.0], [48.0, -2.0]])
K = np.array([50, 100, 200, 300, 400])


class RecordingLocalizer:
    """Returns a known function of its inputs and keeps them for inspection."""

    k_values = np.array([50, 100, 150, 200, 250, 300, 350, 400])

    def __init__(self, bad_row: int | None = None) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []
        self.bad_row = bad_row

    def predict(self, cfr_noisy, k):
        self.calls.append((np.array(cfr_noisy), np.array(k)))
        n = len(k)
        y = np.column_stack([np.arange(n, dtype=float), -np.arange(n, dtype=float)])
        var = np.column_stack([k / 100.0, k / 50.0]).astype(float)
        if self.bad_row is not None:
            var[self.bad_row, 0] = np.nan
        return y, var


@pytest.fixture(scope="module")
def canyon() -> StreetCanyon:
    return StreetCanyon(SceneConfig(samples_per_src=5000))


def test_measure_traces_all_runs_once_and_adds_the_stated_noise(canyon):
    loc = RecordingLocalizer()
    sensor = RaytracedSensor(loc, canyon=canyon)
    assert isinstance(sensor, Sensor)
    calls = []
    solve = canyon.solve

    def counting_solve():
        calls.append(canyon._num_rx)
        return solve()

    canyon.solve = counting_solve
    try:
        y, cov = sensor.measure(POSITIONS, K, np.random.default_rng(0))
    finally:
        del canyon.solve
    assert calls == [5]  # one PathSolver call for all five runs
    (noisy, k_seen), = loc.calls
    assert noisy.shape == (5, 16, 400) and noisy.dtype == np.complex64
    np.testing.assert_array_equal(k_seen, K)
    clean = sensor.channels(POSITIONS)
    w = (noisy - clean).astype(np.complex128).ravel()
    var = NoiseModel().noise_variance()
    assert abs(np.mean(np.abs(w) ** 2) - var) < 4 * var / math.sqrt(w.size)
    # the noise dominates nothing: per-subcarrier SNR of the true channel is tens of dB
    assert np.mean(np.abs(clean) ** 2) > 100 * var
    # y and Σ_loc = diag(var) are the localizer's outputs
    np.testing.assert_array_equal(y, [[0, 0], [1, -1], [2, -2], [3, -3], [4, -4]])
    np.testing.assert_allclose(cov[:, 0, 0], K / 100) and np.testing.assert_allclose(
        cov[:, 1, 1], K / 50)
    np.testing.assert_array_equal(cov[:, 0, 1], 0.0)
    np.testing.assert_array_equal(cov[:, 1, 0], 0.0)
    assert sensor.last_times.trace > 0 and sensor.last_times.localize >= 0


def test_fresh_noise_each_step_and_per_run_streams(canyon):
    loc = RecordingLocalizer()
    sensor = RaytracedSensor(loc, canyon=canyon)
    rng = np.random.default_rng(1)
    sensor.measure(POSITIONS, K, rng)
    sensor.measure(POSITIONS, K, rng)
    first, second = loc.calls[0][0], loc.calls[1][0]
    assert not np.array_equal(first, second)
    # with per-run streams, run 2's noise does not depend on the other runs in the batch
    streams = RowStreams([np.random.default_rng(100 + i) for i in range(5)])
    sensor.measure(POSITIONS, K, streams)
    alone = RowStreams([np.random.default_rng(102)])
    sensor.measure(POSITIONS[2:3], K[2:3], alone)
    batch_noise = loc.calls[2][0][2] - sensor.channels(POSITIONS)[2]
    alone_noise = loc.calls[3][0][0] - sensor.channels(POSITIONS[2:3])[0]
    scale = math.sqrt(NoiseModel().noise_variance())
    np.testing.assert_allclose(batch_noise, alone_noise, atol=1e-3 * scale + 1e-4 * np.abs(
        sensor.channels(POSITIONS[2:3])).max())


def test_bad_input_is_named(canyon):
    sensor = RaytracedSensor(RecordingLocalizer(), canyon=canyon)
    inside = POSITIONS.copy()
    inside[3] = [0.0, 20.0]
    with pytest.raises(ValueError, match=r"positions\[3\].*building_4"):
        sensor.measure(inside, K, np.random.default_rng(0))
    with pytest.raises(ValueError, match="outside the support"):
        sensor.measure(POSITIONS, np.array([50, 100, 200, 300, 450]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="k must have shape"):
        sensor.measure(POSITIONS, K[:3], np.random.default_rng(0))
    bad = RaytracedSensor(RecordingLocalizer(bad_row=2), canyon=canyon)
    with pytest.raises(ValueError, match="run 2 is not finite"):
        bad.measure(POSITIONS, K, np.random.default_rng(0))
    with pytest.raises(ValueError, match="predict"):
        RaytracedSensor(object(), canyon=canyon)
    with pytest.raises(ValueError, match="models_dir"):
        make_sensor("raytraced")


@pytest.mark.slow
def test_registry_builds_the_sensor_with_a_trained_localizer(tmp_path):
    """Ray tracing → noise → a trained F_loc (the learned-model tests' tiny models, shared and
    built once per test process) → (y, Σ), through ``make_sensor("raytraced", models_dir=…)``."""
    pytest.importorskip("torch")
    from fgraph_models.isac.radio.dataset import make_tiny_dataset
    from tests.models.isac.learned_fixtures import tiny_models

    models = tiny_models()
    data = make_tiny_dataset(tmp_path, sizes={"stage1": 1, "stage2": 1, "test": 1},
                             samples_per_src=3000)
    sensor = make_sensor("raytraced", models_dir=str(models), data_dir=str(data.parent))
    assert isinstance(sensor, RaytracedSensor)
    assert sensor.canyon.config == SceneConfig(samples_per_src=3000)  # traced like the data
    sensor = make_sensor("raytraced", models_dir=str(models), samples_per_src="5000")
    assert sensor.canyon.config.samples_per_src == 5000
    y, cov = sensor.measure(POSITIONS, K, np.random.default_rng(3))
    assert y.shape == (5, 2) and cov.shape == (5, 2, 2)
    assert np.isfinite(y).all() and (np.diagonal(cov, axis1=1, axis2=2) > 0).all()
    # F_loc sees each run's own band: the same noisy CFR outside a run's band changes nothing
    clean = sensor.channels(POSITIONS[:1])
    noisy = clean + np.complex64(1e-7)
    y1, v1 = sensor.localizer.predict(noisy, K[:1])
    outside = noisy.copy()
    keep = band(outside, 50).copy()
    outside[...] = 0
    outside[..., 175:225] = keep
    y2, v2 = sensor.localizer.predict(outside, K[:1])
    np.testing.assert_allclose(y1, y2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v1, v2, rtol=1e-5)
