"""Shards of work and their persistent store: :class:`Shard`, :class:`ShardStore`.

A shard is a top-level (picklable) function with keyword arguments and a unique key; its result
is a dict of numpy arrays and JSON values. The store persists each completed shard atomically
(:mod:`fgraph_models.isac.store`: temporary file, fsync, ``os.replace``), so an interrupted run
resumes with nothing lost and nothing done twice. The executors that run shards are in
:mod:`fgraph_models.isac.experiments.executors`.
"""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgraph_models.isac.store import json_default, set_aside, write_bytes_atomic

Result = dict[str, Any]

_KEY_PATTERN = re.compile(r"^[A-Za-z0-9_.=,+-]+$")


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
        meta = json.dumps(rest, default=json_default).encode()
        buffer = io.BytesIO()
        np.savez(buffer, __json__=np.frombuffer(meta, dtype=np.uint8), **arrays)
        write_bytes_atomic(self.path(key), buffer.getvalue())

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
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            raise CorruptShardError(f"shard result {path} is corrupt: {err}") from err
        return out

    def set_aside(self, key: str, reason: str) -> Path:
        """Moves a damaged result out of the way (:func:`fgraph_models.isac.store.set_aside`:
        ``KEY.npz.corrupt``, named on stderr); returns where it went."""
        return set_aside(self.path(key), f"shard {key!r}", reason, "recomputing it")


class CorruptShardError(ValueError):
    """A stored shard result that cannot be read back (truncated, not an npz, bad JSON)."""


class NullStore(ShardStore):
    """A store that remembers nothing (for work that need not survive a restart)."""

    def __init__(self) -> None:
        super().__init__(os.devnull)

    def has(self, key: str) -> bool:
        return False

    def keys(self) -> list[str]:
        return []

    def save(self, key: str, result: Result) -> None:
        return None


def check_unique_keys(shards: Sequence[Shard]) -> None:
    """Raises ``ValueError`` naming the first shard key that appears twice."""
    seen: set[str] = set()
    for shard in shards:
        if shard.key in seen:
            raise ValueError(f"shard key {shard.key!r} appears twice")
        seen.add(shard.key)
