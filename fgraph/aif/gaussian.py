"""Expected free energy of linear-Gaussian observations, in closed form.

Predicted state ``q(s) = N(m, P)``, observation ``p(y | s) = N(H s, R)``, preference over
observations ``p~(y) = N(mu, S_c)``. Then ``q(y) = N(H m, S)`` with ``S = H P H^T + R`` and

- ambiguity  ``E_q(s) H[p(y | s)] = 1/2 log det(2 pi e R)``
- info gain  ``H[q(y)] - ambiguity = 1/2 (log det S - log det R)``
- utility    ``E_q(y) log p~(y) = -1/2 (d log 2 pi + log det S_c + tr(S_c^-1 S)
  + (H m - mu)^T S_c^-1 (H m - mu))`` (:func:`expected_log_normal`)
- risk       ``KL[q(y) || p~(y)] = -H[q(y)] - utility``
- EFE        ``G = risk + ambiguity = -utility - info_gain``.

Where a model's goal prior also covers its actions (the complexity of a Gaussian control
posterior against a Gaussian control prior), :func:`gaussian_kl` is that KL divergence.

The public functions take leading batch dimensions (agents, policies, steps), broadcast
together. :func:`expected_log_normal_batch_last` and :func:`gaussian_kl_batch_last` are the
same formulas (their one home) on arrays in the compiled layout of :mod:`fgraph.core` (static
dimensions first, the batch as the one last axis, of size B or 1; the small-matrix algebra of
:mod:`fgraph.core.linalg`), for use inside a model's jitted planning call.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (64-bit mode)
from fgraph.core import linalg as la

__all__ = ["GaussianEFETerms", "expected_log_normal", "expected_log_normal_batch_last",
           "gaussian_efe", "gaussian_kl", "gaussian_kl_batch_last"]

_LOG_2PI = float(np.log(2.0 * np.pi))


class GaussianEFETerms(NamedTuple):
    """The EFE and its terms, and the predicted observation's moments."""

    efe: Any
    risk: Any
    ambiguity: Any
    utility: Any
    info_gain: Any
    obs_mean: Any
    obs_cov: Any


def _logdet(S: Any) -> Any:
    L = jnp.linalg.cholesky(S)
    return 2.0 * jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)).sum(-1)


def gaussian_efe(mean: Any, cov: Any, H: Any, R: Any, pref_mean: Any, pref_cov: Any
                 ) -> GaussianEFETerms:
    """Closed-form EFE terms for ``q(s) = N(mean, cov)``, ``y = H s + N(0, R)`` and the
    preference ``N(pref_mean, pref_cov)`` on y; shapes ``(..., n)``, ``(..., n, n)``,
    ``(..., d, n)``, ``(..., d, d)``, ``(..., d)``, ``(..., d, d)``."""
    mean, cov, H, R = (jnp.asarray(a, jnp.float64) for a in (mean, cov, H, R))
    mu, Sc = jnp.asarray(pref_mean, jnp.float64), jnp.asarray(pref_cov, jnp.float64)
    d = R.shape[-1]
    y = jnp.einsum("...ij,...j->...i", H, mean)
    S = H @ cov @ jnp.swapaxes(H, -1, -2) + R
    logdet_S, logdet_R = _logdet(S), _logdet(R)
    ambiguity = 0.5 * (d * (_LOG_2PI + 1.0) + logdet_R)
    info_gain = 0.5 * (logdet_S - logdet_R)
    utility = expected_log_normal(y, S, mu, jnp.linalg.inv(Sc))
    entropy = 0.5 * (d * (_LOG_2PI + 1.0) + logdet_S)
    risk = -entropy - utility
    return GaussianEFETerms(efe=risk + ambiguity, risk=risk, ambiguity=ambiguity,
                            utility=utility, info_gain=info_gain, obs_mean=y, obs_cov=S)


def _batch_last(a: Any, core: int) -> Any:
    """A batch-first array ``(*batch, *core)`` in the compiled layout ``(*core, B)``."""
    return jnp.moveaxis(a.reshape(-1, *a.shape[a.ndim - core:]), 0, -1)


def _broadcast_batch(arrays: list[tuple[Any, int]]) -> tuple[list[Any], tuple[int, ...]]:
    """Broadcast batch-first arrays' leading dims; return them in the compiled layout."""
    lead = jnp.broadcast_shapes(*(jnp.shape(a)[:jnp.ndim(a) - c] for a, c in arrays))
    out = []
    for a, c in arrays:
        a = jnp.asarray(a, jnp.float64)
        a = jnp.broadcast_to(a, (*lead, *a.shape[a.ndim - c:]))
        out.append(_batch_last(a, c))
    return out, tuple(lead)


def expected_log_normal_batch_last(mean: Any, cov: Any, pref_mean: Any,
                                   pref_precision: Any) -> Any:
    """``E_{N(y; mean, cov)} log N(y; pref_mean, pref_precision⁻¹)``
    ``= −½ (d log 2π − log det Λ + (m − μ)ᵀ Λ (m − μ) + tr(Λ S))``, compiled layout:
    ``mean (d, B)``, ``cov (d, d, B)``, ``pref_mean (d, B)``, ``pref_precision (d, d, B)``
    (any of them with B = 1, shared) ``-> (B,)``."""
    d = mean.shape[0]
    r = mean - pref_mean
    quad = jnp.sum(r[:, None] * pref_precision * r[None, :], axis=(0, 1))
    trace = jnp.sum(pref_precision * la.transpose(cov), axis=(0, 1))
    logdet = la.logdet_cholesky(la.cholesky(pref_precision))
    return -0.5 * (d * _LOG_2PI - logdet + quad + trace)


def gaussian_kl_batch_last(mean: Any, cov: Any, prior_mean: Any, prior_precision: Any) -> Any:
    """``KL[N(mean, cov) ‖ N(prior_mean, prior_precision⁻¹)]``
    ``= ½ (tr(Λ P) + (m − μ)ᵀ Λ (m − μ) − d − log det Λ − log det P)``, compiled layout as
    :func:`expected_log_normal_batch_last` ``-> (B,)``: minus the expected log-prior under
    ``N(mean, cov)``, minus that Gaussian's entropy ``½ (d log 2πe + log det P)``."""
    d = mean.shape[0]
    entropy = 0.5 * (d * (_LOG_2PI + 1.0) + la.logdet_cholesky(la.cholesky(cov)))
    return -expected_log_normal_batch_last(mean, cov, prior_mean, prior_precision) - entropy


def expected_log_normal(mean: Any, cov: Any, pref_mean: Any, pref_precision: Any) -> Any:
    """:func:`expected_log_normal_batch_last` on batch-first arrays ``(..., d)``,
    ``(..., d, d)``, ``(..., d)``, ``(..., d, d)`` (leading dims broadcast) ``-> (...)``."""
    arrays, lead = _broadcast_batch([(mean, 1), (cov, 2), (pref_mean, 1), (pref_precision, 2)])
    return expected_log_normal_batch_last(*arrays).reshape(lead)


def gaussian_kl(mean: Any, cov: Any, prior_mean: Any, prior_precision: Any) -> Any:
    """:func:`gaussian_kl_batch_last` on batch-first arrays (leading dims broadcast)
    ``-> (...)``: the KL divergence of ``N(mean, cov)`` from ``N(prior_mean,
    prior_precision⁻¹)``."""
    arrays, lead = _broadcast_batch([(mean, 1), (cov, 2), (prior_mean, 1),
                                     (prior_precision, 2)])
    return gaussian_kl_batch_last(*arrays).reshape(lead)
