"""JAX's persistent compilation cache for fgraph.core's programs.

Compiled programs are cached in memory per program and batch shape (a second run with the
same structure and shapes only executes). Across processes, :func:`enable_persistent_cache`
turns on JAX's on-disk cache, so a new process that compiles the same program with the same
shapes (and the same JAX version and machine) loads it instead of compiling it again. Every
program is cached, however fast it compiled (``jax_persistent_cache_min_compile_time_secs``
and the minimum entry size are 0). The setting is process-wide, like every JAX configuration
option: it caches the other ``jax.jit`` programs of the process too.

The folder (:func:`default_cache_dir`):

- ``$FGRAPH_JAX_CACHE`` if set to a path;
- else ``$XDG_CACHE_HOME/fgraph/jax`` if ``XDG_CACHE_HOME`` is set;
- else ``~/.cache/fgraph/jax``.

``FGRAPH_JAX_CACHE=off`` (or ``0``, ``false``, ``no``, ``none``) disables the cache where it
would be on by default (the ``isac`` console script turns it on). Deleting the folder clears
it; entries are only ever added (JAX keys them by the program, its shapes, the JAX and XLA
versions and the machine), so a stale entry is never loaded, merely unused.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

__all__ = ["cache_disabled", "default_cache_dir", "enable_persistent_cache"]

ENV = "FGRAPH_JAX_CACHE"
_OFF = {"off", "0", "false", "no", "none"}


def cache_disabled() -> bool:
    """True if ``$FGRAPH_JAX_CACHE`` turns the on-disk cache off."""
    return os.environ.get(ENV, "").strip().lower() in _OFF


def default_cache_dir() -> Path:
    """``$FGRAPH_JAX_CACHE``, else ``$XDG_CACHE_HOME/fgraph/jax``, else ``~/.cache/fgraph/jax``
    (the value of ``$FGRAPH_JAX_CACHE`` is returned as a path even when it disables the cache;
    see :func:`cache_disabled`)."""
    env = os.environ.get(ENV, "").strip()
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "fgraph" / "jax"


def enable_persistent_cache(path: str | os.PathLike[str] | None = None) -> Path | None:
    """Cache compiled programs on disk; returns the folder, or None where it stays off.

    With ``path``, the cache is in that folder (created if missing; an ``OSError`` if it
    cannot be). Without it, the folder is :func:`default_cache_dir` unless
    ``$FGRAPH_JAX_CACHE`` disables the cache (None); a default folder that cannot be created
    (a read-only home) gives a warning and None, so an application keeps running without it.
    """
    if path is None:
        if cache_disabled():
            return None
        folder = default_cache_dir()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            warnings.warn(f"fgraph: compilation cache off: cannot create {folder} ({err}); "
                          f"set {ENV} to a writable folder or to 'off'", stacklevel=2)
            return None
    else:
        folder = Path(path).expanduser()
        folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
