"""Expected free energy (eq. ``efe``) of the planned actions, in closed form, as JAX array code.

The derivation is in ``docs/isac/efe.md``. With the variational predictive distribution

    q_t = q(s_t) ∏_τ q(u_τ) q(k_{τ+1}) p(s_{τ+1} | s_τ, u_τ) p(y_{τ+1} | s_{τ+1}, k_{τ+1}),

(the model's own transition and observation, eqs. ``state_transition`` and ``observation`` with
Σ = Σ̂^ckm, and Gaussian q(u_τ) = N(m^u_τ, P^u_τ), categorical q(k_{τ+1})), the state and
observation terms of eq. ``efe`` cancel and each planning step contributes

    G_τ = KL[q(u_τ) ‖ p_u] + KL[q(k_{τ+1}) ‖ p_k] + E_q[−log p_y(y_{τ+1})]

(control complexity + sensing complexity + risk of the predicted observation), with the goal
priors of eqs. ``prior_u``, ``prior_k`` (normalised on K) and ``prior_y``.

:func:`efe_batch_last` assembles G_τ from :mod:`fgraph.aif`'s terms (the Gaussian KL
complexity :func:`~fgraph.aif.gaussian.gaussian_kl_batch_last`, the categorical one
:func:`~fgraph.aif.categorical_kl`, and the risk as minus the expected log-preference
:func:`~fgraph.aif.gaussian.expected_log_normal_batch_last` of the predicted observation's
moments), on arrays with the batch as their last axis (the layout of :mod:`fgraph.core`),
traced inside the planner's jitted call (:mod:`fgraph_models.isac.model.plan_readout`); what
is ISAC's own is the open-loop chain that gives those moments (:class:`OpenLoop`).
:func:`efe_steps` is the public, validated entry point on batch-first numpy arrays (the closed
loop's baselines), one jitted call.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (JAX's 64-bit mode)
from fgraph.aif.categorical import categorical_kl
from fgraph.aif.gaussian import expected_log_normal_batch_last, gaussian_kl_batch_last
from fgraph.core.xla import jit
from fgraph_models.isac.model.config import IsacConfig

__all__ = ["OpenLoop", "efe_batch_last", "efe_steps", "k_index", "open_loop"]

def k_index(k, config: IsacConfig) -> np.ndarray:
    """Indices into K of subcarrier counts ``k`` (any shape); ``ValueError`` if one is not in K."""
    K = config.K()
    k = np.asarray(k)
    idx = np.searchsorted(K, k)
    idx_c = np.clip(idx, 0, len(K) - 1)
    bad = K[idx_c] != k
    if np.any(bad):
        raise ValueError(f"k={np.asarray(k)[bad].ravel()[0].item()!r} is not in "
                         f"K={config.subcarriers}")
    return idx_c


class OpenLoop(NamedTuple):
    """The open-loop chain's observed-position moments as linear functions of its inputs (for
    T steps): with F_j = C A^{j+1} and H_l = C A^l B,

        C m_{j+1} = F_j m_t + Σ_{i ≤ j} H_{j−i} m^u_i,
        C P_{j+1} Cᵀ = F_j P_t F_jᵀ + Σ_{i ≤ j} H_{j−i} P^u_i H_{j−i}ᵀ + W_j,

    W_j = Σ_{l ≤ j} C A^l Q A^lᵀ Cᵀ: the recursion m ← A m + B m^u, P ← A P Aᵀ + Q + B P^u Bᵀ
    unrolled (only the position block of P enters the risk). ``Hs`` holds H_{j−i} at
    ``[j, i]`` (zero for i > j)."""

    F: np.ndarray  #: (T, 2, 4)
    H: np.ndarray  #: (T, 2, 2), by lag l
    W: np.ndarray  #: (T, 2, 2)
    Hs: np.ndarray  #: (T, T, 2, 2)


@lru_cache(maxsize=64)
def open_loop(config: IsacConfig, T: int) -> OpenLoop:
    """:class:`OpenLoop` for ``config`` and horizon ``T``, built once; read-only."""
    A, B = config.A(), config.B()
    Q = 0.5 * (config.Q() + config.Q().T)
    CA = [config.C()]  # C A^l, l = 0 … T
    for _ in range(T):
        CA.append(CA[-1] @ A)
    F = np.stack(CA[1:])
    H = np.stack([CA[lag] @ B for lag in range(T)])
    W = np.cumsum([CA[lag] @ Q @ CA[lag].T for lag in range(T)], axis=0)
    lag = np.arange(T)[:, None] - np.arange(T)[None, :]
    causal = (lag >= 0)[..., None, None]
    Hs = np.where(causal, H[np.clip(lag, 0, None)], 0.0)
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (F, H, W, Hs)]
    for arr in arrays:
        arr.setflags(write=False)
    return OpenLoop(*arrays)


def efe_batch_last(mean: Any, cov: Any, u_mean: Any, u_cov: Any, log_q_k: Any, desired: Any,
                   ckm_var: Any, config: IsacConfig) -> Any:
    """Per-step G_τ ``(T, B)``, every array with the batch as its last axis (size B, or 1
    where shared): ``mean (4, B)``, ``cov (4, 4, B)``, ``u_mean (T, 2, B)``,
    ``u_cov (T, 2, 2, B)``, ``log_q_k (T, |K|, B)`` (normalised; −inf allowed),
    ``desired (T, 2, B)``, ``ckm_var (T, |K|, 2, B)``. Traceable ``jax.numpy``; each term is
    :mod:`fgraph.aif`'s (the horizon joined to the batch axis)."""
    T = u_mean.shape[0]
    B = max(a.shape[-1] for a in (mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var))
    ol = open_loop(config, T)

    def steps(a: Any) -> Any:  # (T, *core, B or 1) -> (*core, T * B)
        a = jnp.broadcast_to(a, (*a.shape[:-1], B))
        return jnp.moveaxis(a, 0, -2).reshape(*a.shape[1:-1], T * B)

    def shared(M: np.ndarray) -> Any:  # a constant matrix, shared by the batch
        return jnp.asarray(M)[..., None]

    # control complexity KL[q(u_τ) ‖ p_u], p_u = N(0, R_goal⁻¹) (eq. prior_u)
    kl_u = gaussian_kl_batch_last(steps(u_mean), steps(u_cov), jnp.zeros((2, 1)),
                                  shared(config.R_goal()))
    # sensing complexity KL[q(k_{τ+1}) ‖ p_k] (eq. prior_k; a decided k is one-hot)
    kl_k = categorical_kl(log_q_k, jnp.asarray(config.log_prior_k())[None, :, None], axis=1)
    # risk E[−log p_y(y_{τ+1})] (eq. prior_y) under the open-loop chain of q_t: y_{τ+1} has
    # mean C m_{τ+1} and covariance C P_{τ+1} Cᵀ + Σ_k q(k) Σ̂^ckm(k)
    pos = (jnp.einsum("jab,bn->jan", ol.F, mean)
           + jnp.einsum("jiab,ibn->jan", ol.Hs, u_mean))
    pos_cov = (jnp.einsum("jab,bcn,jdc->jadn", ol.F, cov, ol.F)
               + jnp.einsum("jiab,ibcn,jidc->jadn", ol.Hs, u_cov, ol.Hs)
               + ol.W[..., None])
    noise = jnp.einsum("jkn,jkdn->jdn", jnp.exp(log_q_k), ckm_var)
    obs_cov = pos_cov + noise[:, :, None] * jnp.eye(2)[None, :, :, None]
    risk = -expected_log_normal_batch_last(steps(pos), steps(obs_cov), steps(desired),
                                           shared(config.Q_goal()))
    return (kl_u + risk).reshape(T, B) + jnp.broadcast_to(kl_k, (T, B))


def efe_steps(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var,
              config: IsacConfig) -> np.ndarray:
    """Per-step EFE G_τ, τ = t … t+T−1, shape ``(..., T)``; ``.sum(-1)`` is G_t of eq. ``efe``.

    Parameters
    ----------
    mean, cov:
        q(s_t), ``(..., 4)``, ``(..., 4, 4)``.
    u_mean, u_cov:
        q(u_τ) = N(u_mean, u_cov) per step, ``(..., T, 2)``, ``(..., T, 2, 2)`` (SPD). For the
        planner these are (u*_τ, P^u_τ); a baseline passes its own chosen controls.
    log_q_k:
        Normalised log q(k_{τ+1}), ``(..., T, |K|)``; ``-inf`` entries are allowed (a decided k is
        one-hot).
    desired:
        y^des_{t+1 … t+T}, ``(..., T, 2)``.
    ckm_var:
        The observation variances the plan used, Σ̂^ckm(k) diagonals, ``(..., T, |K|, 2)``.
    """
    mean, cov = np.asarray(mean, float), np.asarray(cov, float)
    u_mean, u_cov = np.asarray(u_mean, float), np.asarray(u_cov, float)
    log_q_k, desired = np.asarray(log_q_k, float), np.asarray(desired, float)
    ckm_var = np.asarray(ckm_var, float)
    if u_mean.ndim < 2 or u_mean.shape[-1] != 2:
        raise ValueError(f"efe_steps: u_mean must have shape (..., T, 2), got {u_mean.shape}")
    T, nK = u_mean.shape[-2], len(config.subcarriers)
    items = (("mean", mean, (4,)), ("cov", cov, (4, 4)), ("u_mean", u_mean, (T, 2)),
             ("u_cov", u_cov, (T, 2, 2)), ("log_q_k", log_q_k, (T, nK)),
             ("desired", desired, (T, 2)), ("ckm_var", ckm_var, (T, nK, 2)))
    for name, arr, core in items:
        if arr.shape[arr.ndim - len(core):] != core:
            raise ValueError(f"efe_steps: {name} must have shape (..., {', '.join(map(str, core))})"
                             f" for T={T}, |K|={nK}, got {arr.shape}")
    if np.any(np.isnan(log_q_k)) or np.any(log_q_k > 1e-9):
        raise ValueError("efe_steps: log_q_k must be normalised log-probabilities (<= 0, no NaN)")
    try:
        batch = np.broadcast_shapes(*(a.shape[:a.ndim - len(c)] for _, a, c in items))
    except ValueError:
        raise ValueError("efe_steps: the inputs' batch shapes "
                         f"{[a.shape[:a.ndim - len(c)] for _, a, c in items]} do not "
                         "broadcast") from None
    flat = [np.broadcast_to(a, (*batch, *c)).reshape(-1, *c) for _, a, c in items]
    out = _efe_jitted(config)(*flat)
    return np.asarray(out).reshape(*batch, T)


@lru_cache(maxsize=64)
def _efe_jitted(config: IsacConfig) -> Any:
    """:func:`efe_batch_last` on batch-first ``(n, *core)`` arrays, jitted once per config
    (and, by ``jax.jit``, per shape)."""

    def run(*arrays: Any) -> Any:
        last = [jnp.moveaxis(a, 0, -1) for a in arrays]
        return efe_batch_last(*last, config).T

    return jit(run)
