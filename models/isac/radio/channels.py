"""Ray-traced channel frequency responses, the sensing band of k subcarriers, and the noise.

Channel model (paper Sec. II-B, Sec. V). The BS measures the uplink CFR of the ME's pilot on
``N_SC = 400`` contiguous subcarriers spaced ``Δf = 250 kHz`` (100 MHz) around f_c = 3 GHz:

    H[m, i] = Σ_p a_{p,m} exp(−j 2π f_i τ_p),   f_i = (i − 200) Δf,  i = 0 … 399,

for BS antenna m = 0 … 15 and path p with complex gain a (path loss included, unit transmit
power) and **absolute** delay τ_p (``Paths.cfr(..., normalize_delays=False)`` with
*baseband* offsets f_i, the convention of ``sionna.rt.subcarrier_frequencies``).
Synchronisation assumption: the BS knows the ME's transmit time (e.g. the ME transmits its
pilot at a slot boundary of a common clock), so the phase ramp across subcarriers carries the
time of arrival, i.e. the range that the bandwidth k·Δf buys.

Band: an allocation of k subcarriers uses the k *central* subcarriers, indices
``(400 − k) // 2 … (400 − k) // 2 + k − 1`` (:func:`band`), bandwidth k·Δf.

Power allocation and noise (:class:`NoiseModel`): the ME's 23 dBm are spread uniformly over
all 400 subcarriers (a flat PSD over the 100 MHz carrier), so each subcarrier carries
P_sc = P_tx / 400 whatever k is; sensing with k subcarriers observes k of them, and k changes
only the bandwidth, not the per-subcarrier SNR. Thermal noise is N0·Δf per subcarrier with
N0 = −174 dBm/Hz (noise figure configurable, default 0 dB). With the stored CFR H normalised
to a unit-power pilot, a measurement is

    Y = H + W,   W[m, i] ~ CN(0, σ²)  i.i.d.,   σ² = N0·Δf·NF / P_sc,

(:func:`add_noise`), so the per-subcarrier SNR is |H|²/σ² (≈ 40 dB median in the street).
The dataset stores the noiseless H; every call of :func:`add_noise` draws fresh noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

NUM_SUBCARRIERS = 400
SUBCARRIER_SPACING_HZ = 250e3
SUBCARRIER_COUNTS = (50, 100, 150, 200, 250, 300, 350, 400)


def subcarrier_offsets(num_subcarriers: int = NUM_SUBCARRIERS,
                       spacing_hz: float = SUBCARRIER_SPACING_HZ) -> np.ndarray:
    """Baseband offsets f_i = (i − ⌊N/2⌋)·Δf (Hz), ``(N,)``.

    The convention of ``sionna.rt.subcarrier_frequencies``; f_c is added by Sionna itself.
    """
    return (np.arange(num_subcarriers) - num_subcarriers // 2) * float(spacing_hz)


def band_slice(k: int, num_subcarriers: int = NUM_SUBCARRIERS) -> slice:
    """Index slice of the k central subcarriers."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be an integer subcarrier count, got {k!r}")
    if not 1 <= int(k) <= num_subcarriers:
        raise ValueError(f"k = {k} is outside the support 1 … {num_subcarriers}")
    start = (num_subcarriers - int(k)) // 2
    return slice(start, start + int(k))


def band(cfr: np.ndarray, k: int) -> np.ndarray:
    """The k central subcarriers of ``cfr (..., 400)`` → ``(..., k)`` (a view)."""
    arr = np.asarray(cfr)
    if arr.ndim < 1:
        raise ValueError("cfr: expected (..., n_subcarriers), got a scalar")
    return arr[..., band_slice(k, arr.shape[-1])]


def band_mask(k: np.ndarray, num_subcarriers: int = NUM_SUBCARRIERS) -> np.ndarray:
    """Boolean ``(n, N)``: subcarrier i belongs to the band of sample n's ``k[n]``."""
    ks = np.asarray(k)
    if ks.ndim != 1 or not np.issubdtype(ks.dtype, np.integer):
        raise ValueError(f"k: expected a 1-D integer array, got {ks.dtype} {ks.shape}")
    if np.any((ks < 1) | (ks > num_subcarriers)):
        bad = ks[(ks < 1) | (ks > num_subcarriers)][0]
        raise ValueError(f"k = {bad} is outside the support 1 … {num_subcarriers}")
    start = (num_subcarriers - ks) // 2
    idx = np.arange(num_subcarriers)
    return (idx >= start[:, None]) & (idx < (start + ks)[:, None])


@dataclass(frozen=True)
class NoiseModel:
    """Transmit power, its allocation over the subcarriers, and the thermal noise.

    ``allocation = "uniform"`` (the default): P_tx spread evenly over all ``num_subcarriers``.
    ``allocation = "band"``: P_tx concentrated on the k sensing subcarriers (P_sc = P_tx / k),
    offered as an alternative; it needs ``k`` in :meth:`noise_variance`.
    """

    tx_power_dbm: float = 23.0
    noise_psd_dbm_hz: float = -174.0
    noise_figure_db: float = 0.0
    num_subcarriers: int = NUM_SUBCARRIERS
    spacing_hz: float = SUBCARRIER_SPACING_HZ
    allocation: str = "uniform"

    def __post_init__(self) -> None:
        if self.allocation not in ("uniform", "band"):
            raise ValueError(f"allocation must be 'uniform' or 'band', got {self.allocation!r}")
        for name in ("tx_power_dbm", "noise_psd_dbm_hz", "noise_figure_db", "spacing_hz"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"NoiseModel.{name} must be finite")

    @property
    def tx_power_w(self) -> float:
        return 10 ** ((self.tx_power_dbm - 30.0) / 10.0)

    @property
    def noise_power_w(self) -> float:
        """Noise power per subcarrier, N0·Δf·NF (W)."""
        return 10 ** ((self.noise_psd_dbm_hz + self.noise_figure_db - 30.0) / 10.0) * (
            self.spacing_hz)

    def subcarrier_power_w(self, k: np.ndarray | int | None = None) -> np.ndarray | float:
        """Transmit power per subcarrier P_sc (W)."""
        if self.allocation == "uniform":
            return self.tx_power_w / self.num_subcarriers
        if k is None:
            raise ValueError("NoiseModel(allocation='band') needs k")
        return self.tx_power_w / np.asarray(k, dtype=float)

    def noise_variance(self, k: np.ndarray | int | None = None) -> np.ndarray | float:
        """σ² of the complex noise added to the unit-pilot CFR: N0·Δf·NF / P_sc."""
        return self.noise_power_w / self.subcarrier_power_w(k)

    def to_metadata(self) -> dict[str, Any]:
        meta = {
            "tx_power_dbm": self.tx_power_dbm,
            "noise_psd_dbm_hz": self.noise_psd_dbm_hz,
            "noise_figure_db": self.noise_figure_db,
            "power_allocation": self.allocation,
            "noise_power_per_subcarrier_w": self.noise_power_w,
        }
        if self.allocation == "uniform":
            meta["tx_power_per_subcarrier_w"] = self.subcarrier_power_w()
            meta["noise_variance_unit_pilot"] = self.noise_variance()
        return meta


def add_noise(cfr: np.ndarray, rng: np.random.Generator, noise: NoiseModel | None = None,
              k: np.ndarray | int | None = None) -> np.ndarray:
    """``cfr + W`` with fresh i.i.d. CN(0, σ²) noise W (complex64, same shape).

    ``cfr`` is noiseless, unit-pilot, ``(n, ...)`` (any trailing shape). ``k`` (scalar or
    ``(n,)``) is only needed for ``allocation='band'``. Each call draws new noise from ``rng``
    (a ``numpy.random.Generator``, or any object with a batched ``standard_normal(size)``
    such as the closed loop's per-run ``RowStreams``).
    """
    if not callable(getattr(rng, "standard_normal", None)):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    h = np.asarray(cfr)
    if not np.iscomplexobj(h):
        raise ValueError(f"cfr must be complex, got {h.dtype}")
    noise = noise or NoiseModel()
    var = np.asarray(noise.noise_variance(k), dtype=float)
    if var.ndim == 1:
        if h.ndim < 1 or var.shape[0] != h.shape[0]:
            raise ValueError(f"k: expected {h.shape[:1]} values for cfr {h.shape}, got {var.shape}")
        var = var.reshape((-1,) + (1,) * (h.ndim - 1))
    scale = np.sqrt(var / 2.0).astype(np.float32)
    if isinstance(rng, np.random.Generator):
        w = rng.standard_normal((*h.shape, 2), dtype=np.float32)
    else:  # e.g. the closed loop's per-run RowStreams (row i from run i's stream)
        w = np.asarray(rng.standard_normal((*h.shape, 2)), dtype=np.float32)
    w *= scale[..., None]
    return h.astype(np.complex64) + w.view(np.complex64)[..., 0]


def trace_cfr(canyon: Any, positions: np.ndarray,
              num_subcarriers: int = NUM_SUBCARRIERS,
              spacing_hz: float = SUBCARRIER_SPACING_HZ) -> np.ndarray:
    """Noiseless CFR ``(n, 16, N)`` complex64 at ME ``positions (n, 2)``, one solver call.

    ``canyon`` is a :class:`fgraph_models.isac.radio.scene.StreetCanyon`. Absolute delays are kept
    (``normalize_delays=False``) and the frequencies are baseband offsets.
    """
    canyon.place_receivers(positions)
    paths = canyon.solve()
    freqs = subcarrier_offsets(num_subcarriers, spacing_hz)
    h = paths.cfr(frequencies=freqs, normalize_delays=False, out_type="numpy")
    # [num_rx, num_rx_ant=1, num_tx=1, num_tx_ant=16, num_time_steps=1, num_freq]
    h = np.asarray(h)[:, 0, 0, :, 0, :]
    return np.ascontiguousarray(h, dtype=np.complex64)
