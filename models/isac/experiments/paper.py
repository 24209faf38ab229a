"""The paper's experiments as pure functions of (config, sensor, CKM, seeds): Table I, Fig. 4.

Every experiment is a set of runs ``RunSpec(seed, method, horizon)`` simulated together
(:func:`fgraph_models.isac.model.closed_loop.simulate`) and summarised as mean and std over seeds.
A run's result depends only on its own spec (see ``closed_loop``), so any partition of the runs into
shards (:func:`run_shard`) merges exactly (:func:`summarize_table`, :func:`summarize_horizon`).

- :func:`run_table` → ``{"methods": {METHOD: {"J_est": {"mean", "std"}, "J_ctrl", "J_sens",
  "J", "efe"}}, "config": {...}}`` (Table I);
- :func:`run_horizon` → ``{"horizons": [...], "methods": {METHOD: {"avg_cost": [{"mean",
  "std"}, ...]}}, "config": {...}}`` with avg cost J/N per horizon (Fig. 4);
- :func:`run_trajectory` → one recorded run (Fig. 2).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from fgraph_models.isac.model.closed_loop import RunSpec, SimulationResult, simulate
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.costs import COST_KEYS, mean_std
from fgraph_models.isac.model.policies import METHODS, make_policy
from fgraph_models.isac.sensors import Sensor
from fgraph_models.isac.store import set_aside, write_json_atomic, write_text_atomic

__all__ = [
    "PAPER_FIG4",
    "PAPER_TABLE1",
    "config_dict",
    "horizon_runs",
    "run_horizon",
    "run_shard",
    "run_sharded",
    "run_table",
    "run_trajectory",
    "summarize_horizon",
    "summarize_table",
    "table_markdown",
    "table_runs",
    "write_json_atomic",
    "write_text_atomic",
]

Ckm = Callable[[np.ndarray, np.ndarray], np.ndarray]

# The paper's numbers (Table I; Fig. 4), for side-by-side reports. Keys as in our JSON.
PAPER_TABLE1 = {
    "aif": {"J_est": 110.01, "J_ctrl": 1.61, "J_sens": 39.05, "J": 150.67, "efe": -1.453},
    "prior_k_aif_u": {"J_est": 206.55, "J_ctrl": 3.70, "J_sens": 32.77, "J": 243.02,
                      "efe": -0.695},
    "aif_k_greedy_u": {"J_est": 82.12, "J_ctrl": 1357.73, "J_sens": 37.97, "J": 1477.82,
                       "efe": -0.079},
}
PAPER_FIG4 = {
    "horizons": [1, 5, 10, 15, 20],
    "aif": [1.029, 0.188, 0.151, 0.149, 0.149],
    "prior_k_aif_u": [1.288, 0.315, 0.243, 0.248, 0.236],
    "aif_k_greedy_u": [1.598, 1.554, 1.478, 1.459, 1.463],
}


def _check_seeds(seeds: Iterable[int]) -> list[int]:
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: need at least one seed")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct non-negative integers, got {seeds}")
    return seeds


def _check_methods(methods: Iterable[str]) -> list[str]:
    methods = list(methods)
    if not methods:
        raise ValueError("methods: need at least one method")
    for m in methods:
        make_policy(m)  # ValueError naming an unknown method
    return methods


def table_runs(seeds: Iterable[int], methods: Sequence[str], horizon: int) -> list[RunSpec]:
    """The runs of Table I: every seed × method at one horizon."""
    seeds, methods = _check_seeds(seeds), _check_methods(methods)
    return [RunSpec(s, m, int(horizon)) for s in seeds for m in methods]


def horizon_runs(seeds: Iterable[int], methods: Sequence[str],
                 horizons: Sequence[int]) -> list[RunSpec]:
    """The runs of Fig. 4: every seed × method × horizon."""
    horizons = [int(h) for h in horizons]
    if not horizons or min(horizons) < 1:
        raise ValueError(f"horizons must be positive integers, got {horizons}")
    seeds, methods = _check_seeds(seeds), _check_methods(methods)
    return [RunSpec(s, m, h) for h in horizons for s in seeds for m in methods]


def run_shard(
    runs: Sequence[RunSpec], config: IsacConfig, sensor: Sensor, ckm: Ckm, *,
    progress: bool | str = False,
) -> list[dict[str, Any]]:
    """Simulate ``runs`` (any subset of an experiment) together; one record per run.

    The records of disjoint shards concatenate to the records of the whole experiment.
    """
    result = simulate(runs, config, sensor, ckm, progress=progress)
    return result.records()


def run_sharded(
    runs: Sequence[RunSpec], config: IsacConfig, sensor: Sensor, ckm: Ckm, store: str | Path,
    *, shard_size: int = 50, sensor_tag: str = "", progress: bool = False,
) -> list[dict[str, Any]]:
    """:func:`run_shard` over consecutive shards of ``shard_size`` runs, resumable.

    Each finished shard is written atomically to ``store/shard-<key>.json``, ``key`` a hash of
    the config, ``sensor_tag``, the shard's runs and the code the runs execute
    (:func:`~fgraph_models.isac.experiments.fingerprint.code_fingerprint` of this module and of
    the sensor's and CKM's); a rerun loads finished shards instead of simulating them again,
    and a changed source recomputes them. A stored shard that cannot be read is moved aside
    (named on stderr) and recomputed. Returns the records of all runs, in the order of ``runs``.
    """
    from fgraph_models.isac.experiments.fingerprint import code_fingerprint, own_modules

    store = Path(store)
    if shard_size < 1:
        raise ValueError(f"run_sharded: shard_size must be >= 1, got {shard_size}")
    shards = [list(runs[i:i + shard_size]) for i in range(0, len(runs), shard_size)]
    code = code_fingerprint([__name__, *own_modules(sensor, ckm)])
    base = json.dumps(config_dict(config), sort_keys=True) + "|" + sensor_tag + "|" + code
    records: list[dict[str, Any]] = []
    for shard in tqdm(shards, desc="shards", disable=not progress or len(shards) < 2):
        spec = json.dumps([dataclasses.astuple(r) for r in shard])
        key = hashlib.sha256((base + "|" + spec).encode()).hexdigest()[:16]
        path = store / f"shard-{key}.json"
        if path.exists():
            try:
                records.extend(json.loads(path.read_text())["records"])
                continue
            except (OSError, ValueError, KeyError, TypeError) as err:
                set_aside(path, f"shard {path.name}", f"stored result is corrupt ({err})",
                          "recomputing it")
        shard_records = run_shard(shard, config, sensor, ckm,
                                  progress="closed loop" if progress else False)
        write_json_atomic(path, {"runs": json.loads(spec), "records": shard_records})
        records.extend(shard_records)
    return records


def _select(records: Sequence[dict], method: str, horizon: int | None = None) -> list[dict]:
    return [r for r in records if r["method"] == method
            and (horizon is None or r["horizon"] == horizon)]


def config_dict(config: IsacConfig, **extra: Any) -> dict[str, Any]:
    """The config as JSON-ready plain data, plus ``extra`` entries (seeds, sensor, …)."""
    out = json.loads(json.dumps(dataclasses.asdict(config)))
    out.update(extra)
    return out


def summarize_table(records: Sequence[dict], methods: Sequence[str],
                    config_info: dict[str, Any]) -> dict[str, Any]:
    """Table I from per-run records: mean and std over seeds of each cost key per method."""
    table: dict[str, Any] = {}
    for m in methods:
        rows = sorted(_select(records, m), key=lambda r: r["seed"])
        if not rows:
            raise ValueError(f"summarize_table: no records for method {m!r}")
        table[m] = {key: mean_std(np.array([r[key] for r in rows])) for key in COST_KEYS}
    return {"methods": table, "config": config_info}


def summarize_horizon(records: Sequence[dict], methods: Sequence[str], horizons: Sequence[int],
                      config_info: dict[str, Any]) -> dict[str, Any]:
    """Fig. 4 from per-run records: mean and std over seeds of J / N per method and horizon."""
    out: dict[str, Any] = {}
    for m in methods:
        curve = []
        for h in horizons:
            rows = sorted(_select(records, m, int(h)), key=lambda r: r["seed"])
            if not rows:
                raise ValueError(f"summarize_horizon: no records for method {m!r}, horizon {h}")
            curve.append(mean_std(np.array([r["J"] / r["n_steps"] for r in rows])))
        out[m] = {"avg_cost": curve}
    return {"horizons": [int(h) for h in horizons], "methods": out, "config": config_info}


def run_table(
    config: IsacConfig, sensor: Sensor, ckm: Ckm, seeds: Iterable[int],
    methods: Sequence[str] = METHODS, *, progress: bool | str = False,
    info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Table I at ``config.horizon`` over ``config.n_steps`` steps, all runs in one batch."""
    seeds, methods = _check_seeds(seeds), _check_methods(methods)
    records = run_shard(table_runs(seeds, methods, config.horizon), config, sensor, ckm,
                        progress=progress)
    return summarize_table(records, methods, config_dict(config, seeds=seeds, **(info or {})))


def run_horizon(
    config: IsacConfig, sensor: Sensor, ckm: Ckm, seeds: Iterable[int],
    methods: Sequence[str] = METHODS, horizons: Sequence[int] = (1, 5, 10, 15, 20), *,
    progress: bool | str = False, info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Fig. 4: the average cost J/N per method and horizon, all runs in one batch."""
    seeds, methods = _check_seeds(seeds), _check_methods(methods)
    records = run_shard(horizon_runs(seeds, methods, horizons), config, sensor, ckm,
                        progress=progress)
    return summarize_horizon(records, methods, horizons,
                             config_dict(config, seeds=seeds, **(info or {})))


def run_trajectory(config: IsacConfig, sensor: Sensor, ckm: Ckm, seed: int = 0,
                   method: str = "aif", *, progress: bool | str = False) -> SimulationResult:
    """One recorded run (states, beliefs, y, k, u) for Fig. 2."""
    return simulate([RunSpec(int(seed), method, config.horizon)], config, sensor, ckm,
                    record=True, progress=progress)


def table_markdown(table: dict[str, Any], paper: bool = True) -> str:
    """Table I as markdown: mean ± std over seeds, with the paper's row beside ours."""
    header = "| Method | J_est | J_ctrl | J_sens | J | Ave. EFE |\n|---|---|---|---|---|---|\n"
    lines = []
    for m, vals in table["methods"].items():
        cells = [f"{vals[k]['mean']:.2f} ± {vals[k]['std']:.2f}" for k in COST_KEYS[:-1]]
        cells.append(f"{vals['efe']['mean']:.3f} ± {vals['efe']['std']:.3f}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
        if paper and m in PAPER_TABLE1:
            p = PAPER_TABLE1[m]
            lines.append(f"| {m} (paper) | " + " | ".join(
                f"{p[k]:.2f}" for k in COST_KEYS[:-1]) + f" | {p['efe']:.3f} |")
    cfg = table.get("config", {})
    note = (f"\n{len(cfg.get('seeds', []))} seeds, N = {cfg.get('n_steps')} steps, "
            f"T = {cfg.get('horizon')}, sensor {cfg.get('sensor', '?')}; mean ± std over seeds.\n")
    return header + "\n".join(lines) + "\n" + note
