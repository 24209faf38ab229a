"""The checked schema of a pipeline configuration: every value's type and range, before any stage.

:func:`check_config` validates a whole configuration (a preset, a ``CONFIG.toml`` merged onto
one, ``--set`` overrides): each key's type and range, the methods and sensor against the
registries (never importing a module unless ``allow_plugins``), the settings each stage
resolves (``IsacConfig``, ``TrainConfig``, the dataset's ``SceneConfig``), and an estimate of
the run's memory against the memory available. Every error names the key, the value and what is
allowed, so a bad configuration stops before the first stage runs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = [
    "ConfigError",
    "available_memory_bytes",
    "check_config",
    "check_int",
    "check_memory",
    "closed_loop_bytes",
]


class ConfigError(ValueError):
    """A configuration value that is refused (a ``ValueError`` naming the key)."""


def check_int(value: Any, where: str, *, minimum: int | None = None,
              maximum: int | None = None, none_ok: bool = False) -> int | None:
    """``value`` as an int within ``[minimum, maximum]`` (``None`` passes with ``none_ok``).

    Raises:
        ConfigError: a non-integer (``True`` and ``2.0`` included) or a value out of range,
            naming ``where``.
    """
    if value is None and none_ok:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{where} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{where} must be <= {maximum}, got {value}")
    return value


def _int_list(value: Any, where: str, *, minimum: int = 1) -> list[int]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where} must be a non-empty list of integers, got {value!r}")
    return [check_int(v, f"{where}[{i}]", minimum=minimum) for i, v in enumerate(value)]


def _one_of(value: Any, where: str, allowed: Sequence[Any]) -> Any:
    if not isinstance(value, str) or value not in allowed:
        raise ConfigError(f"{where} must be one of {list(allowed)}, got {value!r}")
    return value


def _methods(value: Any, where: str, allow_plugins: bool) -> list[str]:
    from fgraph_models.isac.model.policies import method_problem

    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where} must be a non-empty list of method keys, got {value!r}")
    for i, key in enumerate(value):
        problem = method_problem(key, allow_plugins=allow_plugins)
        if problem:
            raise ConfigError(f"{where}[{i}]: {problem}")
    return value


#: The memory one closed-loop run holds per step while it runs and per planned step and
#: subcarrier count while it plans (bytes), and the records every finished run leaves behind:
#: upper bounds, about 3 times the peak-RSS growth of one shard of 50 AIF runs on the
#: analytic sensor (109 B per run-step at N = 1000, T = 10; 356 B per plan entry at N = 200,
#: T = 200; measured with ``resource.getrusage`` around ``experiments.runs.closed_loop_shard``).
BYTES_PER_RUN_STEP = 256
BYTES_PER_PLAN_ENTRY = 1024
BYTES_PER_RECORD = 1024


def closed_loop_bytes(runs: int, shard_runs: int, n_steps: int, horizon: int,
                      n_subcarriers: int) -> int:
    """Estimated peak memory of ``runs`` closed-loop runs simulated ``shard_runs`` at a time."""
    batch = min(runs, shard_runs)
    return (batch * (n_steps * BYTES_PER_RUN_STEP + horizon * n_subcarriers * BYTES_PER_PLAN_ENTRY)
            + runs * BYTES_PER_RECORD)


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` (or the physical memory), ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_memory(estimate: int, what: str, hint: str) -> None:
    """Refuses work whose estimated memory exceeds the memory available, showing both.

    Raises:
        ConfigError: ``estimate`` > the available memory, naming ``what`` and ``hint``.
    """
    available = available_memory_bytes()
    if available is not None and estimate > available:
        raise ConfigError(f"{what} would need about {_gib(estimate)} of memory, more than the "
                          f"{_gib(available)} available; {hint}")


def _section(config: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    value = config.get(name)
    if not isinstance(value, Mapping):
        raise ConfigError(f"[{name}] must be a table of options, got {value!r}")
    return value


def _resolved(where: str, build: Callable[[], Any]) -> Any:
    """``build()``, its ``ValueError`` / ``TypeError`` re-raised naming ``where``."""
    try:
        return build()
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{where}: {err}") from None


def check_config(config: Mapping[str, Any], *, sensors: Sequence[str],
                 preset_names: Sequence[str], allow_plugins: bool = False) -> None:
    """Validates a complete pipeline configuration (see the module docstring); ``sensors`` and
    ``preset_names`` are the allowed values of ``sensor`` and of the ``preset`` keys.

    Raises:
        ConfigError: the first refused value, naming its key (``section.key``).
    """
    from fgraph_models.isac.experiments.runs import as_tuples

    if not isinstance(config.get("name", ""), str):
        raise ConfigError(f"name must be a string, got {config.get('name')!r}")
    check_int(config.get("seed"), "seed", minimum=0, maximum=2**63 - 1)
    _one_of(config.get("sensor"), "sensor", sensors)
    isac = _section(config, "isac")
    from fgraph_models.isac.model.config import IsacConfig

    for key, value in isac.items():  # one key at a time, so the error names it
        _resolved(f"isac.{key} = {value!r}", lambda k=key, v=value: IsacConfig(**{k: as_tuples(v)}))
    isac_config = _resolved("[isac]", lambda: IsacConfig(**{k: as_tuples(v)
                                                             for k, v in isac.items()}))
    ks = list(isac_config.subcarriers)

    table, horizon, trajectory = (_section(config, s) for s in ("table", "horizon", "trajectory"))
    for name, section in (("table", table), ("horizon", horizon)):
        check_int(section.get("seeds"), f"{name}.seeds", minimum=1)
        check_int(section.get("shard_runs"), f"{name}.shard_runs", minimum=1)
        _methods(section.get("methods"), f"{name}.methods", allow_plugins)
    horizons = _int_list(horizon.get("horizons"), "horizon.horizons")
    check_int(horizon.get("n_steps"), "horizon.n_steps", minimum=1)
    check_int(trajectory.get("seed"), "trajectory.seed", minimum=0)
    check_int(trajectory.get("n_steps"), "trajectory.n_steps", minimum=1, none_ok=True)
    _methods([trajectory.get("method")], "trajectory.method", allow_plugins)
    if trajectory.get("map_k") not in ks:
        raise ConfigError(f"trajectory.map_k must be one of isac.subcarriers {ks}, "
                          f"got {trajectory.get('map_k')!r}")
    # the k trace: F_loc's error at points of the reference line (error_points 0: off)
    check_int(trajectory.get("error_points"), "trajectory.error_points", minimum=0)
    check_int(trajectory.get("error_draws"), "trajectory.error_draws", minimum=1)
    check_int(trajectory.get("error_seed"), "trajectory.error_seed", minimum=0)
    error_k = trajectory.get("error_k")
    if error_k is not None and error_k not in ks:
        raise ConfigError(f"trajectory.error_k = {error_k!r} is not in K = {ks}")

    raytraced = config.get("sensor") == "raytraced"
    dataset, training, evaluation = (_section(config, s)
                                     for s in ("dataset", "training", "evaluation"))
    for key in ("positions", "samples_per_src", "chunk_size", "threads"):
        check_int(dataset.get(key), f"dataset.{key}", minimum=3 if key == "positions" else 1,
                  none_ok=True)
    _one_of(dataset.get("preset"), "dataset.preset", preset_names)
    _one_of(training.get("preset"), "training.preset", preset_names)
    check_int(evaluation.get("seed"), "evaluation.seed", minimum=0)
    map_ks = _int_list(evaluation.get("map_ks"), "evaluation.map_ks")
    if raytraced:
        from fgraph_models.isac.experiments.pipeline.dataset_stage import dataset_settings
        from fgraph_models.isac.experiments.pipeline.stages import train_config

        _resolved("[dataset]", lambda: dataset_settings(config))
        _resolved("[training]", lambda: train_config(config))
        bad = [k for k in map_ks if k not in ks]
        if bad:
            raise ConfigError(f"evaluation.map_ks {bad} are not in isac.subcarriers {ks}")

    n_k = len(ks)
    table_runs = table["seeds"] * len(table["methods"])
    check_memory(closed_loop_bytes(table_runs, table["shard_runs"], isac_config.n_steps,
                                   isac_config.horizon, n_k),
                 f"the table stage ({table_runs} runs of {isac_config.n_steps} steps, horizon "
                 f"{isac_config.horizon})", "lower table.seeds, table.shard_runs, "
                 "isac.n_steps or isac.horizon")
    horizon_runs = horizon["seeds"] * len(horizon["methods"]) * len(horizons)
    check_memory(closed_loop_bytes(horizon_runs, horizon["shard_runs"], horizon["n_steps"],
                                   max(horizons), n_k),
                 f"the horizon stage ({horizon_runs} runs of {horizon['n_steps']} steps, "
                 f"horizons up to {max(horizons)})", "lower horizon.seeds, horizon.shard_runs, "
                 "horizon.n_steps or horizon.horizons")
