"""``isac dataset``: trace the street-canyon channel dataset (resumable), see :mod:`dataset`."""

from __future__ import annotations

import argparse
from dataclasses import replace

from fgraph_models.isac.radio.dataset_presets import PRESETS, get_preset


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``dataset`` subcommand to the ``isac`` dispatcher."""
    p = subparsers.add_parser(
        "dataset", help="ray-trace the channel dataset (Sionna RT street canyon)",
        description="Trace noiseless CFRs at outdoor ME positions into OUT/channels.h5 "
                    "(splits stage1, stage2, test). Rerun the same command to resume.")
    p.add_argument("--out", required=True, help="output folder (gets channels.h5)")
    p.add_argument("--preset", default="quick", choices=sorted(PRESETS),
                   help="split sizes and solver settings (default: quick)")
    p.add_argument("--positions", type=int, default=None,
                   help="total number of positions, split in the preset's proportions")
    p.add_argument("--seed", type=int, default=0, help="seed of the position draw")
    p.add_argument("--samples-per-src", type=int, default=None,
                   help="PathSolver rays per source (default: the preset's, 1e5)")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="receivers per PathSolver call (default: the preset's)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for ray tracing (1: bitwise reproducible; default all)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``isac dataset``; returns the exit code."""
    from fgraph_models.isac.radio.dataset import generate_dataset
    from fgraph_models.isac.radio.scene import SceneConfig

    preset = get_preset(args.preset)
    sizes = preset.sizes if args.positions is None else preset.scaled(args.positions)
    spp = preset.samples_per_src if args.samples_per_src is None else args.samples_per_src
    if spp < 1:
        raise SystemExit(f"isac dataset: --samples-per-src must be >= 1, got {spp}")
    config = replace(SceneConfig(), samples_per_src=int(spp))
    chunk = preset.chunk_size if args.chunk_size is None else args.chunk_size
    path = generate_dataset(args.out, sizes, args.seed, config=config, chunk_size=chunk,
                            progress=not args.no_progress, threads=args.threads)
    print(f"wrote {path} ({', '.join(f'{k} {v}' for k, v in sizes.items())})")
    return 0


if __name__ == "__main__":
    import sys

    parser = argparse.ArgumentParser(prog="isac")
    register(parser.add_subparsers(dest="command"))
    ns = parser.parse_args(["dataset", *sys.argv[1:]])
    sys.exit(ns.func(ns))
