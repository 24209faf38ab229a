"""pymdp interop: its array conventions in, fgraph.aif's EFE and policy posterior out.

Conventions (pymdp's): ``A[m]`` ``(o_m, s_1, ..., s_F)`` per modality, every modality depending
on every factor; ``B[f]`` ``(s_f, s_f, u_f)`` per factor; ``C[m]`` log-preferences ``(o_m,)``
or ``(T, o_m)``; ``qs[f]`` state marginals ``(s_f,)``, or ``(*agents, s_f)`` for a batch of
agents; ``policies`` integers ``(P, T, F)`` (a ``(P, T)`` array is read as one factor).
Lists, tuples and numpy object arrays are accepted for the per-modality / per-factor lists.

Defaults are pymdp 1.x's definition: information gain summed per modality and raw
preferences (``info_gain="joint", preferences="softmax"`` is pymdp's numpy API,
``pymdp.legacy``). The EFE returned is G (lower is better), minus pymdp's ``neg_efe``.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.aif.categorical import (
    PYMDP_LEGACY_EPS,
    PYMDP_MINVAL,
    EFETerms,
    check_options,
    policy_efe,
)
from fgraph.aif.policy import policy_posterior

__all__ = ["ModelArrays", "as_list", "check_model", "check_policies", "evaluate_policies",
           "from_arrays", "policy_evaluator"]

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
        _check_beliefs(D_, num_states, "D")
    return ModelArrays(A_, B_, C_, D_)


def _check_beliefs(qs: list[np.ndarray], num_states: Sequence[int], name: str) -> None:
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


@partial(jax.jit, static_argnames=("info_gain", "preferences", "numerics"))
def _evaluate(A: list[Any], B: list[Any], C: list[Any], qs: list[Any], policies: Any, gamma: Any,
              E: Any, *, info_gain: str, preferences: str, numerics: str
              ) -> tuple[EFETerms, Any]:
    terms = policy_efe(A, B, C, qs, policies, info_gain=info_gain, preferences=preferences,
                       numerics=numerics)
    if numerics == "exact":
        q_pi = policy_posterior(terms.efe, gamma, E)
    elif info_gain == "per_modality":
        q_pi = policy_posterior(terms.efe, gamma, E, log_floor=PYMDP_MINVAL)
    else:
        q_pi = jax.nn.softmax(-gamma * terms.efe + jnp.log(E + PYMDP_LEGACY_EPS), axis=-1)
    return terms, q_pi


def evaluate_policies(A: Any, B: Any, C: Any, qs: Any, policies: Any, gamma: float = 16.0,
                      numerics: str = "exact", *, E: Any | None = None,
                      info_gain: str = "per_modality", preferences: str = "raw",
                      terms: bool = False) -> tuple[Any, Any]:
    """Each policy's EFE G ``(*agents, P)`` and the policy posterior ``softmax(-gamma G + log E)``.

    ``numerics="exact"`` computes the defining sums exactly; ``"pymdp"`` reproduces the
    constants pymdp adds inside its logarithms (see :mod:`fgraph.aif.categorical`).
    ``terms=True`` returns the :class:`~fgraph.aif.categorical.EFETerms` in place of G.
    Every input is checked (by name) before anything runs."""
    check_options(info_gain, preferences, numerics)
    model = check_model(A, B, C)
    qs_ = as_list(qs, "qs")
    _check_beliefs(qs_, model.num_states, "qs")
    pol = check_policies(policies, model.num_controls)
    P = pol.shape[0]
    if E is None:
        E_ = np.full(P, 1.0 / P)
    else:
        E_ = np.asarray(E, dtype=np.float64)
        if E_.shape != (P,) or np.any(E_ < 0) or not np.all(np.isfinite(E_)):
            raise ValueError(f"E must be {P} non-negative habits (one per policy), got shape "
                             f"{E_.shape}")
    T = pol.shape[1]
    for m, c in enumerate(model.C):
        if c.ndim == 2 and c.shape[0] < T:
            raise ValueError(f"C[{m}] has {c.shape[0]} time rows, the policies {T} steps")
    result, q_pi = _evaluate(model.A, model.B, model.C, qs_, pol, float(gamma), E_,
                             info_gain=info_gain, preferences=preferences, numerics=numerics)
    return (result if terms else result.efe), q_pi


def policy_evaluator(A: Any, B: Any, C: Any, policies: Any, gamma: float = 16.0,
                     numerics: str = "exact", *, E: Any | None = None,
                     info_gain: str = "per_modality", preferences: str = "raw") -> Any:
    """The model and policies checked once; returns ``evaluate(qs) -> (EFETerms, q_pi)``,
    jitted, for repeated calls on beliefs ``qs[f]`` ``(*agents, s_f)`` (not re-checked)."""
    check_options(info_gain, preferences, numerics)
    model = check_model(A, B, C)
    pol = check_policies(policies, model.num_controls)
    P = pol.shape[0]
    E_ = np.full(P, 1.0 / P) if E is None else np.asarray(E, dtype=np.float64)
    A_ = [jnp.asarray(a) for a in model.A]
    B_ = [jnp.asarray(b) for b in model.B]
    C_ = [jnp.asarray(c) for c in model.C]
    pol_, E_j = jnp.asarray(pol), jnp.asarray(E_)

    def evaluate(qs: Sequence[Any]) -> tuple[EFETerms, Any]:
        return _evaluate(A_, B_, C_, [jnp.asarray(q) for q in qs], pol_, float(gamma), E_j,
                         info_gain=info_gain, preferences=preferences, numerics=numerics)
    return evaluate


def from_arrays(A: Any, B: Any, C: Any, D: Any, horizon: int = 1, gamma: float = 16.0) -> Any:
    """The pymdp model declared as an fgraph planning graph over ``horizon`` steps: a
    :class:`~fgraph.aif.graph.GraphPlanner` (``.graph`` and ``.schedule`` render with
    :func:`fgraph.render.to_dot`; ``.plan(qs, policies)`` decides by EFE)."""
    from fgraph.aif.graph import GraphPlanner
    return GraphPlanner(A, B, C, D, horizon, gamma=gamma)
