"""The inference stage (Sec. IV-A): prediction, then the Kalman update of eqs.
``kf_update_cov`` / ``kf_update_mean``, batched over leading dimensions.

Also holds the input checks shared by ``plan`` (belief shapes, symmetric PSD covariances).
"""

from __future__ import annotations

import numpy as np

from fgraph.gaussian import as_moment

from .config import IsacConfig
from .graph import inference_program

__all__ = ["check_belief", "check_spd", "infer"]


def check_spd(cov: np.ndarray, name: str, *, strict: bool = False, tol: float = 1e-9) -> None:
    """Raise ``ValueError`` naming ``name`` unless every ``cov[...]`` is symmetric PSD (PD)."""
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"{name} contains NaN or inf")
    scale = np.maximum(np.abs(cov).max(axis=(-2, -1), keepdims=True), 1e-300)
    if np.any(np.abs(cov - np.swapaxes(cov, -1, -2)) > tol * scale):
        raise ValueError(f"{name} is not symmetric")
    # fast path: a Cholesky factorisation (of cov + tol·scale·I for PSD) proves definiteness
    try:
        np.linalg.cholesky(cov if strict else cov + tol * scale * np.eye(cov.shape[-1]))
        return
    except np.linalg.LinAlgError:
        pass
    eig_min = np.linalg.eigvalsh(cov)[..., 0]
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
    Runs the inference schedule of :func:`models.isac.graph.inference_schedule` (compiled once
    per config): the transition's message to s_t is the prediction N(A m + B u, A P Aᵀ + Q),
    the observation's message is Cᵀ Σ⁻¹ (y, C) in canonical form, and their product (fgraph's
    ``multiply``) is the update in the algebraically identical form
    P̂ = (I + P⁻ Λ)⁻¹ P⁻, symmetrised, which equals eq. ``kf_update_cov`` without forming
    (P⁻)⁻¹. The covariance stays symmetric positive definite with no drift over 100,000 steps
    (tested).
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
    result = inference_program(config).run({
        "belief": {"mean": mean, "cov": cov}, "control": {"value": u},
        "measurement": {"value": y}, "observation": {"noise_cov": obs_cov},
    }, check=False)  # validated above, with errors that name the argument
    posterior = as_moment(result.belief("s"), name="posterior q(s_t)")
    return (np.broadcast_to(posterior.mean, (*batch, 4)).copy(),
            np.broadcast_to(posterior.cov, (*batch, 4, 4)).copy())
