"""State inference for the closed loop: the exact posterior over the joint of the state
factors given one observation per modality, returned as factor marginals.

``q(s) ∝ prod_f prior_f(s_f) prod_m A[m][o_m, s]``; for a model whose factors stay
independent a posteriori this is what pymdp's fixed-point iteration converges to, and in
general it is the exact posterior's marginals (pymdp's mean-field answer can differ).
"""

from __future__ import annotations

import string
from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp

import fgraph.core  # noqa: F401  (64-bit mode)

__all__ = ["infer_states"]

_STATE = string.ascii_uppercase


def infer_states(A: Sequence[Any], obs: Sequence[Any], prior: Sequence[Any]) -> list[Any]:
    """Posterior factor marginals ``(*agents, s_f)`` given observed indices ``obs[m]``
    ``(*agents,)`` and prior marginals ``prior[f]`` ``(*agents, s_f)``."""
    F = len(prior)
    subs = _STATE[:F]
    joint = jnp.einsum(",".join(f"...{c}" for c in subs) + f"->...{subs}",
                       *[jnp.asarray(p) for p in prior])
    for A_m, o_m in zip(A, obs, strict=True):
        lik = jnp.moveaxis(jnp.asarray(A_m), 0, -1)[..., jnp.asarray(o_m)]  # (s..., *agents)
        lik = jnp.moveaxis(lik, tuple(range(F)), tuple(range(lik.ndim - F, lik.ndim)))
        joint = joint * lik
    total = joint.sum(tuple(range(joint.ndim - F, joint.ndim)), keepdims=True)
    joint = joint / total
    out = []
    for f in range(F):
        axes = tuple(joint.ndim - F + g for g in range(F) if g != f)
        out.append(joint.sum(axes))
    return out
