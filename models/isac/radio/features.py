"""Input representations of a channel band for the localization network ``F_loc`` (``loc_model``).

A measured channel is the noisy CFR ``H`` of shape ``(n, 16, 400)`` (antenna × subcarrier, absolute
delays kept, Sec. II-B). With ``k`` subcarriers allocated, the network sees only the band of the
``k`` central subcarriers (:func:`band_slice`). Two representations are implemented, both producing
one fixed tensor shape for every ``k`` so that one backbone serves all of them:

``"raw"``
    The (real, imag) planes of the band, placed at their own subcarrier indices inside a zero
    ``16 × 400`` canvas: shape ``(2, 16, 400)``. Columns outside the band are zero.

``"angle_delay"`` (the default; chosen by measured held-out error, see
``docs/isac/learned-models.md``)
    An FFT over the 16 antennas (beamspace / angle bins), then a zero-padded inverse FFT over the
    subcarriers onto **one fixed delay grid for every k**: the band sits at its own indices in
    a 400-point grid, so the IFFT bin width is ``1 / (400 · 250 kHz) = 10 ns`` whatever ``k``
    is; a narrower band only blurs the delay profile (resolution ``1 / (k · 250 kHz)``). The map
    is cropped to the first ``n_delay`` bins (default 128, i.e. 1.28 µs, the delay spread of
    the street canyon). Two channels: magnitude and log-magnitude. Shape ``(2, 16, n_delay)``.

Normalisation (documented contract, keeps the information that makes the variance depend on
``k`` and position):

* One **global** constant ``ref`` scales every sample (no per-sample normalisation), so received
  power — path loss, hence distance and blockage — survives, and so does the SNR (the noise keeps
  its absolute level). ``ref`` is the RMS amplitude of the noiseless training CFRs, fixed at
  training time and stored in the checkpoint.
* The antenna DFT is divided by 16 (an average), so a path aligned with a beam keeps its
  per-antenna amplitude.
* The inverse FFT over the band is divided by ``k`` (a coherent average), so a path's peak height
  does not depend on ``k`` while the noise floor falls as ``1/sqrt(k)``; the resolution and the
  noise floor are exactly what a wider band buys. With the absolute delay kept, the delay of the
  first peak is the range.
* The log-magnitude channel is ``(log10(|·| + 1e-3) + 3) / 3`` (a floor 60 dB below ``ref``), so
  the weak multipath structure and the noise floor are visible next to the LOS peak.
* ``window="hann"`` tapers the band with a Hann window of length ``k`` before the inverse FFT
  (normalised by its sum, so the coherent peak height is still ``k``-independent). Without it
  the full band (k = 400) is *critically* sampled on the 10 ns grid: a path between two bins
  shows up as scalloped, alternating sinc samples, a different picture from the smooth,
  oversampled profiles of narrow bands. The taper makes every k's profile smooth.
* ``delay_oversampling = q`` zero-pads the inverse FFT to ``400 q`` points: a ``10/q`` ns grid
  (the first ``n_delay`` bins then cover ``n_delay · 10/q`` ns). With ``q = 2`` (the default of
  the presets) even the full band is sampled twice per resolution cell, so wide and narrow
  bands give alike, smooth delay profiles that differ only in their sharpness.
* ``coord_channels=True`` appends two constant planes holding each pixel's angle-bin and
  delay-bin coordinate (CoordConv). A convolutional backbone with global average pooling is
  translation-invariant, so without them the *absolute* delay — the range, the very quantity
  the bandwidth refines — is only readable through the zero-padding at the map's border.
* ``delay_smoothing="triangle"`` smooths the delay *power* profile with the 3-tap filter
  ``[1/4, 1/2, 1/4]`` (``"binomial5"``: ``[1, 4, 6, 4, 1] / 16``, the training default)
  before the magnitude and log-magnitude are taken. Point samples of a wide
  band's profile fall on and between the sidelobe nulls (spaced ``1 / (k · 250 kHz)``, about
  two 5 ns bins at k ≥ 350), which the log-magnitude turns into a deep bin-to-bin oscillation
  that narrow bands never show and that the backbone's strided layers alias; the filter removes
  that alternation exactly and leaves narrow bands' smooth profiles nearly unchanged.
* Optionally a third channel holds ``k / 400`` as a constant plane (``k_channel=True``), which
  conditions the backbone on ``k`` (issue 4 option; compared in the docs).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

N_ANTENNAS = 16
N_SUBCARRIERS = 400
REPRESENTATIONS = ("raw", "angle_delay")
WINDOWS = ("none", "hann")
#: smoothing filters of the delay power profile (binomial taps, symmetric, summing to 1)
SMOOTHING_TAPS = {"triangle": (0.25, 0.5, 0.25),
                  "binomial5": (1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16)}
DELAY_SMOOTHINGS = ("none", *SMOOTHING_TAPS)


def band_slice(k: int, n_subcarriers: int = N_SUBCARRIERS) -> slice:
    """Indices of the ``k`` central subcarriers of ``n_subcarriers`` (bandwidth ``k · 250 kHz``)."""
    k = int(k)
    if not 0 < k <= n_subcarriers:
        raise ValueError(f"k={k} is outside the support 1..{n_subcarriers} of subcarrier counts")
    start = (n_subcarriers - k) // 2
    return slice(start, start + k)


def band_mask(k: np.ndarray, n_subcarriers: int = N_SUBCARRIERS) -> np.ndarray:
    """Boolean ``(n, n_subcarriers)`` mask of each sample's central band (:func:`band_slice`)."""
    k = np.asarray(k)
    if k.ndim != 1:
        raise ValueError(f"k must have shape (n,), got {k.shape}")
    if np.any(k < 1) or np.any(k > n_subcarriers) or np.any(k != np.round(k)):
        raise ValueError(f"k must hold integers in 1..{n_subcarriers}, got values {np.unique(k)}")
    k = k.astype(np.int64)
    start = (n_subcarriers - k) // 2
    idx = np.arange(n_subcarriers)
    return (idx >= start[:, None]) & (idx < (start + k)[:, None])


@dataclass(frozen=True)
class FeatureConfig:
    """How a noisy CFR band becomes the network input (see the module docstring).

    ``ref`` is the global amplitude unit (RMS of the noiseless training CFRs, see
    :func:`reference_amplitude`); it is stored in every checkpoint so inference uses exactly
    the training normalisation.
    """

    representation: str = "angle_delay"
    n_delay: int = 128
    ref: float = 1.0
    k_channel: bool = False
    window: str = "none"
    delay_oversampling: int = 1
    coord_channels: bool = False
    delay_smoothing: str = "none"

    def __post_init__(self) -> None:
        if self.representation not in REPRESENTATIONS:
            raise ValueError(
                f"representation must be one of {REPRESENTATIONS}, got {self.representation!r}"
            )
        if not 0 < self.n_delay <= N_SUBCARRIERS:
            raise ValueError(f"n_delay must be in 1..{N_SUBCARRIERS}, got {self.n_delay}")
        if int(self.delay_oversampling) < 1:
            raise ValueError(f"delay_oversampling must be >= 1, got {self.delay_oversampling}")
        if self.window not in WINDOWS:
            raise ValueError(f"window must be one of {WINDOWS}, got {self.window!r}")
        if self.delay_smoothing not in DELAY_SMOOTHINGS:
            raise ValueError(f"delay_smoothing must be one of {DELAY_SMOOTHINGS}, got "
                             f"{self.delay_smoothing!r}")
        if not (np.isfinite(self.ref) and self.ref > 0):
            raise ValueError(f"ref (the amplitude unit) must be finite and > 0, got {self.ref}")

    @property
    def in_channels(self) -> int:
        return 2 + int(self.k_channel) + 2 * int(self.coord_channels)

    @property
    def shape(self) -> tuple[int, int, int]:
        width = N_SUBCARRIERS if self.representation == "raw" else self.n_delay
        return (self.in_channels, N_ANTENNAS, width)

    def to_dict(self) -> dict:
        return asdict(self)


def band_window(k: np.ndarray) -> np.ndarray:
    """Per-sample Hann taper over each band, zero outside, each row summing to 1: ``(n, 400)``."""
    k = np.asarray(k)
    out = np.zeros((k.shape[0], N_SUBCARRIERS), dtype=np.float32)
    for value in np.unique(k):
        w = np.hanning(int(value) + 2)[1:-1]
        out[k == value, band_slice(int(value))] = w / w.sum()
    return out


def check_cfr(cfr: np.ndarray, name: str = "cfr") -> np.ndarray:
    """Validate a CFR batch ``(n, 16, 400)`` complex with finite entries; return it as complex64."""
    cfr = np.asarray(cfr)
    if cfr.ndim != 3 or cfr.shape[1:] != (N_ANTENNAS, N_SUBCARRIERS):
        raise ValueError(
            f"{name} must have shape (n, {N_ANTENNAS}, {N_SUBCARRIERS}), got {cfr.shape}"
        )
    if not np.iscomplexobj(cfr):
        raise ValueError(f"{name} must be complex, got dtype {cfr.dtype}")
    if not np.all(np.isfinite(cfr)):
        bad = np.unique(np.nonzero(~np.isfinite(cfr))[0])
        raise ValueError(f"{name} has NaN or infinite entries in samples {bad[:10].tolist()}")
    return cfr.astype(np.complex64, copy=False)


def reference_amplitude(cfr: np.ndarray) -> float:
    """The global amplitude unit ``ref``: RMS of the noiseless CFR entries over a training set."""
    rms = float(np.sqrt(np.mean(np.abs(np.asarray(cfr)) ** 2)))
    if not (np.isfinite(rms) and rms > 0):
        raise ValueError(f"cfr: reference amplitude must be finite and > 0, got {rms}")
    return rms


_LOG_FLOOR = 1e-3  # log-magnitude floor, in units of ref (60 dB below the typical amplitude)
_LOG_SHIFT = 3.0  # log10(floor) = -3 maps to 0
_LOG_SCALE = 1.0 / 3.0  # three decades into [0, 1]


def make_features(cfr_noisy: np.ndarray, k: np.ndarray, config: FeatureConfig) -> np.ndarray:
    """Network input ``(n, C, 16, W)`` float32 from noisy CFRs ``(n, 16, 400)`` and ``k (n,)``.

    Each sample uses only its own band of ``k`` central subcarriers; everything outside is zeroed
    before the transform, so no information from outside the allocated band leaks in.
    """
    cfr = check_cfr(cfr_noisy, "cfr_noisy")
    k = np.asarray(k)
    if k.shape != (cfr.shape[0],):
        raise ValueError(f"k must have shape ({cfr.shape[0]},) to match cfr_noisy, got {k.shape}")
    mask = band_mask(k)
    band = np.where(mask[:, None, :], cfr, 0).astype(np.complex64) / np.float32(config.ref)
    n = cfr.shape[0]
    if config.representation == "raw":
        planes = [band.real, band.imag]
    else:
        beams = np.fft.fft(band, axis=1)  # angle bins (16-point DFT over the ULA)
        beams = np.fft.fftshift(beams, axes=1) / np.float32(N_ANTENNAS)
        # delay profile on the fixed 10 ns grid: a weighted average over the band's k
        # subcarriers with weights summing to 1 (flat 1/k, or the Hann taper)
        if config.window == "hann":
            weights = band_window(k)
        else:
            weights = mask.astype(np.float32) / k.astype(np.float32)[:, None]
        n_fft = N_SUBCARRIERS * int(config.delay_oversampling)
        delay = np.fft.ifft(beams * weights[:, None, :], n=n_fft, axis=2)
        if config.delay_smoothing != "none":
            mag = _smoothed_magnitude(delay, config.n_delay, n_fft,
                                      SMOOTHING_TAPS[config.delay_smoothing])
        else:
            mag = np.abs(delay[:, :, : config.n_delay] * n_fft)
        log_mag = (np.log10(mag + _LOG_FLOOR) + _LOG_SHIFT) * _LOG_SCALE
        planes = [mag, log_mag]
    out = np.empty((n, config.in_channels, *planes[0].shape[1:]), dtype=np.float32)
    out[:, 0] = planes[0]
    out[:, 1] = planes[1]
    c = 2
    if config.k_channel:
        out[:, c] = (k.astype(np.float32) / N_SUBCARRIERS)[:, None, None]
        c += 1
    if config.coord_channels:  # absolute angle-bin and delay-bin coordinates (CoordConv)
        rows, cols = out.shape[2], out.shape[3]
        out[:, c] = np.linspace(-1.0, 1.0, rows, dtype=np.float32)[:, None]
        out[:, c + 1] = np.linspace(0.0, 1.0, cols, dtype=np.float32)[None, :]
    return out


def _smoothed_magnitude(delay: np.ndarray, n_delay: int, n_fft: int,
                        taps: tuple[float, ...]) -> np.ndarray:
    """``sqrt`` of the delay power profile smoothed by the symmetric binomial filter ``taps``
    (circularly: the IFFT grid is periodic), first ``n_delay`` bins.

    The 3-tap filter ``[1/4, 1/2, 1/4]`` ("triangle") responds to a power pattern of period P
    bins with ``cos²(π / P)`` (the 5-tap binomial with ``cos⁴(π / P)``): zero for the bin-to-bin
    alternation (P = 2) that the sidelobe nulls of the widest bands (spaced
    ``1 / (k · 250 kHz)``: 2 bins of the 5 ns grid at k = 400, 2.3 at k = 350) leave in point
    samples of the profile, 0.15 at k = 300, 0.5 at k = 200 and ≥ 0.85 for k ≤ 100, whose
    profiles are smooth already. A path's power and its delay (the filter is symmetric) are kept.
    """
    half = len(taps) // 2
    n_fft_bins = delay.shape[2]
    idx = np.arange(-half, n_delay + half) % n_fft_bins  # periodic neighbours of the crop
    power = np.abs(delay[:, :, idx] * n_fft) ** 2
    smooth = sum(t * power[:, :, j:j + n_delay] for j, t in enumerate(taps))
    return np.sqrt(smooth)
