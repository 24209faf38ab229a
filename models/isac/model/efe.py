"""Expected free energy (eq. ``efe``) of the planned actions, in closed form.

The derivation is in ``docs/isac/efe.md``. With the variational predictive distribution

    q_t = q(s_t) ∏_τ q(u_τ) q(k_{τ+1}) p(s_{τ+1} | s_τ, u_τ) p(y_{τ+1} | s_{τ+1}, k_{τ+1}),

(the model's own transition and observation, eqs. ``state_transition`` and ``observation`` with
Σ = Σ̂^ckm, and Gaussian q(u_τ) = N(m^u_τ, P^u_τ), categorical q(k_{τ+1})), the state and
observation terms of eq. ``efe`` cancel and each planning step contributes

    G_τ = KL[q(u_τ) ‖ p_u] + KL[q(k_{τ+1}) ‖ p_k] + E_q[−log p_y(y_{τ+1})]

(control complexity + sensing complexity + risk of the predicted observation), with the goal
priors of eqs. ``prior_u``, ``prior_k`` (normalised on K) and ``prior_y``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from fgraph import kernels
from fgraph.linalg import matvec, sandwich
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.efe_kernels import efe_kernel, log_det_arg

__all__ = ["efe_steps", "k_index"]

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


class _Constants(NamedTuple):
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    Qg: np.ndarray
    R: np.ndarray
    log_pk: np.ndarray
    logdet_R: float
    log_Zy: float


@lru_cache(maxsize=64)
def _constants(config: IsacConfig) -> _Constants:
    """The model's static matrices, built once per (frozen, hashable) config; read-only."""
    arrays = [config.A(), config.B(), config.Q(), config.Q_goal(), config.R_goal(),
              config.log_prior_k()]
    for arr in arrays:
        arr.setflags(write=False)
    Qg, R = arrays[3], arrays[4]
    return _Constants(*arrays, logdet_R=float(np.linalg.slogdet(R)[1]),
                      log_Zy=LOG_2PI - 0.5 * float(np.linalg.slogdet(Qg)[1]))


class _OpenLoop(NamedTuple):
    """The open-loop chain's moments at the observed position, as linear functionals of its
    inputs (for T steps): with F_j = C A^{j+1} and H_l = C A^l B,

        C m_{j+1} = F_j m_t + Σ_{i ≤ j} H_{j−i} m^u_i,
        tr(Q_goal C P_{j+1} Cᵀ) = ⟨G_j, P_t⟩ + Σ_{i ≤ j} ⟨K_{j−i}, P^u_i⟩ + c_j,

    ⟨X, Y⟩ = Σ X_ab Y_ab, G_j = F_jᵀ Q_goal F_j, K_l = H_lᵀ Q_goal H_l and
    c_j = Σ_{l ≤ j} tr(Q_goal C A^l Q A^lᵀ Cᵀ): the recursion m ← A m + B m^u,
    P ← A P Aᵀ + Q + B P^u Bᵀ of :func:`_efe_numpy` unrolled, about a quarter of its
    arithmetic (only the position block of P enters the risk)."""

    F: np.ndarray  #: (T, 2, 4)
    G: np.ndarray  #: (T, 4, 4)
    H: np.ndarray  #: (T, 2, 2), by lag l
    K: np.ndarray  #: (T, 2, 2), by lag l
    c: np.ndarray  #: (T,)


@lru_cache(maxsize=64)
def _open_loop(config: IsacConfig, T: int) -> _OpenLoop:
    """:class:`_OpenLoop` for ``config`` and horizon ``T``, built once; read-only."""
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
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (F, G, H, K, c)]
    for arr in arrays:
        arr.setflags(write=False)
    return _OpenLoop(*arrays)


def _kl_categorical(log_q: np.ndarray, log_p: np.ndarray) -> np.ndarray:
    q = np.exp(log_q)
    support = q > 0
    terms = q * (np.where(support, log_q, 0.0) - log_p)  # 0 log 0 = 0 (a decided k)
    return terms.sum(axis=-1)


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
    u_mean, u_cov = np.asarray(u_mean, float), np.asarray(u_cov, float)
    log_q_k, desired = np.asarray(log_q_k, float), np.asarray(desired, float)
    ckm_var = np.asarray(ckm_var, float)
    if u_mean.ndim < 2 or u_mean.shape[-1] != 2:
        raise ValueError(f"efe_steps: u_mean must have shape (..., T, 2), got {u_mean.shape}")
    T, nK = u_mean.shape[-2], len(config.subcarriers)
    for name, arr, core in (("u_cov", u_cov, (T, 2, 2)), ("log_q_k", log_q_k, (T, nK)),
                            ("desired", desired, (T, 2)), ("ckm_var", ckm_var, (T, nK, 2))):
        if arr.shape[arr.ndim - len(core):] != core:
            raise ValueError(f"efe_steps: {name} must have shape (..., {', '.join(map(str, core))})"
                             f" for T={T}, |K|={nK}, got {arr.shape}")
    if np.any(np.isnan(log_q_k)) or np.any(log_q_k > 1e-9):
        raise ValueError("efe_steps: log_q_k must be normalised log-probabilities (<= 0, no NaN)")
    return efe_unchecked(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var, config)


def efe_unchecked(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var, config: IsacConfig,
                  q_k: np.ndarray | None = None) -> np.ndarray:
    """:func:`efe_steps` without validating its inputs (float arrays of the documented shapes;
    for the planner, whose inputs are its own results). ``q_k = exp(log_q_k)`` may be passed
    where the caller has it."""
    if kernels.ENABLED and _state_is_4d(mean, cov):
        return _efe_compiled(np.asarray(mean, float), np.asarray(cov, float), u_mean, u_cov,
                             log_q_k, desired, ckm_var, config, q_k)
    return _efe_numpy(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var, config)


def _state_is_4d(mean, cov) -> bool:
    """Whether the belief has the model's 4-D state (the compiled kernel's layout)."""
    return np.shape(mean)[-1:] == (4,) and np.shape(cov)[-2:] == (4, 4)


def _efe_numpy(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var,
               config: IsacConfig) -> np.ndarray:
    """:func:`efe_steps` in numpy, vectorised over the batch (the reference of the kernel)."""
    A, B, Q, Qg, R, log_pk, logdet_R, log_Zy = _constants(config)
    T = u_mean.shape[-2]
    # KL[N(m, P) ‖ N(0, R⁻¹)] = ½ (tr(R P) + mᵀ R m − d − log det(R P))
    tr_RP = (R.T * u_cov).sum(axis=(-2, -1))
    mRm = (matvec(R, u_mean) * u_mean).sum(axis=-1)
    det_P = u_cov[..., 0, 0] * u_cov[..., 1, 1] - u_cov[..., 0, 1] * u_cov[..., 1, 0]
    logdet_RP = logdet_R + np.log(det_P)  # 2x2 determinant in closed form
    kl_u = 0.5 * (tr_RP + mRm - 2.0 - logdet_RP)
    kl_k = _kl_categorical(log_q_k, log_pk)
    # risk: E[−log p_y(y_{τ+1})] under the open-loop chain of q_t
    q_k = np.exp(log_q_k)
    tr_Q_sigma = np.einsum("...tk,...tkd,d->...t", q_k, ckm_var, np.diag(Qg))
    m, P = np.asarray(mean, float), np.asarray(cov, float)
    risk = []
    for j in range(T):  # the open-loop chain of q_t (shared A, B: one GEMM per product)
        m = matvec(A, m) + matvec(B, u_mean[..., j, :])
        P = sandwich(A, P) + Q + sandwich(B, u_cov[..., j, :, :])
        diff = m[..., :2] - desired[..., j, :]
        quad = (matvec(Qg, diff) * diff).sum(axis=-1)
        tr_QP = (Qg.T * P[..., :2, :2]).sum(axis=(-2, -1))
        risk.append(log_Zy + 0.5 * (quad + tr_QP + tr_Q_sigma[..., j]))
    return kl_u + kl_k + np.stack(risk, axis=-1)


def _efe_compiled(mean, cov, u_mean, u_cov, log_q_k, desired, ckm_var,
                  config: IsacConfig, q_k: np.ndarray | None = None) -> np.ndarray:
    """:func:`efe_steps` by one compiled pass over the batch
    (:func:`fgraph_models.isac.model.efe_kernels.efe_kernel`); inputs that are shared by the batch
    (a
    shared desired window and its CKM tables) stay shared."""
    c = _constants(config)
    items = ((mean, 1), (cov, 2), (u_mean, 2), (u_cov, 3), (log_q_k, 2), (desired, 2),
             (ckm_var, 3))
    batch = kernels.batch_of(*items)
    flat = [kernels.flat(a, core, batch) for a, core in items]
    if q_k is None:
        q_k = np.exp(log_q_k)  # numpy's exp is vectorised; numba's is not
    q_k = kernels.flat(q_k, 2, batch)
    log_det_u = np.log(log_det_arg(flat[3]))  # numpy's vectorised log, (n or 1, T)
    out = efe_kernel(*flat[:4], log_det_u, *flat[4:], q_k, c.Qg, c.R, c.log_pk, c.logdet_R,
                     c.log_Zy, *_open_loop(config, u_mean.shape[-2]))
    return kernels.unflat(out, batch)
