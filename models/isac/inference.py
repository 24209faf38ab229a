"""The inference stage (Sec. IV-A): prediction, then the Kalman update of eqs.
``kf_update_cov`` / ``kf_update_mean``, batched over leading dimensions.

Also holds the input checks shared by ``plan`` (belief shapes, symmetric PSD covariances).
"""

from __future__ import annotations

import numpy as np

from .config import IsacConfig

__all__ = ["check_belief", "check_spd", "infer"]


def check_spd(cov: np.ndarray, name: str, *, strict: bool = False, tol: float = 1e-9) -> None:
    """Raise ``ValueError`` naming ``name`` unless every ``cov[...]`` is symmetric PSD (PD)."""
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"{name} contains NaN or inf")
    scale = np.maximum(np.abs(cov).max(axis=(-2, -1), keepdims=True), 1e-300)
    if np.any(np.abs(cov - np.swapaxes(cov, -1, -2)) > tol * scale):
        raise ValueError(f"{name} is not symmetric")
    eig_min = np.linalg.eigvalsh(cov)[..., 0]
    bound = tol * scale[..., 0, 0]
    if np.any(eig_min <= 0 if strict else eig_min < -bound):
        worst = float(eig_min.min())
        kind = "positive definite" if strict else "positive semi-definite"
        raise ValueError(f"{name} is not {kind} (smallest eigenvalue {worst:.3g})")


def check_belief(mean, cov, *, name: str = "belief") -> tuple[np.ndarray, np.ndarray]:
    """Validate a belief q(s) = N(mean (..., 4), cov (..., 4, 4)); returns float arrays."""
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.ndim < 1 or mean.shape[-1] != 4:
        raise ValueError(f"{name} mean must have shape (..., 4), got {mean.shape}")
    if cov.shape != (*mean.shape, 4):
        raise ValueError(f"{name} cov must have shape {(*mean.shape, 4)} to match the mean "
                         f"{mean.shape}, got {cov.shape}")
    if not np.all(np.isfinite(mean)):
        raise ValueError(f"{name} mean contains NaN or inf")
    check_spd(cov, f"{name} cov")
    return mean, cov


def _batched_vector(value, batch: tuple, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    try:
        arr = np.broadcast_to(arr, (*batch, dim))
    except ValueError:
        raise ValueError(f"{name} shape {arr.shape} does not broadcast to the belief's batch "
                         f"{batch}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def infer(mean, cov, u, y, obs_cov, config: IsacConfig) -> tuple[np.ndarray, np.ndarray]:
    """One inference step: predict with ``u`` (eq. ``state_transition``), update with ``y``.

    Parameters
    ----------
    mean, cov:
        The belief q(s_{t-1}) = N(m̂_{t-1}, P̂_{t-1}), shapes ``(..., 4)`` and ``(..., 4, 4)``.
    u:
        The executed control u_{t-1}, ``(..., 2)`` (broadcast against the batch).
    y, obs_cov:
        The observation y_t ``(..., 2)`` and its covariance Σ̂^loc_t ``(..., 2, 2)``
        (eq. ``loc_model``), symmetric positive definite.
    config:
        The model (A, B, Q, C).

    Returns
    -------
    mean, cov:
        The posterior q(s_t): eq. ``kf_update_mean`` and eq. ``kf_update_cov``.

    Notes
    -----
    The update is computed in the algebraically identical gain form
    K = P⁻ Cᵀ (C P⁻ Cᵀ + Σ)⁻¹ (a Cholesky solve of a 2x2 system), with the Joseph form
    P = (I − K C) P⁻ (I − K C)ᵀ + K Σ Kᵀ for the covariance, then symmetrised. The Joseph
    form keeps P̂ symmetric positive definite over arbitrarily long runs (tested over 100,000
    steps).
    """
    mean, cov = check_belief(mean, cov)
    batch = mean.shape[:-1]
    u = _batched_vector(u, batch, 2, "u")
    y = _batched_vector(y, batch, 2, "y")
    obs_cov = np.asarray(obs_cov, dtype=float)
    if obs_cov.shape[-2:] != (2, 2):
        raise ValueError(f"obs_cov must have shape (..., 2, 2), got {obs_cov.shape}")
    try:
        obs_cov = np.broadcast_to(obs_cov, (*batch, 2, 2))
    except ValueError:
        raise ValueError(f"obs_cov shape {obs_cov.shape} does not broadcast to the belief's "
                         f"batch {batch}") from None
    check_spd(obs_cov, "obs_cov", strict=True)
    A, B, Q = config.A(), config.B(), config.Q()
    m_pred = mean @ A.T + u @ B.T
    P_pred = A @ cov @ A.T + Q
    return kalman_update(m_pred, P_pred, y, obs_cov)


def kalman_update(m_pred, P_pred, y, obs_cov) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form update of N(m_pred, P_pred) with y = C s + r, r ~ N(0, obs_cov); C = [I₂, 0]."""
    PCt = P_pred[..., :, :2]  # P Cᵀ
    innovation_cov = P_pred[..., :2, :2] + obs_cov  # C P Cᵀ + Σ
    # gain K = P Cᵀ (C P Cᵀ + Σ)⁻¹, a solve of the SPD 2x2 innovation system
    gain = np.swapaxes(np.linalg.solve(innovation_cov, np.swapaxes(PCt, -1, -2)), -1, -2)
    residual = y - m_pred[..., :2]
    m_new = m_pred + (gain @ residual[..., None])[..., 0]
    I_KC = np.broadcast_to(np.eye(4), P_pred.shape).copy()
    I_KC[..., :, :2] -= gain
    P_new = I_KC @ P_pred @ np.swapaxes(I_KC, -1, -2) + gain @ obs_cov @ np.swapaxes(gain, -1, -2)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, -1, -2))
    return m_new, P_new
