"""The inference stage (Sec. IV-A): prediction, then the Kalman update of eqs.
``kf_update_cov`` / ``kf_update_mean``, batched over leading dimensions.

Also holds the input checks shared by ``plan`` (belief shapes, symmetric PSD covariances).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la
from fgraph.core.backend import raise_nonfinite
from fgraph.core.xla import jit
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.graph import inference_program, model_config

__all__ = ["check_belief", "check_spd", "infer", "inference_function"]


def check_spd(cov: np.ndarray, name: str, *, strict: bool = False, tol: float = 1e-9) -> None:
    """Raise ``ValueError`` naming ``name`` unless every ``cov[...]`` is symmetric PSD (PD).

    Symmetry is checked to ``tol`` relative to the largest entry; definiteness by a Cholesky
    factorisation (of ``cov + tol·scale·I`` for PSD); a handful of numpy calls on success, the
    slow path (eigenvalues) only to word the error or to accept a singular PSD matrix.
    """
    scale = np.abs(cov).max() if cov.size else 0.0
    asym = np.abs(cov - cov.swapaxes(-1, -2)).max() if cov.size else 0.0
    if asym <= tol * scale and scale < np.inf:  # False for NaN
        shift = 0.0 if strict else tol * scale
        with np.errstate(invalid="ignore"):
            L = _cholesky_lo(cov + shift * np.eye(cov.shape[-1]) if shift else cov)
        if np.isfinite(L).all():
            return
    if not np.isfinite(cov).all():
        raise ValueError(f"{name} contains NaN or inf")
    if not asym <= tol * scale:
        raise ValueError(f"{name} is not symmetric")
    worst = float(np.linalg.eigvalsh(cov)[..., 0].min())
    if not strict and worst >= -tol * scale:  # PSD but singular (e.g. a point mass, cov = 0)
        return
    kind = "positive definite" if strict else "positive semi-definite"
    raise ValueError(f"{name} is not {kind} (smallest eigenvalue {worst:.3g})")


try:  # the gufunc behind numpy.linalg.cholesky, without its Python wrapper (NaN on failure)
    from numpy.linalg import _umath_linalg as _gufuncs

    def _cholesky_lo(M: np.ndarray) -> np.ndarray:
        return _gufuncs.cholesky_lo(M, signature="d->d")
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    def _cholesky_lo(M: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            return np.full(M.shape, np.nan)


def check_belief(mean, cov, *, name: str = "belief") -> tuple[np.ndarray, np.ndarray]:
    """Validate a belief q(s) = N(mean (..., 4), cov (..., 4, 4)); returns float arrays."""
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.ndim < 1 or mean.shape[-1] != 4:
        raise ValueError(f"{name} mean must have shape (..., 4), got {mean.shape}")
    if cov.shape != (*mean.shape, 4):
        raise ValueError(f"{name} cov must have shape {(*mean.shape, 4)} to match the mean "
                         f"{mean.shape}, got {cov.shape}")
    if not np.isfinite(mean.sum()):
        raise ValueError(f"{name} mean contains NaN or inf")
    check_spd(cov, f"{name} cov")
    return mean, cov


def _batched_vector(value, batch: tuple, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    if arr.shape[:-1] != batch:
        try:
            arr = np.broadcast_to(arr, (*batch, dim))
        except ValueError:
            raise ValueError(f"{name} shape {arr.shape} does not broadcast to the belief's "
                             f"batch {batch}") from None
    if not np.isfinite(arr).all():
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
    Runs the inference schedule of :func:`fgraph_models.isac.model.graph.inference_schedule`
    as one jitted call (:func:`inference_function`, compiled once per config and batch shape):
    the transition's message to s_t is the prediction N(A m + B u, A P Aᵀ + Q), the
    observation's message is Cᵀ Σ⁻¹ (y, C) in canonical form, and their product (fgraph.core's
    product) is the update in the algebraically identical form P̂ = (I + P⁻ Λ)⁻¹ P⁻,
    symmetrised, which equals eq. ``kf_update_cov`` without forming (P⁻)⁻¹. The covariance
    stays symmetric positive definite with no drift over 100,000 steps (tested).
    """
    mean, cov = check_belief(mean, cov)
    batch = mean.shape[:-1]
    u = _batched_vector(u, batch, 2, "u")
    y = _batched_vector(y, batch, 2, "y")
    obs_cov = np.asarray(obs_cov, dtype=float)
    if obs_cov.shape[-2:] != (2, 2):
        raise ValueError(f"obs_cov must have shape (..., 2, 2), got {obs_cov.shape}")
    try:
        np.broadcast_shapes(obs_cov.shape[:-2], batch)
    except ValueError:
        raise ValueError(f"obs_cov shape {obs_cov.shape} does not broadcast to the belief's "
                         f"batch {batch}") from None
    check_spd(obs_cov, "obs_cov", strict=True)
    n = math.prod(batch)  # one batch axis (one compiled program per n)
    if obs_cov.ndim > 2:
        obs_cov = np.broadcast_to(obs_cov, (*batch, 2, 2)).reshape(n, 2, 2)
    m_new, P_new, status = jax.device_get(inference_function(config)(
        mean.reshape(n, 4), cov.reshape(n, 4, 4), u.reshape(n, 2), y.reshape(n, 2), obs_cov))
    raise_nonfinite(inference_program(config), status, batch)
    return m_new.reshape(*batch, 4), P_new.reshape(*batch, 4, 4)


def inference_function(config: IsacConfig) -> Any:
    """``jax.jit`` of ``(mean (n, 4), cov (n, 4, 4), u (n, 2), y (n, 2), obs_cov (n or none, 2, 2))
    -> (mean (n, 4), cov (n, 4, 4), status)``: the inference schedule as a pure function of the
    call's arrays (:meth:`fgraph.core.Program.function`), the posterior q(s_t) batch-first, its
    covariance symmetrised; cached per :func:`~fgraph_models.isac.model.graph.model_config`
    (and, by ``jax.jit``, per shape)."""
    return _inference_function(model_config(config))


@lru_cache(maxsize=16)
def _inference_function(config: IsacConfig) -> Any:
    f = inference_program(config).function({
        "belief": ("mean", "cov"), "control": ("value",), "measurement": ("value",),
        "observation": ("noise_cov",)})

    def infer_one(mean: Any, cov: Any, u: Any, y: Any, obs_cov: Any) -> Any:
        values = {"belief": {"mean": mean, "cov": cov}, "control": {"value": u},
                  "measurement": {"value": y}, "observation": {"noise_cov": obs_cov}}
        batch = mean.shape[:-1]
        n = int(np.prod(batch)) if batch else 1
        out = f(values)
        post = out.beliefs["s"]
        m = jnp.moveaxis(jnp.broadcast_to(post.mean, (4, n)), -1, 0).reshape(*batch, 4)
        P = jnp.moveaxis(jnp.broadcast_to(la.sym(post.cov), (4, 4, n)), -1, 0)
        return m, P.reshape(*batch, 4, 4), out.status

    return jit(infer_one)
