"""``isac sweep``: closed-loop runs over a grid of configuration fields, seeds and methods."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fgraph_models.isac.cli.pipeline import (
    add_executor_arguments,
    add_plugin_argument,
    executor_from_args,
)
from fgraph_models.isac.experiments.pipeline.presets import METHODS
from fgraph_models.isac.experiments.sweep import (
    SweepSpec,
    isac_fields,
    parse_grid,
    parse_value,
    run_sweep,
)
from fgraph_models.isac.model.policies import method_problem
from fgraph_models.isac.store import check_writable_dir


def parse_options(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``key=value`` items of ``flag`` as a dict (values parsed as JSON where possible)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{flag} {item!r} must look like key=value")
        key, value = item.split("=", 1)
        out[key.strip()] = parse_value(value.strip())
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    """``isac sweep``: runs the grid and writes the tables (exit status 2 on a bad option)."""
    try:
        methods = [m for m in args.methods.split(",") if m]
        if not methods:
            raise ValueError(f"--methods {args.methods!r}: choose from {list(METHODS)}")
        for method in methods:
            problem = method_problem(method, allow_plugins=args.allow_plugins)
            if problem:
                raise ValueError(f"--methods: {problem}")
        if args.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
        if args.seed_offset < 0:
            raise ValueError(f"--seed-offset must be >= 0, got {args.seed_offset}")
        spec = SweepSpec(
            grid=parse_grid(args.grid), methods=methods,
            seeds=range(args.seed_offset, args.seed_offset + args.seeds),
            n_steps=args.n_steps, base=parse_options(args.set, "--set"), sensor=args.sensor,
            sensor_kw=parse_options(args.sensor_arg, "--sensor-arg"), ckm=args.ckm,
            ckm_kw=parse_options(args.ckm_arg, "--ckm-arg"), shard_runs=args.shard_runs)
        unknown = [k for k in spec.base if k not in isac_fields()]
        if unknown:
            raise ValueError(f"--set fields {unknown} are not IsacConfig fields")
        spec.check()
        check_writable_dir(args.out, "--out")
        executor = executor_from_args(args)
    except ValueError as err:
        print(f"isac sweep: error: {err}", file=sys.stderr)
        return 2
    with executor:
        frame = run_sweep(spec, executor, args.out, progress=not args.no_progress)
    print(f"{len(frame)} runs → {args.out / 'sweep.csv'}")
    return 0


def register(subparsers: Any) -> None:
    """Adds ``isac sweep``."""
    p = subparsers.add_parser(
        "sweep", help="closed-loop runs over a grid of config fields, seeds and methods",
        description="Example: isac sweep --grid alpha=1e-7,1e-6,1e-5,1e-4 --seeds 5 "
                    "--out runs/alpha")
    p.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2,…",
                   help="an IsacConfig field (or sensor.FIELD) and its values (repeatable)")
    p.add_argument("--methods", default="aif,prior_k_aif_u,aif_k_greedy_u")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--seed-offset", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--n-steps", type=int, default=None,
                   help="closed-loop steps N (default 1000; or sweep it: --grid n_steps=…)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a fixed IsacConfig field for every grid point")
    p.add_argument("--sensor", default="analytic", help="sensor registry name")
    p.add_argument("--sensor-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--ckm", default="analytic", help="CKM registry name")
    p.add_argument("--ckm-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--shard-runs", type=int, default=16, help="runs per shard")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--no-progress", action="store_true")
    add_plugin_argument(p)
    add_executor_arguments(p)
    p.set_defaults(func=cmd_sweep)
