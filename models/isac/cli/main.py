"""The ``isac`` console script.

Each group of subcommands lives in its own module, which exposes ``register(subparsers)``:

- ``fgraph_models.isac.cli.sim``: ``table``, ``horizon``, ``trajectory``, ``render`` (closed loop);
- ``fgraph_models.isac.cli.data``: ``dataset`` (Sionna RT channels);
- ``fgraph_models.isac.cli.learn``: ``train``, ``evaluate`` (localization network and CKM);
- ``fgraph_models.isac.cli.pipeline``: ``reproduce`` (end-to-end pipeline, Dask);
- ``fgraph_models.isac.cli.sweep``: ``sweep`` (closed loop over a grid of configuration fields);
- ``fgraph_models.isac.cli.variance``: ``variance`` (trained models × closed-loop seeds).

Each registered subcommand sets ``func`` (``args -> int``) with ``set_defaults``.

As an application, the script turns on JAX's persistent compilation cache
(:func:`fgraph.core.enable_persistent_cache`: ``$FGRAPH_JAX_CACHE``, else
``$XDG_CACHE_HOME/fgraph/jax``, else ``~/.cache/fgraph/jax``), so a second process that plans
with the same (config, T, batch shape) loads the compiled programs instead of compiling them
again; ``isac --no-compile-cache COMMAND …`` or ``FGRAPH_JAX_CACHE=off`` leaves it off.
Results do not depend on it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fgraph_models.isac.system_deps import SystemDependencyError, missing_line

COMMAND_MODULES = (
    "fgraph_models.isac.cli.sim",
    "fgraph_models.isac.cli.data",
    "fgraph_models.isac.cli.learn",
    "fgraph_models.isac.cli.pipeline",
    "fgraph_models.isac.cli.sweep",
    "fgraph_models.isac.cli.variance",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand group registered."""
    parser = argparse.ArgumentParser(
        prog="isac",
        description="Active-inference closed-loop ISAC: experiments, data, training, reports.",
    )
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not keep compiled programs on disk (by default JAX's "
                             "persistent compilation cache is on: $FGRAPH_JAX_CACHE, else "
                             "~/.cache/fgraph/jax)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name == module_name:  # the group is not part of this installation
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``isac`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if not args.no_compile_cache:
        from fgraph.core import enable_persistent_cache

        enable_persistent_cache()
    try:
        return int(args.func(args) or 0)
    except SystemDependencyError as err:  # one line: the package and the set-up command
        print(f"isac {args.command}: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:
        if type(err).__name__ != "ExecutableNotFound":  # graphviz without its dot program
            raise
        print(f"isac {args.command}: error: {missing_line('dot')}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
