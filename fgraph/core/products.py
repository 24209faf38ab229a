"""Products of the messages on one variable, beliefs, and the iterate step's message algebra.

A variable→factor message and a belief are products of the messages arriving at a variable.
Canonical messages add; one moment message among them is fused in Kalman form,
``P' = (I + P Λ)⁻¹ P`` and ``m' = (I + P Λ)⁻¹ (m + P η)`` (no ``P⁻¹`` is formed, so a point
mass or a singular covariance stays exact; ``I + P Λ`` has eigenvalues ≥ 1). Categoricals
add in log space and are renormalised by log-sum-exp. A clamp (point mass, one-hot) wins.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp

from fgraph.core import linalg as la
from fgraph.core.messages import (
    Canonical,
    Categorical,
    Discrete,
    Moment,
    OneHot,
    PointMass,
    as_canonical,
    categorical_from_log,
    log_probs,
    to_moment,
)
from fgraph.core.messages_vmp import PrecisionMessage, multiply_precision

__all__ = ["belief", "change", "change_by_element", "damp", "fuse", "multiply"]


def multiply(msgs: Sequence[Any]) -> Any:
    """The product of the messages on one variable (all Gaussian or all discrete)."""
    if len(msgs) == 1:
        return msgs[0]
    for m in msgs:
        if isinstance(m, (PointMass, OneHot)):
            return m
    if isinstance(msgs[0], Discrete):
        return categorical_from_log(sum(log_probs(m) for m in msgs))
    if isinstance(msgs[0], PrecisionMessage):
        return multiply_precision(list(msgs))
    moment = None
    eta = prec = None
    for m in msgs:
        if isinstance(m, Moment) and moment is None:
            moment = m
            continue
        c = as_canonical(m)
        eta, prec = (c.eta, c.prec) if eta is None else (eta + c.eta, prec + c.prec)
    if moment is None:
        return Canonical(eta, prec)
    return fuse(moment, eta, prec)


def fuse(g: Moment, eta: Any, prec: Any) -> Moment:
    """``N(m, P) · exp(−½ xᵀΛx + ηᵀx)`` in moment form, without inverting P: with
    ``M = I + P Λ``, covariance ``M⁻¹ P`` and mean ``M⁻¹ (m + P η)`` (a covariance shared by
    the batch stays shared when only the means are batched)."""
    M = la.eye(g.dim) + la.matmul(g.cov, prec)
    cov, mean = la.solve_pair(M, g.cov, g.mean + la.matvec(g.cov, eta))
    return Moment(mean, la.sym(cov))


def belief(msgs: Sequence[Any]) -> Any:
    """The normalised belief from the messages into a variable: a categorical, a point mass
    or one-hot (a clamp), or a Gaussian in moment form (NaN where improper; the caller keeps
    the canonical product too, see :class:`fgraph.core.Result`)."""
    out = multiply(msgs)
    if isinstance(out, Categorical):
        return categorical_from_log(out.log_p) if len(msgs) == 1 else out
    if isinstance(out, Canonical):
        return out
    if isinstance(out, Moment):
        return Moment(out.mean, la.sym(out.cov))
    return out


def _natural(m: Any) -> tuple[Any, ...]:
    """The parameters in which messages are compared and damped: log-probabilities of a
    normalised categorical, natural parameters of a Gaussian."""
    if isinstance(m, Discrete):
        return (log_probs(m),)
    if isinstance(m, PrecisionMessage):
        return m.natural()
    c = as_canonical(m)
    return (c.eta, c.prec)


def change(old: Any, new: Any) -> Any:
    """The largest change between two messages' normalised parameters (a scalar): absolute
    differences of probabilities for categoricals, of natural parameters for Gaussians."""
    if isinstance(new, Discrete):
        return jnp.max(jnp.abs(jnp.exp(log_probs(new)) - jnp.exp(log_probs(old))))
    return jnp.max(jnp.stack([jnp.max(jnp.abs(a - b))
                              for a, b in zip(_natural(new), _natural(old))]))



def change_by_element(old: Any, new: Any, size: int) -> Any:
    """:func:`change` per batch element: ``(size,)``, for messages in the compiled layout
    (batch as the last axis of every array, or a trailing axis of 1 when unbatched)."""
    pairs = ([(jnp.exp(log_probs(new)), jnp.exp(log_probs(old)))] if isinstance(new, Discrete)
             else list(zip(_natural(new), _natural(old))))
    out = jnp.zeros((size,))
    for a, b in pairs:
        d = jnp.abs(a - b)
        d = d.reshape(-1, d.shape[-1]).max(axis=0) if d.ndim else d[None]
        out = jnp.maximum(out, jnp.broadcast_to(d, (size,)))
    return out

def damp(old: Any, new: Any, alpha: float) -> Any:
    """``(1 − α) new + α old`` of two normalised messages: a convex combination of the
    probabilities for categoricals (in log space, ``logaddexp``), of the canonical
    parameters for Gaussians."""
    if isinstance(new, Discrete):
        return categorical_from_log(jnp.logaddexp(jnp.log1p(-alpha) + log_probs(new),
                                                  jnp.log(alpha) + log_probs(old)))
    if isinstance(new, PrecisionMessage):
        return type(new).from_natural(tuple((1.0 - alpha) * x + alpha * y for x, y in
                                            zip(new.natural(), old.natural())))
    a, b = as_canonical(new), as_canonical(old)
    out = Canonical((1.0 - alpha) * a.eta + alpha * b.eta, (1.0 - alpha) * a.prec + alpha * b.prec)
    return to_moment(out) if isinstance(new, Moment) else out
