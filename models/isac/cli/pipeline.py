"""``isac reproduce`` (the end-to-end pipeline) and the execution options ``isac sweep`` shares."""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path
from typing import Any

from fgraph_models.isac.experiments.sweep import parse_value


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--executor``, ``--scheduler``, ``--workers`` and the TLS files of a shared cluster."""
    group = parser.add_argument_group("execution")
    group.add_argument("--executor", choices=("local", "dask"), default="local",
                       help="local process pool (default) or dask.distributed")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="Dask scheduler address (tcp://… or tls://…); without it an "
                            "embedded LocalCluster starts on 127.0.0.1 with temporary TLS "
                            "credentials")
    group.add_argument("--workers", type=int, default=None,
                       help="local processes / embedded Dask workers (default: CPU count "
                            "for local, 2 for Dask)")
    group.add_argument("--dashboard", action="store_true",
                       help="serve the embedded Dask cluster's dashboard on 127.0.0.1 (off by "
                            "default)")
    group.add_argument("--tls-ca-file", default=None, help="CA certificate (tls:// scheduler)")
    group.add_argument("--tls-cert", default=None, help="client certificate (tls:// scheduler)")
    group.add_argument("--tls-key", default=None, help="client private key (tls:// scheduler)")


def add_plugin_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-plugins``: let method keys name code to import (``package.module:factory``)."""
    parser.add_argument("--allow-plugins", action="store_true",
                        help="allow method keys written as package.module:factory, which import "
                             "and run that code (a configuration never does otherwise; "
                             "installed plugins and registered names need no flag)")


def executor_from_args(args: argparse.Namespace) -> Any:
    """The executor the arguments ask for (ValueError on inconsistent options)."""
    from fgraph_models.isac.experiments.executors import make_executor, tls_security

    security = None
    tls = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if any(tls):
        if not all(tls):
            raise ValueError("--tls-ca-file, --tls-cert and --tls-key go together")
        if args.executor != "dask" or not args.scheduler:
            raise ValueError("TLS options need --executor dask --scheduler tls://…")
        security = tls_security(*tls)
    if args.dashboard and (args.executor != "dask" or args.scheduler):
        raise ValueError("--dashboard is for the embedded Dask cluster (--executor dask "
                         "without --scheduler)")
    return make_executor(args.executor, workers=args.workers, scheduler=args.scheduler,
                         security=security, dashboard=args.dashboard)


def parse_set(items: list[str]) -> dict[str, Any]:
    """``section.key=value`` overrides (values parsed as JSON where possible) as a nested dict.

    Raises:
        ValueError: an item without ``=``, naming it.
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r} must look like section.key=value")
        name, value = item.split("=", 1)
        parts = name.strip().split(".")
        if len(parts) == 1:
            out[parts[0]] = parse_value(value)
        elif len(parts) == 2:
            out.setdefault(parts[0], {})[parts[1]] = parse_value(value)
        else:
            raise ValueError(f"--set {item!r}: use section.key=value (one dot)")
    return out


def load_stages(spec: str | None) -> list[Any]:
    """The default stages, or ``MODULE:ATTR`` naming another list (extending the pipeline)."""
    if spec is None:
        from fgraph_models.isac.experiments.pipeline.stages import STAGES

        return list(STAGES)
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"--stages {spec!r} must look like package.module:NAME")
    try:
        return list(getattr(importlib.import_module(module_name), attr))
    except (ModuleNotFoundError, AttributeError) as err:
        raise ValueError(f"--stages {spec!r} cannot be loaded: {err}") from err


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``isac reproduce``: the whole configuration is checked first (exit status 2, naming the
    key), then the stages run."""
    from fgraph_models.isac.experiments.pipeline import presets
    from fgraph_models.isac.experiments.pipeline.runner import run_pipeline
    from fgraph_models.isac.store import check_writable_dir

    try:
        config = presets.load(args.preset, allow_plugins=args.allow_plugins)
        if args.set:
            config = presets.merge(config, parse_set(args.set), source="--set",
                                   allow_plugins=args.allow_plugins)
        check_writable_dir(args.out, "--out")
        stages = load_stages(args.stages)
        executor = executor_from_args(args)
    except ValueError as err:
        print(f"isac reproduce: error: {err}", file=sys.stderr)
        return 2
    force = [s for s in (args.force or "").split(",") if s]
    started = time.perf_counter()
    with executor:
        result = run_pipeline(config, args.out, stages, executor=executor, force=force,
                              progress=not args.no_progress)
    out = Path(args.out)
    for name, record in result.records.items():
        print(f"  {name:<11} {record.status:<8} {record.wall_s:8.1f} s  key {record.key}")
    total = sum(r.wall_s for r in result.records.values())
    print(f"stages: {total:.1f} s in all; this invocation: {time.perf_counter() - started:.1f} s")
    if (out / "report.html").exists():
        print(f"report: {out / 'report.md'} and {out / 'report.html'}")
    return 0


def register(subparsers: Any) -> None:
    """Adds ``reproduce`` to the ``isac`` command."""
    p = subparsers.add_parser(
        "reproduce", help="run the paper's experiment end to end and write the report",
        description="dataset → training → evaluation → Table I → horizon sweep → trajectory → "
                    "report. Stages whose artifacts are current are skipped; an interrupted "
                    "stage resumes.")
    p.add_argument("--preset", default="quick",
                   help="tiny (CI), quick (default, ~15 min on 2 cores), medium (<= 90 min), "
                        "paper, or CONFIG.toml")
    p.add_argument("--out", required=True, type=Path, help="run folder")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one configuration field (repeatable)")
    p.add_argument("--force", default="", help="comma-separated stages to run again")
    p.add_argument("--stages", default=None, metavar="MODULE:NAME",
                   help="use another stage list (see docs/extending.md)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_plugin_argument(p)
    add_executor_arguments(p)
    p.set_defaults(func=cmd_reproduce)
