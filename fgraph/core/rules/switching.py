"""Rules of the switching Gaussian observation ``p(y | x, k) = N(y; C x, Σ(k))`` (moment-matched
mixtures; see :mod:`fgraph.factors.switching_observation` for the model).

With ``w`` the normalised message on k (a one-hot under a decided k) and ``Σ̄ = Σₖ wₖ Σₖ``:

- toward x: every component has the mean of the message on y, so the moment-matched mixture
  in z = Cx is ``N(m_y, P_y + Σ̄)``; lifted to x, precision ``Cᵀ Λ̄⁻¹ C`` (+ σ⁻² on the
  nullspace of C when declared) and information ``Cᵀ Λ̄⁻¹ m_y``;
- toward k: ``log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ)`` for every k, normalised;
- toward y: ``N(C m_x, C P_x Cᵀ + Σ̄)``.

``p["table"]`` is ``(K, dy, dy, B)``, ``p["C"]`` is ``(dy, dx, B)``.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp

from fgraph.core import linalg as la
from fgraph.core.messages import (
    Canonical,
    Categorical,
    Discrete,
    Gaussian,
    Moment,
    OneHot,
    as_moment,
    categorical_from_log,
    log_probs,
)
from fgraph.core.rules.table import rule

__all__ = ["to_k", "to_x", "to_y"]


def _weights(k: Discrete, K: int) -> Any:
    """Probabilities ``(K, B)`` of the message on k."""
    if isinstance(k, OneHot):
        return (jnp.arange(K)[:, None] == k.index[None]).astype(jnp.float64)
    return jnp.exp(log_probs(k))


def _mixed(p: dict[str, Any], k: Discrete) -> Any:
    """``Σₖ wₖ Σₖ`` ``(dy, dy, B)``."""
    table = p["table"]
    w = _weights(k, table.shape[0])
    return jnp.sum(w[:, None, None] * table, axis=0)


@rule("SwitchingGaussianObservation", "x", Gaussian, Discrete)
def to_x(p: dict[str, Any], y: Gaussian, k: Discrete) -> Canonical:
    """The collapsed backward message to x, lifted by Cᵀ … C."""
    gy = as_moment(y)
    C = p["C"]
    lam_inv = la.spd_inverse(gy.cov + _mixed(p, k))
    lam_inv_C = la.matmul(lam_inv, C)
    prec = la.sym(la.matmul(la.transpose(C), lam_inv_C))
    if "null_prec" in p:
        prec = prec + p["null_prec"]
    return Canonical(la.matvec(la.transpose(lam_inv_C), gy.mean), prec)


@rule("SwitchingGaussianObservation", "k", Gaussian, Gaussian)
def to_k(p: dict[str, Any], y: Gaussian, x: Gaussian) -> Categorical:
    """Per-k evidence ``log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ)``, normalised over k."""
    gx, gy = as_moment(x), as_moment(y)
    C = p["C"]
    diff = la.matvec(C, gx.mean) - gy.mean
    S = gy.cov + la.sandwich(C, gx.cov)
    dy = diff.shape[0]

    def log_normal(table_k: Any) -> Any:
        L = la.cholesky(S + table_k)
        z = la.forward_solve(L, diff)
        return -0.5 * (jnp.sum(z * z, axis=0) + la.logdet_cholesky(L) + dy * math.log(2 * math.pi))

    return categorical_from_log(jax.vmap(log_normal)(p["table"]))


@rule("SwitchingGaussianObservation", "y", Gaussian, Discrete)
def to_y(p: dict[str, Any], x: Gaussian, k: Discrete) -> Moment:
    """The collapsed message to y."""
    gx = as_moment(x)
    C = p["C"]
    return Moment(la.matvec(C, gx.mean), la.sandwich(C, gx.cov) + la.sym(_mixed(p, k)))
