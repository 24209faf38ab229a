"""pymdp's array conventions read and checked: A, B, C, D, state beliefs and policies.

Every check runs before anything is computed and names the array, modality or factor at fault.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["SUM_TOL", "ModelArrays", "as_list", "check_beliefs", "check_model", "check_policies"]

#: how far from 1 a probability vector's sum may be
SUM_TOL = 1e-8


def as_list(x: Any, name: str) -> list[np.ndarray]:
    """A per-modality / per-factor list from a list, tuple, object array or one numeric array."""
    if isinstance(x, np.ndarray) and x.dtype == object:
        items = list(x)
    elif isinstance(x, list | tuple):
        items = list(x)
    else:
        items = [x]
    out = []
    for i, item in enumerate(items):
        try:
            arr = np.asarray(item, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}[{i}] cannot be read as a float array: {exc}") from None
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}[{i}] has non-finite entries")
        out.append(arr)
    return out


def _check_distribution(arr: np.ndarray, axis: int, name: str, what: str) -> None:
    if np.any(arr < 0):
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise ValueError(f"{name} has a negative probability {arr[idx]:.3g} at index {idx}")
    sums = arr.sum(axis)
    bad = np.abs(sums - 1.0) > SUM_TOL
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: {what} at {idx} sums to {sums[idx]:.12g}, not 1")


class ModelArrays:
    """A checked pymdp model: ``A``, ``B``, ``C`` (lists of float64 arrays), optional ``D``,
    and the sizes ``num_states``, ``num_obs``, ``num_controls``."""

    def __init__(self, A: list[np.ndarray], B: list[np.ndarray], C: list[np.ndarray],
                 D: list[np.ndarray] | None = None) -> None:
        self.A, self.B, self.C, self.D = A, B, C, D
        self.num_states = tuple(b.shape[0] for b in B)
        self.num_obs = tuple(a.shape[0] for a in A)
        self.num_controls = tuple(b.shape[2] for b in B)


def check_model(A: Any, B: Any, C: Any, D: Any | None = None) -> ModelArrays:
    """Read and check pymdp arrays; ``ValueError`` naming the array, its index and the fault."""
    A_, B_, C_ = as_list(A, "A"), as_list(B, "B"), as_list(C, "C")
    for f, b in enumerate(B_):
        if b.ndim == 2:
            B_[f] = b = b[:, :, None]
        if b.ndim != 3 or b.shape[0] != b.shape[1]:
            raise ValueError(f"B[{f}] must have shape (s_f, s_f, u_f), got {b.shape}")
        _check_distribution(b, 0, f"B[{f}]", "the column B[:, s, u] at (s, u)")
    num_states = tuple(b.shape[0] for b in B_)
    for m, a in enumerate(A_):
        if a.shape[1:] != num_states:
            raise ValueError(f"A[{m}] has shape {a.shape}: its state axes {a.shape[1:]} do not "
                             f"match the state factors' sizes {num_states} (from B)")
        _check_distribution(a, 0, f"A[{m}]", "the column A[:, s] at s")
    if len(C_) != len(A_):
        raise ValueError(f"C has {len(C_)} modalities, A has {len(A_)}")
    for m, (c, a) in enumerate(zip(C_, A_, strict=True)):
        if c.ndim not in (1, 2) or c.shape[-1] != a.shape[0]:
            raise ValueError(f"C[{m}] must have shape ({a.shape[0]},) or (T, {a.shape[0]}), "
                             f"got {c.shape}")
    D_ = None
    if D is not None:
        D_ = as_list(D, "D")
        check_beliefs(D_, num_states, "D")
    return ModelArrays(A_, B_, C_, D_)


def check_beliefs(qs: list[np.ndarray], num_states: Sequence[int], name: str) -> None:
    if len(qs) != len(num_states):
        raise ValueError(f"{name} has {len(qs)} factors, the model has {len(num_states)}")
    for f, (q, s) in enumerate(zip(qs, num_states, strict=True)):
        if q.ndim < 1 or q.shape[-1] != s:
            raise ValueError(f"{name}[{f}] must have shape (..., {s}), got {q.shape}")
        _check_distribution(q, -1, f"{name}[{f}]", "the distribution at batch element")


def check_policies(policies: Any, num_controls: Sequence[int]) -> np.ndarray:
    """Policies as ``(P, T, F)`` integers; ``ValueError`` naming the first action out of range."""
    arr = np.asarray(policies)
    if arr.ndim == 2 and len(num_controls) == 1:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != len(num_controls):
        raise ValueError(f"policies must have shape (P, T, F={len(num_controls)}), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(arr == np.round(arr)):
            raise ValueError("policies must hold integer action indices")
        arr = arr.astype(np.int64)
    for f, U in enumerate(num_controls):
        bad = (arr[:, :, f] < 0) | (arr[:, :, f] >= U)
        if np.any(bad):
            p, t = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"policies[{p}, {t}, {f}] = {int(arr[p, t, f])} is out of range "
                             f"for control factor {f} with {U} actions")
    return arr.astype(np.int32)
