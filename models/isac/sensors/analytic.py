"""Analytic localization sensor: a range/angle Cramér–Rao bound in the paper's street canyon.

The model (every constant is a field of :class:`AnalyticSensorModel`; the derivation and the
numbers are in ``docs/isac/analytic-sensor.md``):

1. **Link budget.** The BS at ``(-32, 12, 35)`` m transmits 23 dBm spread evenly over the full
   grid of 400 subcarriers (250 kHz spacing, 100 MHz); a measurement with ``k`` subcarriers
   uses the ``k`` central ones. Free-space path loss at 3 GHz over the 3-D distance ``d`` to
   the ME at 1.5 m height; noise −174 dBm/Hz over each subcarrier. This gives the per-antenna,
   per-subcarrier SNR ``ρ(d)``.
2. **CRLB** of the line-of-sight delay and direction cosine for a 16-element half-wavelength
   ULA (axis along +x, parallel to the street) and ``k`` contiguous subcarriers, both centred
   so that the two parameters decouple:
   ``var(d) = c² / (8π² ρ N Δf² k(k²−1)/12)``, ``var(u) = 6 / (π² ρ k N(N²−1))``.
3. **Geometry.** ``(d, u) = (‖p − p_BS‖, (x − x_BS)/d)`` with the height known; the covariance
   in the plane is ``Σ_xy = J⁻¹ diag(var d, var u) J⁻ᵀ`` with ``J = ∂(d, u)/∂(x, y)``.
4. **Excess error.** A practical (in the paper: learned) estimator is far from the CRLB, which
   the paper itself calls loose (Sec. I). Two documented factors scale ``Σ_xy``:
   an implementation loss ``L_impl`` (a constant effective-SNR loss, calibrated so that the mean
   per-axis variance on the reference line at k = 200 matches the ~0.2 m² implied by the
   paper's Table I), and an NLOS loss ``L_nlos`` applied with the blockage ``b ∈ [0, 1)`` of the
   BS–ME ray by the buildings of Sionna's ``simple_street_canyon`` (``b = 1 − exp(−ℓ/r_F)``,
   ``ℓ`` the ray's length inside buildings and ``r_F`` the first-Fresnel-zone radius), so the
   shadow edge is diffraction-softened instead of a step.
5. **Street prior.** The answer is confined to the street, so the covariance is combined with
   the precision of a uniform position on it (a Bayesian / Van Trees bound):
   ``Σ = (Σ_excess⁻¹ + diag(12/L_x², 12/L_y²))⁻¹``. It only matters where the geometry is
   ill-conditioned (near the array's axis line y = 12 m, deep shadows).

The sensor samples ``y ~ N(true position, Σ)``. By default ``Σ`` is the diagonal of ``Σ_xy``
(the paper's localization model outputs ``diag(σ_x², σ_y²)``, eq. ``loc_model``), so the
sensor and the analytic CKM (:mod:`fgraph_models.isac.model.ckm`) are exactly the same map.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fgraph_models.isac.sensors.protocol import RowStreams, check_measure_input

__all__ = [
    "SIMPLE_STREET_CANYON_BUILDINGS",
    "AnalyticSensor",
    "AnalyticSensorModel",
]

SPEED_OF_LIGHT = 299_792_458.0

# Axis-aligned boxes (x_min, y_min, x_max, y_max, height) in m: the six buildings of Sionna RT's
# ``simple_street_canyon`` scene (bounding boxes of its meshes ``building_1 … building_6.ply``).
SIMPLE_STREET_CANYON_BUILDINGS: tuple[tuple[float, float, float, float, float], ...] = (
    (-62.11, -36.50, -30.99, -8.61, 21.82),
    (32.36, 10.34, 63.48, 38.22, 21.82),
    (-62.41, 9.57, -31.29, 37.46, 29.10),
    (-15.12, 9.57, 16.00, 37.46, 50.94),
    (31.52, -36.50, 62.64, -8.61, 29.10),
    (-15.12, -36.50, 16.00, -8.61, 50.94),
)


@dataclass(frozen=True)
class AnalyticSensorModel:
    """Constants of the analytic localization-covariance map (see the module docstring)."""

    bs_position: tuple[float, float, float] = (-32.0, 12.0, 35.0)
    me_height: float = 1.5
    n_antennas: int = 16
    carrier_hz: float = 3e9
    subcarrier_spacing_hz: float = 250e3
    n_subcarriers_total: int = 400
    tx_power_dbm: float = 23.0
    noise_psd_dbm_hz: float = -174.0
    implementation_loss_db: float = 45.0
    nlos_loss_db: float = 12.0
    buildings: tuple[tuple[float, float, float, float, float], ...] = field(
        default=SIMPLE_STREET_CANYON_BUILDINGS
    )
    min_array_offset: float = 0.5
    street_x: tuple[float, float] | None = (-60.0, 60.0)
    street_y: tuple[float, float] | None = (-8.61, 9.57)

    @property
    def wavelength(self) -> float:
        return SPEED_OF_LIGHT / self.carrier_hz

    def snr_per_subcarrier(self, distance: np.ndarray) -> np.ndarray:
        """Per-antenna, per-subcarrier SNR ρ(d) (linear) under free-space path loss."""
        fspl_db = 20.0 * np.log10(4.0 * np.pi * distance / self.wavelength)
        power_db = self.tx_power_dbm - 10.0 * np.log10(self.n_subcarriers_total)
        noise_db = self.noise_psd_dbm_hz + 10.0 * np.log10(self.subcarrier_spacing_hz)
        return 10.0 ** ((power_db - fspl_db - noise_db) / 10.0)

    def crlb_range_angle(
        self, distance: np.ndarray, k: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """CRLB of the LOS range d (m²) and of the direction cosine u along the array axis."""
        rho = self.snr_per_subcarrier(distance)
        n, kf, df = self.n_antennas, k.astype(np.float64), self.subcarrier_spacing_hz
        var_range = SPEED_OF_LIGHT**2 / (
            8.0 * np.pi**2 * rho * n * df**2 * kf * (kf**2 - 1.0) / 12.0
        )
        var_cosine = 6.0 / (np.pi**2 * rho * kf * n * (n**2 - 1.0))
        return var_range, var_cosine

    def blockage(self, positions: np.ndarray) -> np.ndarray:
        """Soft LOS blockage b ∈ [0, 1) of the BS → ME ray, ``(n,)``: 1 − exp(−ℓ_inside / r_F)."""
        n = positions.shape[0]
        if not self.buildings:
            return np.zeros(n)
        start = np.broadcast_to(np.asarray(self.bs_position, dtype=np.float64), (n, 3))
        end = np.column_stack([positions, np.full(n, self.me_height)])
        delta = end - start
        boxes = np.asarray(self.buildings, dtype=np.float64)  # (B, 5)
        lo = np.stack([boxes[:, 0], boxes[:, 1], np.zeros(len(boxes))], axis=1)  # (B, 3)
        hi = np.stack([boxes[:, 2], boxes[:, 3], boxes[:, 4]], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = (lo[None] - start[:, None]) / delta[:, None]  # (n, B, 3)
            t_hi = (hi[None] - start[:, None]) / delta[:, None]
        parallel = delta[:, None, :] == 0.0
        inside_slab = (start[:, None] >= lo[None]) & (start[:, None] <= hi[None])
        t_enter = np.where(parallel, np.where(inside_slab, -np.inf, np.inf),
                           np.minimum(t_lo, t_hi)).max(axis=2)
        t_exit = np.where(parallel, np.where(inside_slab, np.inf, -np.inf),
                          np.maximum(t_lo, t_hi)).min(axis=2)
        fraction = np.clip(np.minimum(t_exit, 1.0) - np.maximum(t_enter, 0.0), 0.0, None)
        length = np.linalg.norm(delta, axis=1)
        inside = fraction.sum(axis=1) * length
        fresnel_radius = np.sqrt(self.wavelength * length / 4.0)
        return 1.0 - np.exp(-inside / fresnel_radius)

    def covariance(self, positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Full localization covariance Σ_xy ``(n, 2, 2)`` at ``positions (n, 2)``, ``k (n,)``.

        No input checks (see :meth:`AnalyticSensor.covariance` for the checked entry point).
        """
        bx, by, bz = self.bs_position
        dx = positions[:, 0] - bx
        dy = positions[:, 1] - by
        dz = self.me_height - bz
        d2 = dx**2 + dy**2 + dz**2
        d = np.sqrt(d2)
        var_d, var_u = self.crlb_range_angle(d, k)
        # J = ∂(d, u)/∂(x, y), det J = −dy / d², J⁻¹ in closed form.
        j11, j12 = dx / d, dy / d
        j21, j22 = (d2 - dx**2) / d**3, -dx * dy / d**3
        det = j11 * j22 - j12 * j21
        inv = np.stack([np.stack([j22, -j12], -1), np.stack([-j21, j11], -1)], -2)
        inv = inv / det[:, None, None]
        cov = np.einsum("nij,nj,nkj->nik", inv, np.stack([var_d, var_u], -1), inv)
        loss_db = self.implementation_loss_db + self.blockage(positions) * self.nlos_loss_db
        cov = cov * (10.0 ** (loss_db / 10.0))[:, None, None]
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        prior = self.prior_precision()
        if prior is not None:  # Van Trees: (Σ⁻¹ + Λ_prior)⁻¹ = (I + Σ Λ_prior)⁻¹ Σ
            cov = np.linalg.solve(np.eye(2) + cov * prior[None, None, :], cov)
            cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        return cov

    def prior_precision(self) -> np.ndarray | None:
        """Precision diag(12/L_x², 12/L_y²) of a uniform position prior on the street, or None.

        The localizer's answer is confined to the street (``street_x`` × ``street_y``), so its
        error is bounded by the spread of a uniform position there: combining it with the
        Fisher information (the Bayesian / Van Trees bound) caps the variances where the
        geometry is ill-conditioned (near the array's axis line, behind buildings).
        """
        if self.street_x is None or self.street_y is None:
            return None
        lengths = np.array([self.street_x[1] - self.street_x[0],
                            self.street_y[1] - self.street_y[0]])
        return 12.0 / lengths**2


class AnalyticSensor:
    """Sensor returning ``y ~ N(position, Σ)`` with the analytic covariance of the model.

    Parameters
    ----------
    model:
        The constants (:class:`AnalyticSensorModel`); defaults are the paper's BS geometry.
    subcarriers:
        The support K that ``k`` must lie in (``IsacConfig.subcarriers``).
    diagonal:
        Report and sample ``diag(σ_x², σ_y²)`` (default, as the paper's localization model and
        the CKM) or the full Σ_xy.
    """

    def __init__(
        self,
        model: AnalyticSensorModel | None = None,
        subcarriers: tuple[int, ...] = (50, 100, 150, 200, 250, 300, 350, 400),
        diagonal: bool = True,
        **model_fields: Any,
    ) -> None:
        if model is None:
            model = AnalyticSensorModel(**model_fields)
        elif model_fields:
            raise ValueError(f"AnalyticSensor: give either model or its fields, not both "
                             f"({', '.join(model_fields)})")
        self.model = model
        self.support = np.asarray(subcarriers, dtype=np.int64)
        if self.support.ndim != 1 or self.support.size == 0 or np.any(self.support < 2):
            raise ValueError(f"AnalyticSensor: subcarriers must be counts >= 2, got {subcarriers}")
        self.diagonal = bool(diagonal)

    def _checked(self, positions: Any, k: Any, who: str) -> tuple[np.ndarray, np.ndarray]:
        pos, k_int = check_measure_input(positions, k, self.support, who)
        offset = np.abs(pos[:, 1] - self.model.bs_position[1])
        if np.any(offset < self.model.min_array_offset):
            row = int(np.argmax(offset < self.model.min_array_offset))
            raise ValueError(f"{who}: positions row {row} = {pos[row].tolist()} lies on the BS "
                             f"array's ambiguity line y = {self.model.bs_position[1]} (the "
                             "range/angle geometry is singular there)")
        return pos, k_int

    def covariance(self, positions: Any, k: Any) -> np.ndarray:
        """Σ at ``positions (n, 2)`` for ``k (n,)``: ``(n, 2, 2)`` (diagonal if ``diagonal``)."""
        pos, k_int = self._checked(positions, k, "AnalyticSensor.covariance")
        return self._covariance(pos, k_int)

    def _covariance(self, pos: np.ndarray, k_int: np.ndarray) -> np.ndarray:
        full = self.model.covariance(pos, k_int)
        if not self.diagonal:
            return full
        out = np.zeros_like(full)
        out[:, 0, 0], out[:, 1, 1] = full[:, 0, 0], full[:, 1, 1]
        return out

    def variances(self, positions: Any, k: Any) -> np.ndarray:
        """The diagonal (σ_x², σ_y²) at ``positions (n, 2)`` for ``k (n,)``: ``(n, 2)``."""
        pos, k_int = self._checked(positions, k, "AnalyticSensor.variances")
        full = self.model.covariance(pos, k_int)
        return np.stack([full[:, 0, 0], full[:, 1, 1]], axis=-1)

    def measure(
        self, positions: Any, k: Any, rng: np.random.Generator | RowStreams
    ) -> tuple[np.ndarray, np.ndarray]:
        """One observation per run: ``y (n, 2) ~ N(positions, Σ)`` and ``Σ (n, 2, 2)``.

        ``rng`` is a ``numpy.random.Generator`` or a :class:`~fgraph_models.isac.sensors.RowStreams`
        (one stream per run, as the closed loop passes it).
        """
        if not isinstance(rng, (np.random.Generator, RowStreams)):
            raise ValueError(f"AnalyticSensor.measure: rng must be a numpy.random.Generator "
                             f"or RowStreams, got {type(rng).__name__}")
        pos, k_int = self._checked(positions, k, "AnalyticSensor.measure")
        cov = self._covariance(pos, k_int)
        z = rng.standard_normal(pos.shape)
        if self.diagonal:
            noise = z * np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=-1))
        else:
            noise = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), z)
        return pos + noise, cov


def make(**kw: Any) -> AnalyticSensor:
    """Registry factory (``make_sensor("analytic", **kw)``)."""
    return AnalyticSensor(**kw)
