"""Rules of :class:`fgraph.factors.DiscreteFactor` (any number of discrete variables, an
arbitrary table), and the max-product rules of every discrete family.

Toward variable i of a factor ``f(x_1, …, x_n)``, with incoming log-messages ``ℓ_j``:

- sum-product: ``log μ_i(s) = logsumexp_{x: x_i = s} (log f(x) + Σ_{j≠i} ℓ_j(x_j))``;
- max-product: the same with ``max`` in place of ``logsumexp``;

each normalised by log-sum-exp. The max-product rules of the other discrete families
(``CategoricalPrior``, ``Evidence``, ``DiscreteTransition``) are registered here under the
edge key ``<role>#max``, which a program compiled from a max-product schedule
(:meth:`fgraph.Schedule.max_product`) looks up.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from fgraph.core.families import Adapter, register
from fgraph.core.messages import Categorical, Discrete, categorical_from_log, log_probs
from fgraph.core.rules.discrete import evidence, prior
from fgraph.core.rules.table import rule

__all__ = ["MAX_ARITY", "MAX_SUFFIX", "reduce_log", "to_variable", "to_variable_max",
           "transition_to_x_max", "transition_to_y_max"]

#: the edge-key suffix of max-product rules
MAX_SUFFIX = "#max"
#: the most variables a DiscreteFactor may touch (rules are registered for each arity)
MAX_ARITY = 8


def reduce_log(a: Any, axes: tuple[int, ...], maximum: bool) -> Any:
    """``logsumexp`` (or ``max``) of ``a`` over ``axes`` (an all −inf slice stays −inf)."""
    if not axes:
        return a
    if maximum:
        return jnp.max(a, axis=axes)
    top = jnp.max(a, axis=axes, keepdims=True)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    return jnp.log(jnp.sum(jnp.exp(a - top), axis=axes)) + jnp.squeeze(top, axes)


def _toward(p: dict[str, Any], msgs: tuple[Discrete, ...], i: int, shape: tuple[int, ...],
            maximum: bool) -> Categorical:
    n = len(shape)
    t = p["log_table"]
    t = t.reshape((*shape, t.shape[-1]))
    others = [j for j in range(n) if j != i]
    for j, m in zip(others, msgs):
        lp = log_probs(m)
        t = t + lp.reshape(tuple(shape[j] if k == j else 1 for k in range(n)) + lp.shape[-1:])
    return categorical_from_log(reduce_log(t, tuple(others), maximum))


def to_variable(p: dict[str, Any], *msgs: Discrete, i: int, shape: tuple[int, ...]) -> Categorical:
    """Sum-product toward variable ``i``; ``log_table (prod shape, *batch)``."""
    return _toward(p, msgs, i, shape, maximum=False)


def to_variable_max(p: dict[str, Any], *msgs: Discrete, i: int,
                    shape: tuple[int, ...]) -> Categorical:
    """Max-product toward variable ``i``."""
    return _toward(p, msgs, i, shape, maximum=True)


for _n in range(MAX_ARITY):
    rule("DiscreteFactor", "v", *(Discrete,) * _n)(to_variable)
    rule("DiscreteFactor", "v" + MAX_SUFFIX, *(Discrete,) * _n)(to_variable_max)

rule("CategoricalPrior", "k" + MAX_SUFFIX)(prior)
rule("Evidence", "x#discrete" + MAX_SUFFIX)(evidence)


@rule("DiscreteTransition", "y" + MAX_SUFFIX, Discrete)
def transition_to_y_max(p: dict[str, Any], x: Discrete) -> Categorical:
    """``log μ_y(j) = max_i (log μ_x(i) + log T[i, j])``."""
    return categorical_from_log(jnp.max(log_probs(x)[:, None] + p["log_table"], axis=0))


@rule("DiscreteTransition", "x" + MAX_SUFFIX, Discrete)
def transition_to_x_max(p: dict[str, Any], y: Discrete) -> Categorical:
    """``log μ_x(i) = max_j (log T[i, j] + log μ_y(j))``."""
    return categorical_from_log(jnp.max(p["log_table"] + log_probs(y)[None, :], axis=1))


def _arrays(f: Any, p: Any) -> dict[str, Any]:
    T = np.asarray(p["log_table"], dtype=np.float64)
    n = len(f.shape)
    return {"log_table": T.reshape((*T.shape[:T.ndim - n], -1))}


register("DiscreteFactor", Adapter(
    _arrays, {"log_table": 1}, role=lambda f, r: "v",
    static=lambda f, r: {"i": int(r[1:]), "shape": f.shape}))


