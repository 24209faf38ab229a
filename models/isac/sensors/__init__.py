"""Sensors: the inference-stage observation model (eq. ``loc_model``) of the closed loop, by name.

The contract (:class:`Sensor`, :func:`check_measure_input`, :class:`RowStreams`) is in
:mod:`fgraph_models.isac.sensors.protocol` and re-exported here. Sensors are created by name
through :func:`make_sensor`. The registry is open: another module (e.g.
``fgraph_models.isac.sensors.raytraced``) adds its own with :func:`register_sensor`, or is found
lazily under ``fgraph_models.isac.sensors.<name>`` if that module defines ``make(**kw)``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from fgraph_models.isac.sensors.protocol import RowStreams, Sensor, check_measure_input

__all__ = [
    "RowStreams",
    "Sensor",
    "available_sensors",
    "check_measure_input",
    "make_sensor",
    "register_sensor",
]


_REGISTRY: dict[str, Callable[..., Sensor]] = {}


def register_sensor(name: str, factory: Callable[..., Sensor]) -> None:
    """Register ``factory(**kw) -> Sensor`` under ``name`` (replacing any previous one)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_sensor: name must be a non-empty string, got {name!r}")
    _REGISTRY[name] = factory


def available_sensors() -> tuple[str, ...]:
    """Names registered so far (lazily found modules appear after their first use)."""
    return tuple(sorted(_REGISTRY))


def make_sensor(name: str, **kw: Any) -> Sensor:
    """Create the sensor registered as ``name`` (e.g. ``"analytic"``) with keyword options."""
    if name not in _REGISTRY:
        try:
            module = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            module = None
        if module is not None and name not in _REGISTRY and hasattr(module, "make"):
            register_sensor(name, module.make)
    if name not in _REGISTRY:
        raise ValueError(f"make_sensor: unknown sensor {name!r}; available: "
                         f"{', '.join(available_sensors()) or 'none'}")
    return _REGISTRY[name](**kw)


def _make_analytic(**kw: Any) -> Sensor:
    from fgraph_models.isac.sensors.analytic import AnalyticSensor

    return AnalyticSensor(**kw)


register_sensor("analytic", _make_analytic)
