"""Content hashes of configurations and files, the keys of the pipeline's artifacts.

A stage's artifacts live under a directory named by :func:`config_hash` of everything that
produced them: the stage's own configuration sections, its code version and the keys of the
stages it consumes. Equal configurations give equal keys on every machine and Python version,
because the hash is taken over a canonical JSON text (sorted keys, shortest round-trip floats,
tuples as lists, dataclasses as dicts, numpy scalars and arrays as Python numbers and lists).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

HASH_LENGTH = 16


def canonical(obj: Any, _path: str = "config") -> Any:
    """The JSON-ready canonical form of ``obj``.

    Mappings become dicts with string keys, sequences become lists, dataclasses become dicts of
    their fields, numpy values become Python numbers, paths become strings. Non-finite floats
    are kept as the strings ``"nan"``, ``"inf"``, ``"-inf"`` so that the text is strict JSON.

    Raises:
        ValueError: an object with no canonical form, naming where it sits in ``obj``.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise ValueError(f"{_path}: key {key!r} is not a string")
            out[key] = canonical(value, f"{_path}.{key}")
        return out
    if isinstance(obj, np.ndarray):
        return canonical(obj.tolist(), _path)
    if isinstance(obj, (list, tuple)):
        return [canonical(v, f"{_path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise ValueError(f"{_path}: cannot hash a value of type {type(obj).__name__}")


def canonical_json(obj: Any) -> str:
    """Canonical JSON text of ``obj`` (sorted keys, no whitespace)."""
    return json.dumps(canonical(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_hash(obj: Any, length: int = HASH_LENGTH) -> str:
    """Hex SHA-256 of the canonical JSON of ``obj``, truncated to ``length`` characters."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]


def file_sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes.

    Raises:
        ValueError: the file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"file {path} does not exist")
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()
