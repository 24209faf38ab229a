"""Shards of work and their persistent store: atomic writes, :class:`Shard`, :class:`ShardStore`.

A shard is a top-level (picklable) function with keyword arguments and a unique key; its result
is a dict of numpy arrays and JSON values. The store persists each completed shard atomically
(temporary file + ``os.replace``), so an interrupted run resumes with nothing lost and nothing
done twice. The executors that run shards are in :mod:`fgraph_models.isac.experiments.executors`.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

Result = dict[str, Any]

_KEY_PATTERN = re.compile(r"^[A-Za-z0-9_.=,+-]+$")


# --------------------------------------------------------------------------- atomic writes


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Writes ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    A reader sees either the old file or the complete new one, never a partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"value of type {type(obj).__name__} is not JSON serialisable")


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Writes ``obj`` as indented JSON, atomically (numpy values become Python numbers)."""
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


# --------------------------------------------------------------------------- shards and store


@dataclass(frozen=True)
class Shard:
    """One unit of work: ``fn(**kwargs)`` returning a :data:`Result`.

    ``key`` names the shard uniquely within its run (letters, digits and ``_.=,+-``); it is the
    file name under which the result is persisted.
    """

    key: str
    fn: Callable[..., Result]
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _KEY_PATTERN.match(self.key):
            raise ValueError(f"shard key {self.key!r} may only hold letters, digits and _.=,+-")


class ShardStore:
    """Completed shard results in one folder, one ``KEY.npz`` per shard, written atomically.

    Arrays are stored as npz members; every other value as one JSON member. Loading never
    unpickles (``allow_pickle=False``).
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / f"{key}.npz"

    def has(self, key: str) -> bool:
        return self.path(key).is_file()

    def keys(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name[: -len(".npz")] for p in self.root.glob("*.npz"))

    def save(self, key: str, result: Result) -> None:
        if not isinstance(result, Mapping):
            raise ValueError(f"shard {key!r} returned {type(result).__name__}, expected a dict")
        arrays = {f"a/{k}": v for k, v in result.items() if isinstance(v, np.ndarray)}
        rest = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
        meta = json.dumps(rest, default=_json_default).encode()
        buffer = io.BytesIO()
        np.savez(buffer, __json__=np.frombuffer(meta, dtype=np.uint8), **arrays)
        atomic_write_bytes(self.path(key), buffer.getvalue())

    def load(self, key: str) -> Result:
        path = self.path(key)
        if not path.is_file():
            raise ValueError(f"shard {key!r} has no stored result at {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                out: Result = json.loads(data["__json__"].tobytes().decode())
                for name in data.files:
                    if name.startswith("a/"):
                        out[name[2:]] = data[name]
        except (OSError, ValueError, KeyError) as err:
            raise ValueError(f"shard result {path} is corrupt: {err}") from err
        return out


class _NullStore(ShardStore):
    """A store that remembers nothing (for work that need not survive a restart)."""

    def __init__(self) -> None:
        super().__init__(os.devnull)

    def has(self, key: str) -> bool:
        return False

    def keys(self) -> list[str]:
        return []

    def save(self, key: str, result: Result) -> None:
        return None


def _check_unique(shards: Sequence[Shard]) -> None:
    seen: set[str] = set()
    for shard in shards:
        if shard.key in seen:
            raise ValueError(f"shard key {shard.key!r} appears twice")
        seen.add(shard.key)
