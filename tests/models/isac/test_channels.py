"""Band selection, the noise model (closed form and Monte Carlo), and the traced CFR."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgraph_models.isac.radio.channels import (
    SUBCARRIER_COUNTS,
    NoiseModel,
    add_noise,
    band,
    band_mask,
    band_slice,
    subcarrier_offsets,
)


def test_offsets_follow_sionna_convention():
    f = subcarrier_offsets()
    assert f.shape == (400,)
    assert f[0] == -200 * 250e3 and f[200] == 0.0 and f[-1] == 199 * 250e3
    np.testing.assert_allclose(np.diff(f), 250e3)


@pytest.mark.parametrize("k", SUBCARRIER_COUNTS)
def test_band_is_the_k_central_subcarriers(k):
    cfr = np.broadcast_to(np.arange(400), (3, 16, 400))
    b = band(cfr, k)
    assert b.shape == (3, 16, k)
    idx = b[0, 0]
    np.testing.assert_array_equal(idx, np.arange((400 - k) // 2, (400 - k) // 2 + k))
    # centred: as many subcarriers on each side of the band
    assert idx[0] == 400 - 1 - idx[-1]
    # bandwidth k·Δf, nested bands
    f = subcarrier_offsets()[idx]
    assert math.isclose(f[-1] - f[0] + 250e3, k * 250e3)
    if k > 50:
        assert set(band(cfr, k - 50)[0, 0]) < set(idx)


def test_band_mask_matches_band():
    ks = np.array(SUBCARRIER_COUNTS)
    mask = band_mask(ks)
    for row, k in zip(mask, ks):
        np.testing.assert_array_equal(np.flatnonzero(row), np.arange(400)[band_slice(int(k))])


@pytest.mark.parametrize("k", [0, 401, -5, 2.5, True])
def test_k_outside_support_is_refused(k):
    with pytest.raises(ValueError, match="k"):
        band(np.zeros((1, 16, 400), np.complex64), k)
    if isinstance(k, int) and not isinstance(k, bool):
        with pytest.raises(ValueError, match="outside the support"):
            band_mask(np.array([50, k]))


def test_noise_variance_closed_form():
    noise = NoiseModel()
    p_sc = 10 ** ((23 - 30) / 10) / 400  # W per subcarrier
    n_sc = 10 ** ((-174 - 30) / 10) * 250e3  # W per subcarrier
    assert math.isclose(noise.noise_variance(), n_sc / p_sc, rel_tol=1e-12)
    assert math.isclose(10 * math.log10(noise.noise_variance()), -174 + 53.98 - 23 + 26.02,
                        abs_tol=0.01)
    concentrated = NoiseModel(allocation="band")
    np.testing.assert_allclose(concentrated.noise_variance(np.array([50, 400])),
                               [n_sc / (0.19952623 / 50), n_sc / (0.19952623 / 400)], rtol=1e-6)
    with pytest.raises(ValueError, match="needs k"):
        concentrated.noise_variance()
    with pytest.raises(ValueError, match="allocation"):
        NoiseModel(allocation="water-filling")


def test_add_noise_is_circular_gaussian_with_the_stated_variance():
    noise = NoiseModel()
    var = noise.noise_variance()
    h = np.full((2000, 16, 50), 1e-5 + 2e-5j, np.complex64)
    rng = np.random.default_rng(3)
    y = add_noise(h, rng, noise)
    assert y.dtype == np.complex64 and y.shape == h.shape
    w = (y - h).astype(np.complex128).ravel()
    n = w.size
    # E|w|² = σ², se of the sample mean of |w|² (exponential, sd σ²) is σ²/√n
    assert abs(np.mean(np.abs(w) ** 2) - var) < 4 * var / math.sqrt(n)
    # circular: E w = 0, E w² = 0, real and imaginary parts each σ²/2
    assert abs(np.mean(w)) < 4 * math.sqrt(var / n)
    assert abs(np.mean(w * w)) < 4 * var / math.sqrt(n)
    assert abs(np.mean(w.real ** 2) - var / 2) < 4 * var / math.sqrt(2 * n)
    # fresh noise on every call, reproducible from the seed
    y2 = add_noise(h, rng, noise)
    assert not np.array_equal(y, y2)
    np.testing.assert_array_equal(y, add_noise(h, np.random.default_rng(3), noise))


def test_add_noise_per_sample_k_for_band_allocation():
    noise = NoiseModel(allocation="band")
    h = np.zeros((2, 16, 400), np.complex64)
    y = add_noise(h, np.random.default_rng(0), noise, k=np.array([50, 400]))
    ratio = np.mean(np.abs(y[0]) ** 2) / np.mean(np.abs(y[1]) ** 2)
    assert 50 / 400 * 0.9 < ratio < 50 / 400 * 1.1
    with pytest.raises(ValueError, match="k: expected"):
        add_noise(h, np.random.default_rng(0), noise, k=np.array([50, 100, 400]))


def test_add_noise_bad_input():
    with pytest.raises(ValueError, match="rng"):
        add_noise(np.zeros((1, 2), np.complex64), 0)
    with pytest.raises(ValueError, match="complex"):
        add_noise(np.zeros((1, 2)), np.random.default_rng(0))


@pytest.mark.slow
def test_traced_cfr_shapes_and_absolute_delays():
    """Full tracing (depth 3, diffraction): finite (n, 16, 400), first arrival ≥ LOS delay."""
    pytest.importorskip("sionna.rt")
    from fgraph_models.isac.radio.scene import (
        BS_POSITION,
        SceneConfig,
        StreetCanyon,
        sample_outdoor_positions,
    )

    canyon = StreetCanyon(SceneConfig(samples_per_src=10_000))
    pos = sample_outdoor_positions(12, np.random.default_rng(0), canyon.footprints)
    from fgraph_models.isac.radio.channels import NoiseModel, trace_cfr

    h = trace_cfr(canyon, pos)
    assert h.shape == (12, 16, 400) and h.dtype == np.complex64
    assert np.isfinite(h.view(np.float32)).all() and (np.abs(h) > 0).any(axis=(1, 2)).all()
    me = np.column_stack([pos, np.full(12, 1.5)])
    tau_los = np.linalg.norm(me - np.array(BS_POSITION), axis=1) / 299_792_458.0
    # Hann-windowed power delay profile on a 1/(16·100 MHz) grid (sidelobes < −31 dB): nothing
    # arrives before the LOS delay, beyond the window's main-lobe half width 2/B = 20 ns
    win = np.hanning(400)
    spectrum = np.zeros((12, 16, 6400), np.complex128)  # H_i sits at FFT bin (i − 200) mod 6400
    spectrum[..., (np.arange(400) - 200) % 6400] = h * win
    cir = np.fft.ifft(spectrum, axis=-1)
    pdp = (np.abs(cir) ** 2).sum(axis=1)
    dt = 1 / (6400 * 250e3)
    first = np.array([np.flatnonzero(p > 1e-2 * p.max())[0] for p in pdp]) * dt
    assert np.all(first > tau_los - 20e-9), (first - tau_los) * 1e9
    assert np.all(first < tau_los + 400e-9)  # and it is absolute, not normalised to 0
    assert tau_los.min() > 30e-9
    # mean per-subcarrier SNR |H|²/σ² of each noiseless sample, in dB
    snr = 10 * np.log10(np.mean(np.abs(h) ** 2, axis=(1, 2)) / NoiseModel().noise_variance())
    assert 15 < np.median(snr) < 60
