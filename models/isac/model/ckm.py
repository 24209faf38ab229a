"""CKM callbacks for the planning stage (eq. ``cov_pred``).

A CKM is any callable ``ckm(positions (n, 2), k (n,)) -> variances (n, 2)``: the diagonal
(σ_x², σ_y²) of Σ̂^ckm(l_x, l_y, k). The planner calls it once per plan over all horizon steps
and all candidate k, so implementations must be vectorised.

- :class:`AnalyticCkm`: the analytic sensor's own map (``fgraph_models.isac.sensors.analytic``),
  i.e. a
  perfectly calibrated CKM. With it, planning and sensing share one observation model.
- The learned CKM (the paper's MLP, eq. ``cov_mlp``) is created through :func:`make_ckm` as
  ``"learned"`` (from ``fgraph_models.isac.ckm_learned`` or
  ``fgraph_models.isac.learning.callbacks.load_ckm``).

:func:`check_ckm_output` is the shared check of a callback's answer (shape, finite, > 0).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from fgraph_models.isac.sensors.analytic import AnalyticSensor, AnalyticSensorModel

__all__ = ["AnalyticCkm", "check_ckm_output", "make_ckm", "register_ckm"]

Ckm = Callable[[np.ndarray, np.ndarray], np.ndarray]


class AnalyticCkm:
    """The analytic localization-variance map as a CKM callback.

    ``AnalyticCkm(sensor)`` answers with exactly the variances that ``sensor`` (an
    :class:`~fgraph_models.isac.sensors.analytic.AnalyticSensor`) reports; ``AnalyticCkm()`` builds
    the
    default sensor model. Keyword fields go to :class:`AnalyticSensorModel`.
    """

    def __init__(
        self,
        sensor: AnalyticSensor | None = None,
        subcarriers: tuple[int, ...] = (50, 100, 150, 200, 250, 300, 350, 400),
        **model_fields: Any,
    ) -> None:
        if sensor is None:
            sensor = AnalyticSensor(AnalyticSensorModel(**model_fields), subcarriers=subcarriers)
        elif model_fields:
            raise ValueError("AnalyticCkm: give either sensor or model fields, not both")
        self.sensor = sensor

    def __call__(self, positions: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Variances (σ_x², σ_y²) ``(n, 2)`` at ``positions (n, 2)`` with ``k (n,)`` subcarriers."""
        return self.sensor.variances(positions, k)


def check_ckm_output(variances: Any, n: int, who: str = "ckm") -> np.ndarray:
    """Check a CKM answer: shape ``(n, 2)``, finite and strictly positive. Returns float64."""
    arr = np.asarray(variances, dtype=np.float64)
    if arr.shape != (n, 2):
        raise ValueError(f"{who}: returned variances of shape {arr.shape}, expected ({n}, 2)")
    if not np.all(np.isfinite(arr)):
        row = int(np.argmax(~np.isfinite(arr).all(axis=1)))
        raise ValueError(f"{who}: returned NaN or inf variances (row {row})")
    if np.any(arr <= 0):
        row = int(np.argmax((arr <= 0).any(axis=1)))
        raise ValueError(f"{who}: returned non-positive variances (row {row}: {arr[row].tolist()})")
    return arr


_REGISTRY: dict[str, Callable[..., Ckm]] = {"analytic": AnalyticCkm}


def register_ckm(name: str, factory: Callable[..., Ckm]) -> None:
    """Register ``factory(**kw) -> ckm`` under ``name``."""
    _REGISTRY[name] = factory


def _learned_factory() -> Callable[..., Ckm] | None:
    """``ckm_learned.make`` if that module exists, else ``learned.load_ckm`` (models_dir=…)."""
    for module_name, attr in (("fgraph_models.isac.ckm_learned", "make"),
                              ("fgraph_models.isac.learning.callbacks", "load_ckm")):
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:
                raise
            continue
        if "learned" in _REGISTRY:  # the module registered itself on import
            return _REGISTRY["learned"]
        if hasattr(module, attr):
            return getattr(module, attr)
    return None


def make_ckm(name: str, **kw: Any) -> Ckm:
    """Create the CKM registered as ``name``: ``"analytic"``, or ``"learned"`` (trained MLP).

    ``"learned"`` comes from ``fgraph_models.isac.ckm_learned.make`` or, failing that,
    ``fgraph_models.isac.learning.callbacks.load_ckm`` (e.g.
    ``make_ckm("learned", models_dir="runs/models")``).
    """
    if name == "learned" and name not in _REGISTRY:
        factory = _learned_factory()
        if factory is not None:
            register_ckm(name, factory)
    if name not in _REGISTRY:
        known = ", ".join(sorted(_REGISTRY))
        raise ValueError(f"make_ckm: unknown CKM {name!r}; available: {known}")
    return _REGISTRY[name](**kw)
