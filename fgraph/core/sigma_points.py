"""Deterministic sigma points, and the statistical linear regression of a function on them.

For a Gaussian ``N(μ, P)`` of dimension n with lower Cholesky factor ``L`` (columns ``lₖ``):

- **unscented** (Van der Merwe's scaled points, parameters α, β, κ): ``λ = α²(n + κ) − n``,
  points ``μ`` and ``μ ± √(n + λ) lₖ``; mean weights ``λ/(n + λ)`` and ``1/(2(n + λ))``,
  covariance weights the same except ``λ/(n + λ) + 1 − α² + β`` for the centre;
- **cubature** (the third-degree spherical-radial rule): points ``μ ± √n lₖ``, weights
  ``1/(2n)``.

:func:`linear_regression` pushes the points through ``f`` and returns the statistical linear
regression ``f(x) ≈ A x + b`` with residual covariance ``Ω`` (``A = Cᵀ P⁻¹`` with ``C`` the
cross-covariance, ``b = ŷ − A μ``, ``Ω = S − A P Aᵀ``): a linear-Gaussian factor with noise
``R + Ω`` then reproduces the sigma-point moments exactly (``A P Aᵀ + R + Ω = S + R``,
``P Aᵀ = C``), so the unscented and cubature Kalman updates are the linear-Gaussian rules.
Arrays are in the compiled layout (``(n, B)``, ``(n, n, B)``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la

__all__ = ["linear_regression", "sigma_points", "weights"]


def weights(n: int, method: str, alpha: float = 1e-3, beta: float = 2.0,
            kappa: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """``(w_mean (2n+1 or 2n,), w_cov, spread)`` for ``method`` "unscented" or "cubature"."""
    if method == "cubature":
        w = np.full(2 * n, 1.0 / (2 * n))
        return w, w, float(np.sqrt(n))
    lam = alpha ** 2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 1.0 / (2 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - alpha ** 2 + beta
    return wm, wc, float(np.sqrt(n + lam))


def sigma_points(mean: Any, cov: Any, method: str, spread: float) -> Any:
    """The points ``(n, N, B)``: the centre first (unscented only), then ``μ + c lₖ``, then
    ``μ − c lₖ``."""
    L = la.cholesky(cov)
    n = mean.shape[0]
    Lb = jnp.broadcast_to(L, (n, n, max(L.shape[-1], mean.shape[-1])))
    mb = jnp.broadcast_to(mean, (n, Lb.shape[-1]))
    plus = mb[:, None] + spread * Lb
    minus = mb[:, None] - spread * Lb
    parts = [plus, minus] if method == "cubature" else [mb[:, None], plus, minus]
    return jnp.concatenate(parts, axis=1)


def linear_regression(f: Callable[[Any], Any], mean: Any, cov: Any, method: str,
                      alpha: float = 1e-3, beta: float = 2.0, kappa: float = 0.0,
                      wrap: Any = None) -> tuple[Any, Any, Any]:
    """``(A (m, n, B), b (m, B), Ω (m, m, B))`` of ``f`` under ``N(mean, cov)``.

    ``f`` maps points ``(n, K)`` to ``(m, K)`` (vectorised over the last axis). ``wrap`` is a
    boolean mask ``(m,)`` of angle components: their outputs are taken within π of the
    output at the first point (the centre, for the unscented rule) before averaging.
    """
    n = mean.shape[0]
    wm, wc, c = weights(n, method, alpha, beta, kappa)
    X = sigma_points(mean, cov, method, c)  # (n, N, B)
    N, B = X.shape[1], X.shape[2]
    Y = f(X.reshape(n, N * B)).reshape(-1, N, B)
    if wrap is not None:
        mask = jnp.asarray(wrap)[:, None, None]
        ref = Y[:, :1]
        Y = jnp.where(mask, ref + wrap_angle(Y - ref), Y)
    wm_, wc_ = jnp.asarray(wm)[None, :, None], jnp.asarray(wc)[None, :, None]
    y_hat = jnp.sum(wm_ * Y, axis=1)
    mu = jnp.sum(wm_ * X, axis=1)
    dY = Y - y_hat[:, None]
    dX = X - mu[:, None]
    S = jnp.sum(wc_[:, None] * dY[:, None] * dY[None], axis=2)  # (m, m, B)
    C = jnp.sum(wc_[:, None] * dX[:, None] * dY[None], axis=2)  # (n, m, B)
    covb = jnp.broadcast_to(cov, (n, n, B))
    A = la.transpose(la.spd_solve(covb, C))
    b = y_hat - la.matvec(A, mu)
    omega = la.sym(S - la.matmul(A, C))
    return A, b, omega


def wrap_angle(a: Any) -> Any:
    """``a`` mapped into (−π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)
