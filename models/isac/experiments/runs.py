"""Closed-loop runs as shard functions, the work unit that sweeps and pipeline stages hand out.

Besides :func:`closed_loop_shard` it holds the sensor/CKM builder the shard functions share.

A run is a ``(seed, method, horizon)`` triple; :func:`closed_loop_shard` simulates a list of
them together in one batched closed loop (:func:`fgraph_models.isac.model.closed_loop.simulate`).
A run's numbers depend only on its own triple and configuration, never on the shard it lands in,
so any executor and any shard size give identical results.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from typing import Any

from fgraph_models.isac.experiments.pipeline.hashing import canonical_json

__all__ = ["as_tuples", "build_component", "closed_loop_shard"]


@functools.lru_cache(maxsize=8)
def build_component(kind: str, spec_json: str) -> Any:
    """The sensor (``kind="sensor"``) or CKM (``kind="ckm"``) of a JSON spec, built once per
    worker process for each spec.

    A spec is ``{"name": registry name, "kw": keyword options}`` for
    :func:`~fgraph_models.isac.sensors.make_sensor` /
    :func:`~fgraph_models.isac.model.ckm.make_ckm`, or ``{"factory": "package.module:function",
    "kw": …}`` for any other constructor.
    """
    spec = json.loads(spec_json)
    if "factory" in spec:  # "package.module:function", called with the keyword options
        import importlib

        module, _, name = spec["factory"].partition(":")
        return getattr(importlib.import_module(module), name)(**spec.get("kw", {}))
    if kind == "sensor":
        from fgraph_models.isac.sensors import make_sensor

        return make_sensor(spec["name"], **spec.get("kw", {}))
    from fgraph_models.isac.model.ckm import make_ckm

    return make_ckm(spec["name"], **spec.get("kw", {}))


def as_tuples(value: Any) -> Any:
    """JSON lists (nested) as tuples: the form :class:`~fgraph_models.isac.IsacConfig` fields
    take after a round trip through a configuration file or a shard's arguments."""
    return tuple(as_tuples(v) for v in value) if isinstance(value, list) else value


def closed_loop_shard(isac: Mapping[str, Any], runs: Sequence[Sequence[Any]], n_steps: int,
                      sensor: Mapping[str, Any], ckm: Mapping[str, Any]) -> dict[str, Any]:
    """Simulates ``runs`` ((seed, method, horizon) triples) together; one record per run.

    Args:
        isac: :class:`~fgraph_models.isac.IsacConfig` field overrides (JSON values).
        n_steps: closed-loop steps N.
        sensor, ckm: specs of :func:`build_component`.
    """
    from fgraph_models.isac.model.closed_loop import RunSpec, simulate
    from fgraph_models.isac.model.config import IsacConfig

    config = IsacConfig(**{k: as_tuples(v) for k, v in isac.items()})
    specs = [RunSpec(int(s), str(m), int(h)) for s, m, h in runs]
    result = simulate(specs, config, build_component("sensor", canonical_json(sensor)),
                      build_component("ckm", canonical_json(ckm)), n_steps=int(n_steps))
    return {"records": result.records()}
