"""Parameter sweeps: closed-loop runs over a grid of configuration fields, scaled out.

A sweep is the Cartesian product of values of any :class:`~fgraph_models.isac.IsacConfig` fields
(``alpha``, ``q_goal``, ``horizon``, ``sigma_w`` …) and of sensor-model fields
(``sensor.implementation_loss_db``, ``sensor.noise_psd_dbm_hz`` … for the analytic sensor, which
change its CKM alike), times methods and seeds. Each grid point's runs are split into shards of
at most ``shard_runs`` runs (seeds × methods × horizons) that step together in one batched
closed loop (:func:`fgraph_models.isac.experiments.runs.closed_loop_shard`), so any executor and
any shard size give identical results. The ``isac sweep`` subcommand is in
:mod:`fgraph_models.isac.cli.sweep`.

Outputs in ``OUT/``: ``sweep.csv`` and ``sweep.parquet`` (one row per run: the grid fields,
``seed``, ``method``, ``horizon``, ``n_steps`` and the cost terms ``J_est``, ``J_ctrl``,
``J_sens``, ``J``, ``efe``), ``summary.csv`` (mean and std over seeds) and, when ``alpha`` is
swept, ``tradeoff.png``: sensing cost against estimation cost as α varies, one curve per method.
Completed shards are kept in ``OUT/shards/`` so an interrupted sweep resumes.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.experiments.executors import Executor, Shard, ShardStore
from fgraph_models.isac.experiments.pipeline.hashing import config_hash
from fgraph_models.isac.experiments.runs import closed_loop_shard
from fgraph_models.isac.store import write_bytes_atomic

COSTS = ("J_est", "J_ctrl", "J_sens", "J", "efe")
SENSOR_PREFIX = "sensor."
DEFAULT_N_STEPS = 1000
#: IsacConfig fields a sweep refuses: changing them would change no result.
UNVARIED = {
    "subcarrier_spacing": "the closed loop never reads IsacConfig.subcarrier_spacing (the "
                          "analytic sensor's spacing is sensor.subcarrier_spacing_hz)",
}


# --------------------------------------------------------------------------- grid


def isac_fields() -> list[str]:
    from fgraph_models.isac.model.config import IsacConfig

    return [f.name for f in dataclasses.fields(IsacConfig)]


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``FIELD=v1,v2,…`` (or ``FIELD=[v1, v2, …]`` as JSON, for list values) as a dict.

    Raises:
        ValueError: a malformed item, an empty value list, an unknown or repeated field.
    """
    fields = set(isac_fields())
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid {item!r} must look like FIELD=v1,v2,...")
        name, text = (s.strip() for s in item.split("=", 1))
        if name in grid:
            raise ValueError(f"--grid field {name!r} is given twice")
        if name not in fields and not name.startswith(SENSOR_PREFIX):
            raise ValueError(f"--grid field {name!r} is neither an IsacConfig field "
                             f"({', '.join(sorted(fields))}) nor sensor.FIELD")
        if name in UNVARIED:
            raise ValueError(f"--grid field {name!r} cannot be swept: {UNVARIED[name]}")
        if text.startswith("["):
            try:
                values = json.loads(text)
            except json.JSONDecodeError as err:
                raise ValueError(f"--grid {name}: {text!r} is not a JSON list: {err}") from err
        else:
            values = [parse_value(v.strip()) for v in text.split(",") if v.strip()]
        if not isinstance(values, list) or not values:
            raise ValueError(f"--grid {name} has no values")
        grid[name] = values
    return grid


def parse_value(text: str) -> Any:
    """``text`` as a JSON value where it parses as one (numbers, lists, ``true``), else as is."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A sweep: grid × methods × seeds, on one sensor/CKM, with a base IsacConfig.

    ``n_steps`` and ``horizon`` may be grid fields or ``base`` fields like any other (the grid
    wins, then ``base``, then ``n_steps`` / the default); ``seeds`` may be a ``range``.
    """

    grid: Mapping[str, Sequence[Any]]
    methods: Sequence[str]
    seeds: Sequence[int]
    n_steps: int | None = None
    base: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    sensor: str = "analytic"
    sensor_kw: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    ckm: str = "analytic"
    ckm_kw: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    shard_runs: int = 16

    def points(self) -> list[dict[str, Any]]:
        names = list(self.grid)
        return [dict(zip(names, values))
                for values in itertools.product(*(self.grid[n] for n in names))]

    def check(self) -> None:
        """Everything checkable before a shard runs: the fields (none of :data:`UNVARIED`,
        ``n_steps`` not given twice), each grid point's ``IsacConfig`` and analytic sensor
        built once, and the estimated memory of a shard and of all records.

        Raises:
            ValueError: naming the field, grid point or size at fault.
        """
        from fgraph_models.isac.experiments.pipeline.schema import (
            check_memory,
            closed_loop_bytes,
        )
        from fgraph_models.isac.experiments.runs import as_tuples
        from fgraph_models.isac.model.config import IsacConfig

        if self.shard_runs < 1:
            raise ValueError(f"--shard-runs must be >= 1, got {self.shard_runs}")
        if self.n_steps is not None and ("n_steps" in self.grid or "n_steps" in self.base):
            raise ValueError("n_steps is given twice: as --n-steps and in --grid/--set")
        for name in self.base:
            if name in UNVARIED:
                raise ValueError(f"--set {name}: {UNVARIED[name]}")
        if len(self.seeds) < 1:
            raise ValueError("a sweep needs at least one seed")
        n_k, horizon, n_steps = 1, 1, 1
        for p, point in enumerate(self.points()):
            isac, model = self._split(point)
            where = ", ".join(f"{k}={v!r}" for k, v in point.items()) or "the base"
            try:
                config = IsacConfig(**{k: as_tuples(v) for k, v in isac.items()})
            except (ValueError, TypeError) as err:
                raise ValueError(f"grid point {p} ({where}): {err}") from None
            if model or self.sensor == "analytic":
                sensor_kw, _ = self._model_kw(isac, model)
                try:
                    from fgraph_models.isac.sensors import make_sensor

                    make_sensor(self.sensor, **sensor_kw)
                except (ValueError, TypeError) as err:
                    raise ValueError(f"grid point {p} ({where}): sensor: {err}") from None
            n_k = max(n_k, len(config.subcarriers))
            horizon = max(horizon, config.horizon)
            n_steps = max(n_steps, config.n_steps)
        runs = len(self.seeds) * len(self.methods)
        check_memory(closed_loop_bytes(runs * len(self.points()), self.shard_runs, n_steps,
                                     horizon, n_k),
                     f"the sweep ({len(self.points())} grid points × {runs} runs of up to "
                     f"{n_steps} steps, horizon up to {horizon})",
                     "lower --seeds, --shard-runs, the steps or the horizon")

    def _split(self, point: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """A grid point's IsacConfig fields (on top of ``base``, with the effective
        ``n_steps``) and its sensor-model fields."""
        isac = {**self.base, **{k: v for k, v in point.items()
                                if not k.startswith(SENSOR_PREFIX)}}
        isac.setdefault("n_steps", DEFAULT_N_STEPS if self.n_steps is None else self.n_steps)
        model = {k[len(SENSOR_PREFIX):]: v for k, v in point.items()
                 if k.startswith(SENSOR_PREFIX)}
        return isac, model

    def _model_kw(self, isac: Mapping[str, Any],
                  model: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        sensor_kw, ckm_kw = dict(self.sensor_kw), dict(self.ckm_kw)
        if model:
            if self.sensor != "analytic" or self.ckm != "analytic":
                raise ValueError("sensor.FIELD grids need the analytic sensor and CKM")
            sensor_kw.update(model)
            ckm_kw.update(model)
        if "subcarriers" in isac:
            sensor_kw["subcarriers"] = isac["subcarriers"]
            ckm_kw["subcarriers"] = isac["subcarriers"]
        return sensor_kw, ckm_kw

    def code_fingerprint(self) -> str:
        """The fingerprint of the code the sweep's shards run (part of every shard key)."""
        from fgraph_models.isac.experiments.fingerprint import code_fingerprint

        modules = ["fgraph_models.isac.experiments.runs", "fgraph_models.isac.model.ckm"]
        for name in (f"fgraph_models.isac.sensors.{self.sensor}",):
            try:
                code_fingerprint([name])
                modules.append(name)
            except ValueError:  # a sensor registered from elsewhere
                pass
        return code_fingerprint(modules)

    def shards(self) -> list[Shard]:
        """The shards, each at most ``shard_runs`` runs of one grid point."""
        if self.shard_runs < 1:
            raise ValueError(f"shard_runs must be >= 1, got {self.shard_runs}")
        code = self.code_fingerprint()
        out = []
        for p, point in enumerate(self.points()):
            isac, model = self._split(point)
            horizon = int(isac.pop("horizon", 10))
            n_steps = int(isac.pop("n_steps"))
            runs = [[int(s), m, horizon] for m in self.methods for s in self.seeds]
            sensor_kw, ckm_kw = self._model_kw(isac, model)
            for c in range(0, len(runs), self.shard_runs):
                kwargs = {"isac": isac, "runs": runs[c:c + self.shard_runs],
                          "n_steps": n_steps,
                          "sensor": {"name": self.sensor, "kw": sensor_kw},
                          "ckm": {"name": self.ckm, "kw": ckm_kw}}
                key = config_hash({**kwargs, "code": code}, 12)
                out.append(Shard(f"p{p:04d}-{key}", closed_loop_shard, kwargs))
        return out


def run_sweep(spec: SweepSpec, executor: Executor, out_dir: str | Path | None = None,
              progress: bool = False) -> Any:
    """Runs the sweep; returns the tidy ``pandas.DataFrame`` (one row per run).

    With ``out_dir``, completed shards persist in ``out_dir/shards`` (a rerun resumes) and the
    tables and plot are written there (see the module docstring).
    """
    import pandas as pd
    from tqdm.auto import tqdm

    shards = spec.shards()
    store = ShardStore(Path(out_dir) / "shards") if out_dir is not None else None
    bar = tqdm(total=len(shards), unit="shard", desc="sweep", disable=not progress)

    def update(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    try:
        results = executor.run(shards, store, progress=update)
    finally:
        bar.close()
    rows = []
    for p, point in enumerate(spec.points()):
        prefix = f"p{p:04d}-"
        for key, result in results.items():
            if key.startswith(prefix):
                for record in result["records"]:
                    rows.append({**{k: _cell(v) for k, v in point.items()}, **record})
    frame = pd.DataFrame(rows)
    order = list(dict.fromkeys([*spec.grid, "method", "horizon", "seed"]))
    frame = frame.sort_values(order, kind="stable", key=_sort_key).reset_index(drop=True)
    if out_dir is not None:
        write_outputs(frame, spec, Path(out_dir))
    return frame


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (list, dict)) else value


def _sort_key(column: Any) -> Any:
    if column.dtype == object:
        return column.astype(str)
    return column


def summarize(frame: Any, spec: SweepSpec) -> Any:
    """Mean and std (population, ddof = 0) of every cost over seeds, per grid point and method."""
    keys = list(dict.fromkeys([*spec.grid, "method", "horizon"]))
    grouped = frame.groupby(keys, sort=False)[list(COSTS)]
    summary = grouped.agg(["mean", lambda x: float(np.std(x))])
    summary.columns = [f"{c}_{'mean' if s == 'mean' else 'std'}" for c, s in summary.columns]
    return summary.reset_index()


def write_outputs(frame: Any, spec: SweepSpec, out: Path) -> None:
    """``sweep.csv``, ``sweep.parquet`` (when pyarrow is present), ``summary.csv``, the plot."""
    import io

    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "sweep.csv", frame.to_csv(index=False).encode())
    try:
        buffer = io.BytesIO()
        frame.to_parquet(buffer, index=False)
        write_bytes_atomic(out / "sweep.parquet", buffer.getvalue())
    except ImportError:
        pass
    write_bytes_atomic(out / "summary.csv", summarize(frame, spec).to_csv(index=False).encode())
    if "alpha" in spec.grid and len(spec.grid["alpha"]) > 1:
        tradeoff_plot(frame, spec, out / "tradeoff.png")
    write_bytes_atomic(out / "sweep.json", json.dumps(
        {"grid": spec.grid, "methods": list(spec.methods), "seeds": list(spec.seeds),
         "n_steps": spec.n_steps, "base": spec.base, "sensor": spec.sensor,
         "code": spec.code_fingerprint(),
         "ckm": spec.ckm, "rows": len(frame)}, indent=2).encode())


def tradeoff_plot(frame: Any, spec: SweepSpec, path: Path) -> None:
    """Sensing cost J_sens against estimation cost J_est as α varies (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fgraph_models.isac.experiments.report import METHOD_COLORS, METHOD_LABELS

    summary = summarize(frame, spec)
    others = [k for k in spec.grid if k != "alpha"]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for keys, group in summary.groupby(["method", *others], sort=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        method = keys[0]
        label = METHOD_LABELS.get(method, method)
        if others:
            label += " (" + ", ".join(f"{k}={v}" for k, v in zip(others, keys[1:])) + ")"
        group = group.sort_values("alpha")
        ax.errorbar(group["J_sens_mean"], group["J_est_mean"], xerr=group["J_sens_std"],
                    yerr=group["J_est_std"], marker="o", capsize=2, label=label,
                    color=METHOD_COLORS.get(method))
        for _, row in group.iterrows():
            ax.annotate(f"α={row['alpha']:.0e}", (row["J_sens_mean"], row["J_est_mean"]),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("Sensing cost J_sens")
    ax.set_ylabel("Estimation cost J_est")
    ax.set_title("Sensing vs estimation cost as α varies")
    ax.grid(True, linestyle=":", alpha=0.6)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buffer = __import__("io").BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    write_bytes_atomic(path, buffer.getvalue())
