"""The one atomic store: every file the ISAC code writes goes through it (temp file, fsync, rename).

A reader (or a rerun after a crash) sees either the old file or the complete new one, never a
partial file: the data go to a temporary sibling in the same folder, are flushed and fsynced, get
the permissions a plain ``open`` would give (``0o666`` less the user's umask, not ``mkstemp``'s
``0o600``), and are moved into place with ``os.replace``. Shards, stage outputs and manifests,
checkpoints, dataset chunks and reports all use it.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "check_writable_dir",
    "file_mode",
    "json_default",
    "set_aside",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]


def file_mode() -> int:
    """The mode a newly created file gets from ``open``: ``0o666`` less the current umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path next to ``path`` for a writer that wants a file name (``savefig``,
    ``h5py.File``, ``np.save``); when the block ends without an exception the file is fsynced,
    given :func:`file_mode` and moved onto ``path``; otherwise it is removed.

    The temporary file is ``.NAME.RANDOM.tmp`` (hidden, and never matching a glob for the final
    names); a writer that picks its format from the suffix must be told the format.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
    return path


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def check_writable_dir(path: str | os.PathLike[str], what: str = "--out") -> Path:
    """Creates folder ``path`` if needed and checks that a file can be written in it, before
    any work is done; returns it.

    Raises:
        ValueError: ``path`` (or a parent) is a file, or the folder cannot be created or
            written, naming ``what`` and the path.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-check.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ValueError(f"{what} {path} cannot be written: {err.strerror or err}") from None
    return path


def set_aside(path: str | os.PathLike[str], what: str, reason: str, action: str) -> Path:
    """Moves a damaged file out of the way, to ``NAME.corrupt`` (``.corrupt-2``, … if taken; kept
    for inspection), and says so in one line on stderr naming ``what``, ``reason`` and
    ``action`` (what happens instead); returns the new path."""
    path = Path(path)
    target = path.with_name(path.name + ".corrupt")
    n = 1
    while target.exists():
        n += 1
        target = path.with_name(f"{path.name}.corrupt-{n}")
    os.replace(path, target)
    print(f"{what}: {reason}; moved aside to {target.name}, {action}", file=sys.stderr)
    return target


def json_default(obj: Any) -> Any:
    """``json.dumps``'s ``default``: numpy scalars and arrays as Python numbers and lists, paths
    as strings; anything else a ``TypeError``."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"value of type {type(obj).__name__} is not JSON serialisable")


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, sort_keys: bool = False,
                      indent: int | None = 2) -> Path:
    """Writes ``obj`` as JSON (indented, a final newline) atomically; returns ``path``."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=json_default)
    return write_text_atomic(path, text + "\n")
