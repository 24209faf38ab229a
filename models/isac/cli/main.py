"""The ``isac`` console script.

Each group of subcommands lives in its own module, which exposes ``register(subparsers)``:

- ``fgraph_models.isac.cli.sim``: ``table``, ``horizon``, ``trajectory``, ``render`` (closed loop);
- ``fgraph_models.isac.cli.data``: ``dataset`` (Sionna RT channels);
- ``fgraph_models.isac.cli.learn``: ``train``, ``evaluate`` (localization network and CKM);
- ``fgraph_models.isac.cli.pipeline``: ``reproduce`` (end-to-end pipeline, Dask);
- ``fgraph_models.isac.cli.sweep``: ``sweep`` (closed loop over a grid of configuration fields);
- ``fgraph_models.isac.cli.variance``: ``variance`` (trained models × closed-loop seeds).

Each registered subcommand sets ``func`` (``args -> int``) with ``set_defaults``.

As an application, the script keeps freed memory in its process for reuse
(:func:`fgraph.allocator.keep_freed_memory`: batched plans and closed-loop steps then stop
page-faulting on fresh pages); ``isac --default-allocator COMMAND …`` leaves the C library's
settings. Results do not depend on it.

The script keeps compiled programs on disk (JAX's persistent compilation cache,
:func:`fgraph.core.cache.enable_persistent_cache`: ``$FGRAPH_JAX_CACHE``, else
``$XDG_CACHE_HOME/fgraph/jax``, else ``~/.cache/fgraph/jax``; ``FGRAPH_JAX_CACHE=off`` turns it
off), so a second run loads them instead of compiling them again.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fgraph import allocator
from fgraph.core.cache import enable_persistent_cache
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
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave the C library's malloc settings (by default freed memory "
                             "is kept for reuse: fgraph.allocator.keep_freed_memory)")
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
    if not args.default_allocator:
        allocator.keep_freed_memory()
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
