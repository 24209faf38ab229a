"""Expected free energy of linear-Gaussian observations, in closed form.

Predicted state ``q(s) = N(m, P)``, observation ``p(y | s) = N(H s, R)``, preference over
observations ``p~(y) = N(mu, S_c)``. Then ``q(y) = N(H m, S)`` with ``S = H P H^T + R`` and

- ambiguity  ``E_q(s) H[p(y | s)] = 1/2 log det(2 pi e R)``
- info gain  ``H[q(y)] - ambiguity = 1/2 (log det S - log det R)``
- utility    ``E_q(y) log p~(y) = -1/2 (d log 2 pi + log det S_c + tr(S_c^-1 S)
  + (H m - mu)^T S_c^-1 (H m - mu))``
- risk       ``KL[q(y) || p~(y)] = -H[q(y)] - utility``
- EFE        ``G = risk + ambiguity = -utility - info_gain``.

All arrays take leading batch dimensions (agents, policies, steps), broadcast together.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (64-bit mode)

__all__ = ["GaussianEFETerms", "gaussian_efe"]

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
    logdet_S, logdet_R, logdet_c = _logdet(S), _logdet(R), _logdet(Sc)
    ambiguity = 0.5 * (d * (_LOG_2PI + 1.0) + logdet_R)
    info_gain = 0.5 * (logdet_S - logdet_R)
    r = y - mu
    Lc = jnp.linalg.cholesky(Sc)
    Lc_b = jnp.broadcast_to(Lc, S.shape)
    z = jnp.linalg.solve(Lc_b, S)
    trace = jnp.trace(jnp.linalg.solve(Lc_b, jnp.swapaxes(z, -1, -2)), axis1=-2, axis2=-1)
    w = jnp.linalg.solve(jnp.broadcast_to(Lc, r.shape[:-1] + Lc.shape[-2:]), r[..., None])[..., 0]
    utility = -0.5 * (d * _LOG_2PI + logdet_c + trace + (w * w).sum(-1))
    entropy = 0.5 * (d * (_LOG_2PI + 1.0) + logdet_S)
    risk = -entropy - utility
    return GaussianEFETerms(efe=risk + ambiguity, risk=risk, ambiguity=ambiguity,
                            utility=utility, info_gain=info_gain, obs_mean=y, obs_cov=S)
