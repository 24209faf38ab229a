"""Input representations: band selection, shapes, closed-form delay peaks, noise floor vs k."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph_models.isac.radio.features import (
    FeatureConfig,
    band_mask,
    band_slice,
    band_window,
    make_features,
    reference_amplitude,
)

SPACING = 250e3


def single_path(tau: float, amplitude: float = 1.0, n: int = 1) -> np.ndarray:
    """CFR of one path at broadside with absolute delay tau, baseband offsets (i - 200)·Δf."""
    f = (np.arange(400) - 200) * SPACING
    h = amplitude * np.exp(-2j * np.pi * f * tau)
    return np.broadcast_to(h, (n, 16, 400)).astype(np.complex64)


def test_band_is_the_k_central_subcarriers():
    assert band_slice(400) == slice(0, 400)
    assert band_slice(50) == slice(175, 225)
    mask = band_mask(np.array([50, 400, 101]))
    assert mask.sum(axis=1).tolist() == [50, 400, 101]
    assert np.array_equal(np.flatnonzero(mask[0]), np.arange(175, 225))
    with pytest.raises(ValueError, match="k"):
        band_slice(401)
    with pytest.raises(ValueError, match="k"):
        band_mask(np.array([0]))


@pytest.mark.parametrize("representation,shape", [("raw", (2, 16, 400)),
                                                  ("angle_delay", (2, 16, 128))])
def test_shapes_are_fixed_for_every_k(representation, shape):
    cfg = FeatureConfig(representation)
    x = make_features(single_path(300e-9, n=3), np.array([50, 200, 400]), cfg)
    assert x.shape == (3, *shape) and x.dtype == np.float32
    cfg_k = FeatureConfig(representation, k_channel=True)
    xk = make_features(single_path(300e-9, n=3), np.array([50, 200, 400]), cfg_k)
    assert xk.shape == (3, shape[0] + 1, *shape[1:])
    assert np.allclose(xk[:, 2, 0, 0], [0.125, 0.5, 1.0])


@pytest.mark.parametrize("representation", ["raw", "angle_delay"])
def test_nothing_outside_the_band_leaks_in(representation):
    rng = np.random.default_rng(0)
    h = (rng.standard_normal((2, 16, 400)) + 1j * rng.standard_normal((2, 16, 400))).astype(
        np.complex64)
    g = h.copy()
    g[:, :, :175] = 7.0  # change everything outside the k = 50 band
    g[:, :, 225:] = -3.0j
    cfg = FeatureConfig(representation)
    k = np.array([50, 50])
    assert np.array_equal(make_features(h, k, cfg), make_features(g, k, cfg))


@pytest.mark.parametrize("window", ["none", "hann"])
@pytest.mark.parametrize("k", [50, 200, 400])
def test_delay_peak_at_the_absolute_delay_with_k_independent_height(k, window):
    """Closed form: one path of amplitude a at delay τ → peak a in bin τ / 10 ns, beam 8."""
    tau, a = 370e-9, 0.5
    x = make_features(single_path(tau, a), np.array([k]), FeatureConfig(window=window))
    mag = x[0, 0]
    beam, delay_bin = np.unravel_index(np.argmax(mag), mag.shape)
    assert beam == 8  # broadside is the centre of the fft-shifted angle axis
    assert delay_bin == 37  # 370 ns on the fixed 10 ns grid, for every k
    assert mag[beam, delay_bin] == pytest.approx(a, rel=1e-4)


@pytest.mark.parametrize("k", [50, 400])
def test_oversampled_delay_grid_puts_the_peak_at_tau_over_5ns(k):
    x = make_features(single_path(370e-9, 0.5), np.array([k]), FeatureConfig(delay_oversampling=2))
    mag = x[0, 0]
    assert np.unravel_index(np.argmax(mag), mag.shape) == (8, 74)
    assert mag[8, 74] == pytest.approx(0.5, rel=1e-4)


@pytest.mark.parametrize("window", ["none", "hann"])
def test_noise_floor_falls_as_one_over_k(window):
    """Monte Carlo: E|map|² of CN(0, σ²) noise is σ² Σw²/16 (antenna and weighted band means).

    Flat weights w = 1/k give σ²/(16 k); the Hann taper gives ≈ 1.5 σ²/(16 k).
    """
    rng = np.random.default_rng(1)
    n, sigma2 = 200, 2.0
    w = np.sqrt(sigma2 / 2) * (rng.standard_normal((n, 16, 400))
                               + 1j * rng.standard_normal((n, 16, 400)))
    for k in (50, 400):
        cfg = FeatureConfig(window=window)
        power = make_features(w.astype(np.complex64), np.full(n, k), cfg)[:, 0] ** 2
        weights = band_window(np.array([k]))[0] if window == "hann" else np.full(k, 1 / k)
        expected = sigma2 * np.sum(weights**2) / 16
        # |map|² of complex Gaussian noise is exponential: SE of the mean = mean / sqrt(N_eff);
        # beams are independent, delay bins are correlated over 400 / k bins of the 128 kept
        n_eff = n * 16 * 128 * k / 400
        assert abs(power.mean() - expected) < 5 * expected / np.sqrt(n_eff)


def test_bad_input_is_refused_by_name():
    cfg = FeatureConfig()
    h = single_path(1e-7, n=2).copy()
    h[1, 3, 5] = np.nan
    with pytest.raises(ValueError, match=r"cfr_noisy has NaN .* samples \[1\]"):
        make_features(h, np.array([50, 50]), cfg)
    with pytest.raises(ValueError, match="cfr_noisy must have shape"):
        make_features(np.zeros((2, 8, 400), np.complex64), np.array([50, 50]), cfg)
    with pytest.raises(ValueError, match="k must have shape"):
        make_features(single_path(1e-7, n=2), np.array([50]), cfg)
    with pytest.raises(ValueError, match="representation"):
        FeatureConfig("spectrogram")
    with pytest.raises(ValueError, match="delay_oversampling"):
        FeatureConfig(delay_oversampling=0)
    with pytest.raises(ValueError, match="window"):
        FeatureConfig(window="kaiser")
    with pytest.raises(ValueError, match="ref"):
        FeatureConfig(ref=0.0)
    with pytest.raises(ValueError, match="cfr"):
        reference_amplitude(np.zeros((2, 16, 400), np.complex64))


def test_coordinate_planes_hold_bin_positions():
    cfg = FeatureConfig(coord_channels=True, k_channel=True)
    assert cfg.in_channels == 5
    x = make_features(single_path(2e-7, n=2), np.array([50, 400]), cfg)
    assert np.allclose(x[:, 2], [[[0.125]], [[1.0]]])
    assert np.allclose(x[0, 3, :, 0], np.linspace(-1, 1, 16))
    assert np.allclose(x[1, 4, 5, :], np.linspace(0, 1, 128))


@pytest.mark.parametrize("smoothing", ["triangle", "binomial5"])
def test_delay_smoothing_is_the_circular_binomial_filter_of_the_power_profile(smoothing):
    """Brute force: the smoothed map equals sqrt of the circularly convolved |profile|² of the
    unsmoothed transform over the whole periodic grid (n_delay = 400 on the 10 ns grid)."""
    rng = np.random.default_rng(3)
    h = (rng.standard_normal((3, 16, 400)) + 1j * rng.standard_normal((3, 16, 400)))
    k = np.array([50, 250, 400])
    plain = make_features(h.astype(np.complex64), k, FeatureConfig(n_delay=400))[:, 0]
    smooth = make_features(h.astype(np.complex64), k,
                           FeatureConfig(n_delay=400, delay_smoothing=smoothing))[:, 0]
    taps = {"triangle": [1, 2, 1], "binomial5": [1, 4, 6, 4, 1]}[smoothing]
    taps = np.array(taps, float) / sum(taps)
    half = len(taps) // 2
    power = plain.astype(float) ** 2
    expected = sum(t * np.roll(power, half - j, axis=-1) for j, t in enumerate(taps))
    np.testing.assert_allclose(smooth ** 2, expected, rtol=2e-5, atol=1e-12)
    # the filter sums to one: the total power over the periodic grid is kept
    np.testing.assert_allclose((smooth.astype(float) ** 2).sum(-1), power.sum(-1), rtol=1e-5)


def test_delay_smoothing_removes_the_sidelobe_alternation_of_the_full_band():
    """One path, k = 400, 5 ns grid: point samples alternate between sidelobe peaks and nulls
    (every other bin is a null of the sinc, period 2 bins); [1/4, 1/2, 1/4] has a zero at that
    frequency, so far from the peak the smoothed power profile no longer alternates, while the
    peak stays at τ / 5 ns."""
    h = single_path(370e-9)
    k = np.array([400])
    plain = make_features(h, k, FeatureConfig(delay_oversampling=2))[0, 0, 8]
    smooth = make_features(h, k, FeatureConfig(delay_oversampling=2,
                                               delay_smoothing="triangle"))[0, 0, 8]
    assert np.argmax(plain) == np.argmax(smooth) == 74
    far = slice(84, 120)  # 50-230 ns after the peak: sidelobes only
    alternation = lambda p: np.abs(np.diff(p[far] ** 2, n=2)).mean() / (p[far] ** 2).mean()  # noqa: E731
    assert alternation(plain) > 1.0  # nulls next to sidelobe peaks
    assert alternation(smooth) < 0.1 * alternation(plain)
