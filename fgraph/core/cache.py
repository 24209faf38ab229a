"""JAX's persistent compilation cache for fgraph.core's programs.

Compiled programs are cached in memory per program and batch shape (a second run with the
same structure and shapes only executes). Across processes, :func:`enable_persistent_cache`
turns on JAX's on-disk cache, so a new process that compiles the same program with the same
shapes loads it instead of compiling it again. The folder is ``$FGRAPH_JAX_CACHE`` if set,
else ``~/.cache/fgraph/jax``; every program is cached, however fast it compiled
(``jax_persistent_cache_min_compile_time_secs = 0``). The setting is process-wide, like
every JAX configuration option.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["default_cache_dir", "enable_persistent_cache"]


def default_cache_dir() -> Path:
    """``$FGRAPH_JAX_CACHE``, else ``~/.cache/fgraph/jax``."""
    env = os.environ.get("FGRAPH_JAX_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fgraph" / "jax"


def enable_persistent_cache(path: str | os.PathLike[str] | None = None) -> Path:
    """Cache compiled programs on disk in ``path`` (default :func:`default_cache_dir`);
    returns the folder."""
    folder = Path(path) if path is not None else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
