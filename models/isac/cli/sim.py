"""``isac table | horizon | trajectory | render``: the closed-loop experiments of Sec. V.

Examples::

    isac table --sensor analytic --seeds 10 --out runs/table
    isac horizon --sensor analytic --horizons 1,5,10,15,20 --seeds 10 --out runs/horizon
    isac trajectory --sensor analytic --out runs/trajectory
    isac render --stage planning --horizon 3 --out planning.svg
    isac render --stage inference --style forney --out inference.pdf

``--steps`` shortens the runs (default: the config's N = 1000), ``--seed-base`` shifts the seeds
(seeds are ``seed_base … seed_base + seeds − 1``). ``table`` and ``horizon`` keep finished shards
in ``OUT/shards`` and resume from them when rerun with the same arguments.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["build_config", "build_models", "register"]


def _key_values(items: list[str] | None, flag: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _int_list(text: str, flag: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag}: expected comma-separated integers, got {text!r}") from None
    if not values:
        raise ValueError(f"{flag}: empty list")
    return values


def _common(p: argparse.ArgumentParser, seeds: bool = True) -> None:
    p.add_argument("--sensor", default="analytic", help="sensor name (default: analytic)")
    p.add_argument("--sensor-opt", action="append", metavar="KEY=VALUE",
                   help="keyword option for the sensor (repeatable; VALUE read as JSON)")
    p.add_argument("--ckm", default=None,
                   help="CKM name (default: analytic for the analytic sensor, else learned)")
    p.add_argument("--ckm-opt", action="append", metavar="KEY=VALUE",
                   help="keyword option for the CKM (repeatable; VALUE read as JSON)")
    p.add_argument("--models", default=None, metavar="DIR",
                   help="trained F_loc / F_ckm (isac train --out DIR): the ray-traced sensor's "
                        "localizer and the learned CKM")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the dataset F_loc was trained on: the ray-traced sensor traces with its "
                        "solver settings")
    p.add_argument("--steps", type=int, default=None, help="closed-loop steps N (default 1000)")
    p.add_argument("--horizon", type=int, default=None, help="planning horizon T (default 10)")
    if seeds:
        p.add_argument("--seeds", type=int, default=10, help="number of seeds (default 10)")
        p.add_argument("--seed-base", type=int, default=0, help="first seed (default 0)")
        p.add_argument("--methods", default=None,
                       help="comma-separated method keys (default: all five)")
        p.add_argument("--shard-size", type=int, default=50,
                       help="runs per batched shard (default 50)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.add_argument("--allow-plugins", action="store_true",
                   help="allow method keys written as package.module:factory (imports it)")


def _reporting(func):
    """Turn a ``ValueError`` of a subcommand into a one-line message and exit code 2.

    Set ``ISAC_TRACEBACK=1`` to get the full traceback instead.
    """

    @functools.wraps(func)
    def wrapper(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except ValueError as err:
            if os.environ.get("ISAC_TRACEBACK"):
                raise
            print(f"isac {args.command}: error: {err}", file=sys.stderr)
            return 2

    return wrapper


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``table``, ``horizon``, ``trajectory`` and ``render`` to the ``isac`` dispatcher."""
    p = subparsers.add_parser("table", help="Table I: cost terms per method (mean, std over seeds)")
    _common(p)
    p.add_argument("--out", required=True, help="output folder (gets table.json, table.md)")
    p.set_defaults(func=_reporting(run_table_cmd))

    p = subparsers.add_parser("horizon", help="Fig. 4: average cost J/N versus planning horizon")
    _common(p)
    p.add_argument("--horizons", default="1,5,10,15,20", help="default: 1,5,10,15,20")
    p.add_argument("--out", required=True,
                   help="output folder (gets horizon.json, horizon.png, horizon.pdf)")
    p.set_defaults(func=_reporting(run_horizon_cmd))

    p = subparsers.add_parser("trajectory", help="Fig. 2: AIF trajectory coloured by k over "
                              "the CKM's variance map")
    _common(p, seeds=False)
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--method", default="aif", help="method key (default aif)")
    p.add_argument("--map-k", type=int, default=200, help="k of the variance map (default 200)")
    p.add_argument("--out", required=True,
                   help="output folder (gets trajectory.png, .pdf, .npz, .json)")
    p.set_defaults(func=_reporting(run_trajectory_cmd))

    p = subparsers.add_parser("render", help="draw the agent's factor graph with its numbered "
                              "schedule (Fig. 3: three panels; inference: one)")
    p.add_argument("--stage", default="planning", choices=("planning", "inference"))
    p.add_argument("--horizon", type=int, default=3, help="time slices drawn (default 3)")
    p.add_argument("--style", default="bipartite", choices=("bipartite", "forney"),
                   help="bipartite factor graph (default) or Forney-style (variables as edges)")
    p.add_argument("--one-panel", action="store_true",
                   help="planning: all three passes in one panel, coloured by pass")
    p.add_argument("--no-legend", action="store_true", help="leave the legend out")
    p.add_argument("--out", required=True,
                   help="output file (.svg, .pdf, .png, .dot, .tex for TikZ, .json layout)")
    p.set_defaults(func=_reporting(run_render_cmd))


def build_config(args: argparse.Namespace):
    """``IsacConfig`` with the paper's defaults, changed by ``--steps`` and ``--horizon``."""
    from fgraph_models.isac.model.config import IsacConfig

    changes = {}
    if getattr(args, "steps", None) is not None:
        changes["n_steps"] = args.steps
    if getattr(args, "horizon", None) is not None:
        changes["horizon"] = args.horizon
    return IsacConfig(**changes)


def build_models(args: argparse.Namespace, config) -> tuple[Any, Any, dict[str, Any]]:
    """The sensor and the CKM named on the command line, and a description for the JSON."""
    from fgraph_models.isac.model.ckm import AnalyticCkm, make_ckm
    from fgraph_models.isac.sensors import make_sensor

    sensor_opts = _key_values(args.sensor_opt, "--sensor-opt")
    ckm_opts = _key_values(args.ckm_opt, "--ckm-opt")
    if args.sensor == "analytic":
        sensor_opts.setdefault("subcarriers", config.subcarriers)
    models_dir, data_dir = getattr(args, "models", None), getattr(args, "data", None)
    if args.sensor == "raytraced" and models_dir is None and "models_dir" not in sensor_opts:
        raise ValueError("--sensor raytraced needs --models DIR (a trained F_loc: isac train)")
    if models_dir is not None and args.sensor != "analytic":
        sensor_opts.setdefault("models_dir", models_dir)
    if data_dir is not None and args.sensor != "analytic":
        sensor_opts.setdefault("data_dir", data_dir)
    sensor = make_sensor(args.sensor, **sensor_opts)
    ckm_name = args.ckm or ("analytic" if args.sensor == "analytic" else "learned")
    if ckm_name == "learned" and models_dir is not None:
        ckm_opts.setdefault("models_dir", models_dir)
    if ckm_name == "analytic" and args.sensor == "analytic" and not ckm_opts:
        ckm = AnalyticCkm(sensor)  # exactly the sensor's map
    else:
        ckm = make_ckm(ckm_name, **ckm_opts)
    info = {"sensor": args.sensor, "sensor_options": _jsonable(sensor_opts),
            "ckm": ckm_name, "ckm_options": _jsonable(ckm_opts)}
    return sensor, ckm, info


def _jsonable(obj: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(obj, default=str))


def _seeds_methods(args: argparse.Namespace) -> tuple[list[int], list[str]]:
    from fgraph_models.isac.model.policies import METHODS

    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed_base < 0:
        raise ValueError(f"--seed-base must be >= 0, got {args.seed_base}")
    seeds = list(range(args.seed_base, args.seed_base + args.seeds))
    methods = list(METHODS) if not args.methods else [
        m.strip() for m in args.methods.split(",") if m.strip()]
    return seeds, methods


def check_run(args: argparse.Namespace, config: Any, methods: list[str], runs: int,
              horizon: int) -> Path:
    """Everything checkable before any work: ``--out`` writable, the methods known (code named
    as ``module:factory`` only with ``--allow-plugins``), the run's estimated memory against
    the available memory; returns the output folder.

    Raises:
        ValueError: naming the option.
    """
    from fgraph_models.isac.experiments.pipeline.schema import check_memory, closed_loop_bytes
    from fgraph_models.isac.model.policies import method_problem
    from fgraph_models.isac.store import check_writable_dir

    out = check_writable_dir(args.out, "--out")
    for method in methods:
        problem = method_problem(method, allow_plugins=getattr(args, "allow_plugins", False))
        if problem:
            raise ValueError(f"--methods: {problem}")
    shard = getattr(args, "shard_size", 1)
    if shard < 1:
        raise ValueError(f"--shard-size must be >= 1, got {shard}")
    check_memory(closed_loop_bytes(runs, shard, config.n_steps, horizon,
                                   len(config.subcarriers)),
                 f"{runs} runs of {config.n_steps} steps at horizon {horizon}",
                 "lower --seeds, --shard-size, --steps or --horizon(s)")
    return out


def _count(args: argparse.Namespace) -> tuple[int, list[str]]:
    """The number of seeds and the methods, without building the seed list (it may be huge)."""
    from fgraph_models.isac.model.policies import METHODS

    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    methods = list(METHODS) if not args.methods else [
        m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods:
        raise ValueError("--methods is empty")
    return args.seeds, methods


def run_table_cmd(args: argparse.Namespace) -> int:
    """``isac table``: writes OUT/table.json and OUT/table.md."""
    from fgraph_models.isac.experiments.paper import (
        config_dict,
        run_sharded,
        summarize_table,
        table_markdown,
        table_runs,
    )
    from fgraph_models.isac.store import write_json_atomic, write_text_atomic

    config = build_config(args)
    n_seeds, methods = _count(args)
    out = check_run(args, config, methods, n_seeds * len(methods), config.horizon)
    sensor, ckm, info = build_models(args, config)
    seeds, methods = _seeds_methods(args)
    runs = table_runs(seeds, methods, config.horizon)
    records = run_sharded(runs, config, sensor, ckm, out / "shards", shard_size=args.shard_size,
                          sensor_tag=json.dumps(info, sort_keys=True),
                          progress=not args.no_progress)
    table = summarize_table(records, methods, config_dict(config, seeds=seeds, **info))
    write_json_atomic(out / "table.json", table)
    write_text_atomic(out / "table.md", table_markdown(table))
    print(table_markdown(table))
    print(f"wrote {out / 'table.json'} and {out / 'table.md'}")
    return 0


def run_horizon_cmd(args: argparse.Namespace) -> int:
    """``isac horizon``: writes OUT/horizon.json and the Fig. 4 plot (PNG, PDF)."""
    from fgraph_models.isac.experiments.figures import plot_horizon
    from fgraph_models.isac.experiments.paper import (
        config_dict,
        horizon_runs,
        run_sharded,
        summarize_horizon,
    )
    from fgraph_models.isac.store import write_json_atomic

    config = build_config(args)
    horizons = _int_list(args.horizons, "--horizons")
    if min(horizons) < 1:
        raise ValueError(f"--horizons must be >= 1, got {horizons}")
    n_seeds, methods = _count(args)
    out = check_run(args, config, methods, n_seeds * len(methods) * len(horizons),
                    max(horizons))
    sensor, ckm, info = build_models(args, config)
    seeds, methods = _seeds_methods(args)
    runs = horizon_runs(seeds, methods, horizons)
    records = run_sharded(runs, config, sensor, ckm, out / "shards", shard_size=args.shard_size,
                          sensor_tag=json.dumps(info, sort_keys=True),
                          progress=not args.no_progress)
    result = summarize_horizon(records, methods, horizons,
                               config_dict(config, seeds=seeds, **info))
    write_json_atomic(out / "horizon.json", result)
    figs = plot_horizon(result, out / "horizon")
    for m, vals in result["methods"].items():
        curve = ", ".join(f"{v['mean']:.3f}" for v in vals["avg_cost"])
        print(f"{m:16s} J/N at T = {horizons}: {curve}")
    print(f"wrote {out / 'horizon.json'}, " + ", ".join(str(f) for f in figs))
    return 0


def run_trajectory_cmd(args: argparse.Namespace) -> int:
    """``isac trajectory``: one recorded run drawn over the variance map (Fig. 2)."""
    import numpy as np

    from fgraph_models.isac.experiments.figures import plot_trajectory
    from fgraph_models.isac.experiments.paper import run_trajectory
    from fgraph_models.isac.store import atomic_path, write_json_atomic

    config = build_config(args)
    if args.map_k not in config.subcarriers:
        raise ValueError(f"--map-k {args.map_k} is outside K = {config.subcarriers}")
    out = check_run(args, config, [args.method], 1, config.horizon)
    sensor, ckm, info = build_models(args, config)
    result = run_trajectory(config, sensor, ckm, seed=args.seed, method=args.method,
                            progress=not args.no_progress)
    states, k = result.states[0], result.k[0]
    with atomic_path(out / "trajectory.npz") as tmp, open(tmp, "wb") as handle:
        np.savez(handle, states=states, beliefs=result.beliefs[0], y=result.observations[0],
                 k=k, u=result.u[0])
    counts = {int(v): int((k == v).sum()) for v in config.subcarriers}
    summary = {"seed": args.seed, "method": args.method, "n_steps": result.n_steps,
               "k_counts": counts, **{key: float(v[0]) for key, v in result.costs.items()},
               **info}
    write_json_atomic(out / "trajectory.json", summary)
    figs = plot_trajectory(states, k, ckm, config, out / "trajectory", map_k=args.map_k,
                           scene=getattr(sensor, "model", None))
    print(f"k counts: {counts}")
    print("wrote " + ", ".join(str(f) for f in figs) + f", {out / 'trajectory.npz'}")
    return 0


def run_render_cmd(args: argparse.Namespace) -> int:
    """``isac render``: the planning graph with its backward pass, forward pass for u and
    forward pass for k as three panels (Fig. 3), or the inference slice in one panel."""
    from fgraph.render import render
    from fgraph_models.isac.model.config import IsacConfig
    from fgraph_models.isac.model.graph import (
        inference_graph,
        inference_schedule,
        planning_graph,
        planning_passes,
        planning_schedule,
    )

    if args.horizon < 1:
        raise ValueError(f"--horizon must be >= 1, got {args.horizon}")
    out = Path(args.out)
    config = IsacConfig(horizon=args.horizon)
    options = {"style": args.style, "legend": not args.no_legend}
    if args.stage == "planning":
        written = render(planning_graph(config, args.horizon), out,
                         planning_schedule(args.horizon), passes=planning_passes(args.horizon),
                         panels=not args.one_panel, **options)
    else:
        written = render(inference_graph(config), out, inference_schedule(),
                         chain=("s_prev", "s"), **options)
    print(f"wrote {written}")
    return 0
