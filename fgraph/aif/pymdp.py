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

from fgraph.aif.arrays import ModelArrays, as_list, check_beliefs, check_model, check_policies
from fgraph.aif.categorical import (
    PYMDP_LEGACY_EPS,
    PYMDP_MINVAL,
    EFETerms,
    check_options,
    policy_efe,
)
from fgraph.aif.policy import policy_posterior
from fgraph.core.xla import jit

__all__ = ["ModelArrays", "as_list", "check_model", "check_policies", "evaluate_policies",
           "from_arrays", "policy_evaluator"]


@partial(jit, static_argnames=("info_gain", "preferences", "numerics"))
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
    check_beliefs(qs_, model.num_states, "qs")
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
