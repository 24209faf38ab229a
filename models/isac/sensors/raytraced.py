"""Ray-traced sensor: the inference-stage observation (eq. ``loc_model``) from real channels.

At every closed-loop step, for the ``n`` simultaneous runs:

1. trace the noiseless CFR at every run's **true** position, all runs in **one** PathSolver
   call (:func:`fgraph_models.isac.radio.channels.trace_cfr`, absolute delays, 400 subcarriers);
2. add fresh measurement noise (:func:`fgraph_models.isac.radio.channels.add_noise`, the dataset's
noise
   model: 23 dBm over 400 subcarriers, −174 dBm/Hz), one independent draw per run;
3. apply the localization network ``F_loc`` to the band of each run's ``k``
   (``localizer.predict(cfr_noisy (n, 16, 400), k (n,))`` cuts each band itself) and return
   ``y (n, 2)`` and ``Σ_loc = diag(σ_x², σ_y²)`` ``(n, 2, 2)``.

Create it through the sensor registry, ``make_sensor("raytraced", models_dir=DIR)``, which
finds this module's :func:`make`. A true position inside a building is a ValueError naming the
run (the channel is undefined there).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fgraph_models.isac.radio.channels import SUBCARRIER_COUNTS, NoiseModel, add_noise, trace_cfr
from fgraph_models.isac.radio.scene import SceneConfig, StreetCanyon, set_rt_threads
from fgraph_models.isac.sensors.protocol import check_measure_input

__all__ = ["Localizer", "RaytracedSensor", "make"]


class Localizer(Protocol):
    """``F_loc`` as the sensor uses it (``learning.callbacks.LearnedLocalizer`` fits)."""

    def predict(self, cfr_noisy: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(n, 2)`` and variances ``(n, 2)`` from noisy CFRs ``(n, 16, 400)``."""
        ...


@dataclass
class StepTimes:
    """Wall-clock seconds of the last :meth:`RaytracedSensor.measure` call, by stage."""

    trace: float = 0.0
    noise: float = 0.0
    localize: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)


class RaytracedSensor:
    """Batched (true positions, k) → (y, Σ_loc) by ray tracing, noise and ``F_loc``."""

    def __init__(self, localizer: Localizer, config: SceneConfig | None = None,
                 noise: NoiseModel | None = None,
                 support: tuple[int, ...] = SUBCARRIER_COUNTS,
                 canyon: StreetCanyon | None = None) -> None:
        if not callable(getattr(localizer, "predict", None)):
            raise ValueError("RaytracedSensor: localizer must have predict(cfr_noisy, k)")
        self.localizer = localizer
        self.canyon = canyon or StreetCanyon(config)
        self.noise = noise or NoiseModel()
        self.support = np.asarray(support, dtype=np.int64)
        self.last_times = StepTimes()

    def channels(self, positions: np.ndarray) -> np.ndarray:
        """Noiseless CFR ``(n, 16, 400)`` at true positions ``(n, 2)``, one solver call."""
        return trace_cfr(self.canyon, positions)

    def measure(self, positions: np.ndarray, k: np.ndarray,
                rng: Any) -> tuple[np.ndarray, np.ndarray]:
        """``y (n, 2)`` and ``Σ_loc (n, 2, 2)`` for the runs at ``positions`` with ``k``.

        ``rng`` is a ``numpy.random.Generator`` or the closed loop's per-run ``RowStreams``
        (then run i's noise comes from its own stream, whatever the batch).
        """
        pos, ks = check_measure_input(positions, k, self.support, "RaytracedSensor.measure")
        t0 = time.perf_counter()
        cfr = self.channels(pos)
        t1 = time.perf_counter()
        y, var = self._localize(cfr, ks, rng, t0, t1)
        cov = np.zeros((len(y), 2, 2))
        cov[:, 0, 0], cov[:, 1, 1] = var[:, 0], var[:, 1]
        return y, cov

    def measure_draws(self, positions: np.ndarray, k: np.ndarray, rng: Any,
                      draws: int) -> tuple[np.ndarray, np.ndarray]:
        """``draws`` independent measurements at each position, the channel traced once.

        Returns ``y (n, draws, 2)`` and the reported variances ``(n, draws, 2)``: what
        :meth:`measure` gives at these positions and k, over ``draws`` noise realisations.
        """
        pos, ks = check_measure_input(positions, k, self.support,
                                      "RaytracedSensor.measure_draws")
        if int(draws) != draws or draws < 1:
            raise ValueError(f"RaytracedSensor.measure_draws: draws must be a positive "
                             f"integer, got {draws!r}")
        t0 = time.perf_counter()
        cfr = self.channels(pos)
        t1 = time.perf_counter()
        y, var = self._localize(np.repeat(cfr, draws, axis=0), np.repeat(ks, draws), rng,
                                t0, t1)
        n = pos.shape[0]
        return y.reshape(n, draws, 2), var.reshape(n, draws, 2)

    def _localize(self, cfr: np.ndarray, ks: np.ndarray, rng: Any, t0: float,
                  t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Noise, then F_loc: checked ``y (n, 2)`` and variances ``(n, 2)``."""
        noisy = add_noise(cfr, rng, self.noise, ks if self.noise.allocation == "band" else None)
        t2 = time.perf_counter()
        y, var = self.localizer.predict(noisy, ks)
        t3 = time.perf_counter()
        self.last_times = StepTimes(trace=t1 - t0, noise=t2 - t1, localize=t3 - t2)
        y = np.asarray(y, dtype=np.float64)
        var = np.asarray(var, dtype=np.float64)
        n = cfr.shape[0]
        if y.shape != (n, 2) or var.shape != (n, 2):
            raise ValueError(f"RaytracedSensor: localizer returned positions {y.shape} and "
                             f"variances {var.shape}, expected ({n}, 2) each")
        if not (np.isfinite(y).all() and np.isfinite(var).all() and (var > 0).all()):
            bad = int(np.flatnonzero(~(np.isfinite(y).all(1) & np.isfinite(var).all(1)
                                       & (var > 0).all(1)))[0])
            raise ValueError(f"RaytracedSensor: localizer output for run {bad} is not finite "
                             f"or has non-positive variance (y={y[bad]}, var={var[bad]})")
        return y, var


def make(models_dir: str | Path | None = None, localizer: Localizer | None = None,
         data_dir: str | Path | None = None, samples_per_src: int | None = None,
         threads: int | None = None, k_values: tuple[int, ...] | None = None,
         device: str = "cpu", **_: Any) -> RaytracedSensor:
    """Registry factory: ``make_sensor("raytraced", models_dir=DIR[, data_dir=DATA])``.

    ``localizer`` overrides loading ``F_loc`` from ``models_dir``. ``data_dir`` (recommended)
    traces with the solver settings stored in that dataset, the ones ``F_loc`` was trained on;
    otherwise the defaults (``SceneConfig()``, 1e5 rays). ``samples_per_src`` overrides the
    rays; ``threads`` sets the LLVM threads.
    """
    samples_per_src = None if samples_per_src is None else int(float(samples_per_src))
    threads = None if threads is None else int(threads)
    if isinstance(k_values, str):  # from --sensor-opt k_values=50,100,...
        k_values = tuple(int(v) for v in k_values.split(",") if v.strip())
    if localizer is None:
        if models_dir is None:
            raise ValueError("raytraced sensor: needs models_dir (trained F_loc) or localizer")
        from fgraph_models.isac.learning.callbacks import load_localizer

        localizer = load_localizer(models_dir, k_values, device)
    trained = getattr(localizer, "k_values", None)
    if k_values is not None:
        support = tuple(int(v) for v in k_values)
    elif trained is not None:
        support = tuple(int(v) for v in np.asarray(trained).reshape(-1))
    else:
        support = SUBCARRIER_COUNTS
    set_rt_threads(threads)
    if data_dir is not None:
        from fgraph_models.isac.radio.dataset import scene_config_from_metadata

        config = scene_config_from_metadata(data_dir)
    else:
        config = SceneConfig()
    if samples_per_src is not None:
        config = replace(config, samples_per_src=samples_per_src)
    return RaytracedSensor(localizer, config=config, support=support)
