"""Safe, atomic checkpoints for the learned models: a torch state file plus a JSON config.

* Writing is atomic: each file goes to a temporary sibling, is flushed and fsynced, then
  ``os.replace``-d into place, so an interrupted write never leaves a half-written checkpoint.
* Loading never executes code from the file: tensors are read with
  ``torch.load(..., weights_only=True)`` (a restricted unpickler that refuses arbitrary objects),
  configs are JSON, and the exported CKM weights are safetensors.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

import torch


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_json(path: Path, obj: dict[str, Any], sort_keys: bool = True) -> None:
    """Atomically write ``obj`` as indented JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=sort_keys) + "\n").encode())


def load_json(path: Path) -> dict[str, Any]:
    """Read a JSON config; ``ValueError`` naming the file if it is missing or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {path} does not exist")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"config file {path} is not valid JSON: {err}") from err


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Atomically ``torch.save`` a dict of tensors and plain Python values."""
    import io

    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_state(path: Path) -> dict[str, Any]:
    """``torch.load(path, weights_only=True)``; refuses files holding code or other objects.

    Raises:
        ValueError: the file is missing, corrupt, or not a plain weights file (for example a
            tampered pickle that would execute code when unpickled).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, TypeError) as err:
        raise ValueError(
            f"checkpoint {path} was refused: it is corrupt or not a plain weights file "
            f"(loading never executes code from a checkpoint): {err}"
        ) from err
    if not isinstance(state, dict):
        raise ValueError(f"checkpoint {path} does not hold a state dict")
    return state
