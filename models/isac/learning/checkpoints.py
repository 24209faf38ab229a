"""Safe, atomic checkpoints for the learned models: a torch state file plus a JSON config.

* Writing is atomic (:mod:`fgraph_models.isac.store`: temporary sibling, fsync, ``os.replace``),
  so an interrupted write never leaves a half-written checkpoint.
* Loading never executes code from the file: tensors are read with
  ``torch.load(..., weights_only=True)`` (a restricted unpickler that refuses arbitrary objects),
  configs are JSON, and the exported CKM weights are safetensors.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import torch

from fgraph_models.isac.store import write_bytes_atomic, write_json_atomic


def save_json(path: Path, obj: dict[str, Any], sort_keys: bool = True) -> None:
    """Atomically write ``obj`` as indented JSON."""
    write_json_atomic(path, obj, sort_keys=sort_keys)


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
    write_bytes_atomic(path, buffer.getvalue())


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
