"""``isac variance``: the closed loop over several trained models × closed-loop seeds
(:mod:`fgraph_models.isac.experiments.variance`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from fgraph_models.isac.cli.pipeline import add_executor_arguments, executor_from_args, parse_set
from fgraph_models.isac.experiments.pipeline import presets
from fgraph_models.isac.experiments.variance import (
    DEFAULT_METHODS,
    VarianceStudy,
    run_variance,
    study_config,
    variance_markdown,
)


def cmd_variance(args: argparse.Namespace) -> int:
    """``isac variance``: runs (or resumes) the study; exit status 2 on a bad option, 3 when it
    stopped at its time budget."""
    try:
        base = presets.load(args.preset)
        if args.set:
            base = presets.merge(base, parse_set(args.set), source="--set")
        first = base["seed"] if args.training_seed_base is None else args.training_seed_base
        if args.training_seeds < 2:
            raise ValueError(f"--training-seeds must be at least 2, got {args.training_seeds}")
        methods = [m for m in args.methods.split(",") if m] if args.methods else \
            list(DEFAULT_METHODS)
        study = VarianceStudy(range(first, first + args.training_seeds), args.seeds,
                              args.n_steps, methods, args.shard_runs)
        for r in study.training_seeds:
            study_config(base, study, r)  # every configuration valid before anything runs
        if args.budget_min is not None and args.budget_min <= 0:
            raise ValueError(f"--budget-min must be positive, got {args.budget_min}")
        executor = executor_from_args(args)
    except ValueError as err:
        print(f"isac variance: error: {err}", file=sys.stderr)
        return 2
    with executor:
        summary = run_variance(base, args.out, study, executor=executor,
                               budget_s=None if args.budget_min is None else 60 * args.budget_min,
                               progress=not args.no_progress)
    print(variance_markdown(summary))
    print(f"wrote {Path(args.out) / 'variance.json'} and {Path(args.out) / 'variance.md'}")
    return 0 if summary["complete"] else 3


def register(subparsers: Any) -> None:
    """Adds ``isac variance``."""
    p = subparsers.add_parser(
        "variance", help="the closed loop over several trained models × closed-loop seeds",
        description="Trains --training-seeds F_loc/CKM pairs on one dataset and runs Table I "
                    "for each over --seeds closed-loop seeds; reports the spread from each "
                    "source. Resumable: rerun the same command. Example: isac variance "
                    "--training-seeds 3 --seeds 5 --out runs/variance")
    p.add_argument("--preset", default="quick", help="tiny, quick (default), medium, paper or "
                                                     "CONFIG.toml: dataset and training")
    p.add_argument("--training-seeds", type=int, default=3,
                   help="trained models (default 3), seeds BASE … BASE+n−1")
    p.add_argument("--training-seed-base", type=int, default=None,
                   help="first training seed (default: the preset's master seed)")
    p.add_argument("--seeds", type=int, default=5, help="closed-loop seeds (default 5)")
    p.add_argument("--n-steps", type=int, default=1000, help="closed-loop steps N")
    p.add_argument("--methods", default=None,
                   help=f"comma-separated (default {','.join(DEFAULT_METHODS)})")
    p.add_argument("--shard-runs", type=int, default=25,
                   help="closed-loop runs per shard (default 25: 50 runs in 2 shards)")
    p.add_argument("--budget-min", type=float, default=60.0,
                   help="stop before a stage once this many minutes have passed (default 60)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one configuration field (repeatable)")
    p.add_argument("--out", required=True, type=Path, help="study folder")
    p.add_argument("--no-progress", action="store_true")
    add_executor_arguments(p)
    p.set_defaults(func=cmd_variance)
