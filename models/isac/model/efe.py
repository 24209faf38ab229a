"""Expected free energy (eq. ``efe``) of the planned actions, in closed form, as JAX array code.

The derivation is in ``docs/isac/efe.md``. With the variational predictive distribution

    q_t = q(s_t) ∏_τ q(u_τ) q(k_{τ+1}) p(s_{τ+1} | s_τ, u_τ) p(y_{τ+1} | s_{τ+1}, k_{τ+1}),

(the model's own transition and observation, eqs. ``state_transition`` and ``observation`` with
Σ = Σ̂^ckm, and Gaussian q(u_τ) = N(m^u_τ, P^u_τ), categorical q(k_{τ+1})), the state and
observation terms of eq. ``efe`` cancel and each planning step contributes

    G_τ = KL[q(u_τ) ‖ p_u] + KL[q(k_{τ+1}) ‖ p_k] + E_q[−log p_y(y_{τ+1})]

(control complexity + sensing complexity + risk of the predicted observation), with the goal
priors of eqs. ``prior_u``, ``prior_k`` (normalised on K) and ``prior_y``.

:func:`efe_batch_last` is the formula, once: ``jax.numpy`` code on arrays with the batch as
their last axis (the layout of :mod:`fgraph.core`), traced inside the planner's jitted call
(:mod:`fgraph_models.isac.model.plan_readout`). :func:`efe_steps` is the public, validated
entry point on batch-first numpy arrays (the closed loop's baselines), one jitted call.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (JAX's 64-bit mode)
from fgraph.core import linalg as la
from fgraph.core.xla import jit
from fgraph_models.isac.model.config import IsacConfig

__all__ = ["OpenLoop", "efe_batch_last", "efe_steps", "k_index", "open_loop"]

LOG_2PI = float(np.log(2.0 * np.pi))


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
    """The open-loop chain's moments at the observed position, as linear functionals of its
    inputs (for T steps): with F_j = C A^{j+1} and H_l = C A^l B,

        C m_{j+1} = F_j m_t + Σ_{i ≤ j} H_{j−i} m^u_i,
        tr(Q_goal C P_{j+1} Cᵀ) = ⟨G_j, P_t⟩ + Σ_{i ≤ j} ⟨K_{j−i}, P^u_i⟩ + c_j,

    ⟨X, Y⟩ = Σ X_ab Y_ab, G_j = F_jᵀ Q_goal F_j, K_l = H_lᵀ Q_goal H_l and
    c_j = Σ_{l ≤ j} tr(Q_goal C A^l Q A^lᵀ Cᵀ): the recursion m ← A m + B m^u,
    P ← A P Aᵀ + Q + B P^u Bᵀ unrolled (only the position block of P enters the risk).
    ``Hs``/``Ks`` hold H_{j−i}, K_{j−i} at ``[j, i]`` (zero for i > j)."""

    F: np.ndarray  #: (T, 2, 4)
    G: np.ndarray  #: (T, 4, 4)
    H: np.ndarray  #: (T, 2, 2), by lag l
    K: np.ndarray  #: (T, 2, 2), by lag l
    c: np.ndarray  #: (T,)
    Hs: np.ndarray  #: (T, T, 2, 2)
    Ks: np.ndarray  #: (T, T, 2, 2)


@lru_cache(maxsize=64)
def open_loop(config: IsacConfig, T: int) -> OpenLoop:
    """:class:`OpenLoop` for ``config`` and horizon ``T``, built once; read-only."""
    A, B, Qg = config.A(), config.B(), config.Q_goal()
    Q = 0.5 * (config.Q() + config.Q().T)
    CA = [config.C()]  # C A^l, l = 0 … T
    for _ in range(T):
        CA.append(CA[-1] @ A)
    F = np.stack(CA[1:])
    H = np.stack([CA[lag] @ B for lag in range(T)])
    G = np.swapaxes(F, -1, -2) @ Qg @ F
    K = np.swapaxes(H, -1, -2) @ Qg @ H
    c = np.cumsum([np.trace(Qg @ CA[lag] @ Q @ CA[lag].T) for lag in range(T)])
    lag = np.arange(T)[:, None] - np.arange(T)[None, :]
    causal = (lag >= 0)[..., None, None]
    Hs = np.where(causal, H[np.clip(lag, 0, None)], 0.0)
    Ks = np.where(causal, K[np.clip(lag, 0, None)], 0.0)
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (F, G, H, K, c, Hs, Ks)]
    for arr in arrays:
        arr.setflags(write=False)
    return OpenLoop(*arrays)


def efe_batch_last(mean: Any, cov: Any, u_mean: Any, u_cov: Any, log_q_k: Any, desired: Any,
                   ckm_var: Any, config: IsacConfig) -> Any:
    """Per-step G_τ ``(T, B)``, every array with the batch as its last axis (size B, or 1
    where shared): ``mean (4, B)``, ``cov (4, 4, B)``, ``u_mean (T, 2, B)``,
    ``u_cov (T, 2, 2, B)``, ``log_q_k (T, |K|, B)`` (normalised; −inf allowed),
    ``desired (T, 2, B)``, ``ckm_var (T, |K|, 2, B)``. Traceable ``jax.numpy``."""
    T = u_mean.shape[0]
    Qg, R = config.Q_goal(), config.R_goal()
    log_pk = config.log_prior_k()
    ol = open_loop(config, T)
    # control complexity KL[N(m, P) ‖ N(0, R⁻¹)] = ½ (tr(R P) + mᵀ R m − d − log det(R P))
    tr_RP = jnp.einsum("ab,jban->jn", R, u_cov)
    mRm = jnp.einsum("jan,ab,jbn->jn", u_mean, R, u_mean)
    P = jnp.moveaxis(u_cov, 0, -2)  # (2, 2, T, B): the horizon joins the batch axis
    logdet_P = la.logdet_cholesky(la.cholesky(P.reshape(2, 2, -1))).reshape(P.shape[2:])
    logdet_R = float(np.linalg.slogdet(R)[1])
    kl_u = 0.5 * (tr_RP + mRm - 2.0 - logdet_R - logdet_P)
    # sensing complexity KL[q(k) ‖ p_k] (0 log 0 = 0: a decided k is one-hot)
    q = jnp.exp(log_q_k)
    lp = jnp.asarray(log_pk)[None, :, None]
    kl_k = jnp.sum(jnp.where(q > 0, q * (log_q_k - lp), 0.0), axis=1)
    # risk E[−log p_y(y_{τ+1})] under the open-loop chain of q_t (OpenLoop's functionals)
    pos = (jnp.einsum("jab,bn->jan", ol.F, mean)
           + jnp.einsum("jiab,ibn->jan", ol.Hs, u_mean))
    tr_QP = (jnp.einsum("jab,abn->jn", ol.G, cov) + jnp.einsum("jiab,iabn->jn", ol.Ks, u_cov)
             + ol.c[:, None])
    diff = pos - desired
    quad = jnp.einsum("jan,ab,jbn->jn", diff, Qg, diff)
    tr_Q_sigma = jnp.einsum("jkn,jkdn,d->jn", q, ckm_var, np.diag(Qg))
    log_Zy = LOG_2PI - 0.5 * float(np.linalg.slogdet(Qg)[1])
    risk = log_Zy + 0.5 * (quad + tr_QP + tr_Q_sigma)
    return kl_u + kl_k + risk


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
