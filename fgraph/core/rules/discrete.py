"""Rules of the discrete families: CategoricalPrior, Evidence on a discrete variable,
DiscreteTransition ``p(y = j | x = i) = T[i, j]``, all in log space.

- toward y: ``log μ_y(j) = logsumexp_i (log μ_x(i) + log T[i, j])``;
- toward x: ``log μ_x(i) = logsumexp_j (log T[i, j] + log μ_y(j))``;

each normalised by log-sum-exp (messages are normalised when computed).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from fgraph.core.messages import (
    Categorical,
    Discrete,
    OneHot,
    categorical_from_log,
    log_probs,
)
from fgraph.core.rules.table import rule

__all__ = ["evidence", "prior", "transition_to_x", "transition_to_y"]


@rule("CategoricalPrior", "k")
def prior(p: dict[str, Any]) -> Categorical:
    """The prior itself, normalised."""
    return categorical_from_log(p["log_p"])


@rule("Evidence", "x#discrete")
def evidence(p: dict[str, Any], *, size: int) -> OneHot:
    """The clamp: a one-hot on the observed support index (of ``size`` states)."""
    return OneHot(p["index"], size)


def _logsumexp(a: Any, axis: int) -> Any:
    top = jnp.max(a, axis=axis, keepdims=True)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    return jnp.squeeze(jnp.log(jnp.sum(jnp.exp(a - top), axis=axis, keepdims=True)) + top, axis)


@rule("DiscreteTransition", "y", Discrete)
def transition_to_y(p: dict[str, Any], x: Discrete) -> Categorical:
    """Sum the table's rows against the message on x; ``log_table (Sx, Sy, *batch)``."""
    return categorical_from_log(_logsumexp(log_probs(x)[:, None] + p["log_table"], axis=0))


@rule("DiscreteTransition", "x", Discrete)
def transition_to_x(p: dict[str, Any], y: Discrete) -> Categorical:
    """Sum the table's columns against the message on y."""
    return categorical_from_log(_logsumexp(p["log_table"] + log_probs(y)[None, :], axis=1))
