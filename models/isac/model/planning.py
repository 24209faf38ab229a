"""The planning stage (Sec. IV-B): ``plan`` and its result ``Plan``.

``plan`` runs the backward pass (messages ①–⑩ of Fig. 3(a): the moment-matched observation
message ⑤ over K, ⑦ = ⑤ × ⑥, ⑩ through the transition and the control prior) and then the
forward pass (Fig. 3(b), (c): q(u_τ) and u*_τ = m^u_τ, then eqs. ``P_fuse``/``m_fuse``, V_k,
q(k_{τ+1}) ∝ p_k μ⑧ and k*_{τ+1} = argmax). Only the first actions (u*_t, k*_{t+1}) are
executed (receding horizon); the rest is returned for inspection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgraph.core.backend import raise_nonfinite
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.graph import planning_program
from fgraph_models.isac.model.inference import check_belief
from fgraph_models.isac.model.plan_readout import plan_function

__all__ = ["Plan", "plan", "query_ckm"]


@dataclass(frozen=True)
class Plan:
    """The result of one planning call, a plain value; leading dims ``...`` are the batch.

    Every field is an array the planning call computed. Backward messages are kept in
    canonical (information) form because the exact improper limit (``sigma2=None`` /
    ``sigma0_2=None``) makes some of them improper; the moment-form properties ``m_tot``,
    ``P_tot``, ``m_bw``, ``P_bw`` are derived from them (NaN where a message is improper).
    Index j of a horizon axis stands for τ = t + j (t + j + 1 for quantities at s_{τ+1}).
    """

    u: np.ndarray  #: u*_t, ``(..., 2)``
    k: np.ndarray  #: k*_{t+1} (a label from K), ``(...,)``
    log_q_k: np.ndarray  #: normalised log q(k_{t+1}), ``(..., |K|)``
    efe: np.ndarray  #: G_t of eq. ``efe``, summed over the horizon, ``(...,)``
    efe_steps: np.ndarray  #: per-step G_τ, ``(..., T)``
    u_horizon: np.ndarray  #: u*_τ = m^u_τ, ``(..., T, 2)``
    u_cov: np.ndarray  #: P^u_τ, ``(..., T, 2, 2)``
    k_horizon: np.ndarray  #: k*_{τ+1}, ``(..., T)``
    log_q_k_horizon: np.ndarray  #: log q(k_{τ+1}), ``(..., T, |K|)``
    ckm_var: np.ndarray  #: Σ̂^ckm(k) diagonals the plan used, ``(..., T, |K|, 2)``
    support: np.ndarray  #: K, ``(|K|,)``
    bw_precision: np.ndarray  #: message ⑩ (⑥) at s_τ, τ = t … t+T, precision ``(..., T+1, 4, 4)``
    bw_eta: np.ndarray  #: message ⑩ (⑥) at s_τ, precision-weighted mean ``(..., T+1, 4)``
    forward_mean: np.ndarray  #: forward belief ⑧ q(s_τ), τ = t … t+T, mean ``(..., T+1, 4)``
    forward_cov: np.ndarray  #: forward belief ⑧ q(s_τ), covariance ``(..., T+1, 4, 4)``
    fuse_mean: np.ndarray  #: m^fuse_{τ+1} (eq. ``m_fuse``), ``(..., T, 4)``
    fuse_cov: np.ndarray  #: P^fuse_{τ+1} (eq. ``P_fuse``), ``(..., T, 4, 4)``
    predicted_positions: np.ndarray  #: C ŝ^pred_{τ+1} = C (A m^f_τ + B u*_τ), ``(..., T, 2)``
    tot_precision: np.ndarray  #: message ⑦ at s_{τ+1} (⑤ × ⑥), precision ``(..., T, 4, 4)``
    tot_eta: np.ndarray  #: message ⑦ at s_{τ+1}, precision-weighted mean ``(..., T, 4)``

    @property
    def P_tot(self) -> np.ndarray:
        return _moment_cov(self.tot_precision)

    @property
    def m_tot(self) -> np.ndarray:
        return _moment_mean(self.tot_precision, self.tot_eta)

    @property
    def P_bw(self) -> np.ndarray:
        return _moment_cov(self.bw_precision)

    @property
    def m_bw(self) -> np.ndarray:
        return _moment_mean(self.bw_precision, self.bw_eta)


def _proper(prec: np.ndarray) -> np.ndarray:
    eig = np.linalg.eigvalsh(prec)
    return eig[..., 0] > 1e-12 * np.maximum(eig[..., -1], 1e-300)


def _moment_cov(prec: np.ndarray) -> np.ndarray:
    ok = _proper(prec)
    safe = np.where(ok[..., None, None], prec, np.eye(prec.shape[-1]))
    return np.where(ok[..., None, None], np.linalg.inv(safe), np.nan)


def _moment_mean(prec: np.ndarray, eta: np.ndarray) -> np.ndarray:
    ok = _proper(prec)
    safe = np.where(ok[..., None, None], prec, np.eye(prec.shape[-1]))
    return np.where(ok[..., None], np.linalg.solve(safe, eta[..., None])[..., 0], np.nan)


def query_ckm(ckm, positions: np.ndarray, config: IsacConfig) -> np.ndarray:
    """Σ̂^ckm diagonals at ``positions (..., 2)`` for every k in K, in one batched call.

    Returns ``(..., |K|, 2)``. Raises ``ValueError`` naming the CKM if it returns a wrong shape,
    NaN/inf, or non-positive variances.
    """
    K = config.K()
    positions = np.asarray(positions, dtype=float)
    lead, nK = positions.shape[:-1], len(K)
    flat_pos = _repeat_rows(positions.reshape(-1, 2), nK)  # each position, |K| times
    flat_k = np.tile(K, flat_pos.shape[0] // nK)
    var = np.asarray(ckm(flat_pos, flat_k), dtype=float)
    n = flat_pos.shape[0]
    if var.shape != (n, 2):
        raise ValueError(f"ckm returned variances of shape {var.shape}, expected ({n}, 2) for "
                         f"{n} (position, k) queries")
    if n and not (var.min() > 0.0 and var.max() < np.inf):  # one pass each; False for NaN
        if not np.all(np.isfinite(var)):
            raise ValueError("ckm returned NaN or inf variances")
        raise ValueError(f"ckm returned non-positive variances (min {var.min():.3g})")
    return var.reshape((*lead, nK, 2))


def _repeat_rows(rows: np.ndarray, times: int) -> np.ndarray:
    """``np.repeat(rows, times, axis=0)`` for ``rows (m, 2)`` (a fresh, writeable array): each
    row viewed as one 16-byte item, so numpy repeats items rather than copying 2-float rows one
    at a time."""
    items = np.ascontiguousarray(rows, dtype=np.float64).view(np.complex128).reshape(-1)
    return np.repeat(items, times).view(np.float64).reshape(-1, 2)


def _check_desired(desired, batch: tuple) -> np.ndarray:
    desired = np.asarray(desired, dtype=float)
    if desired.ndim < 2 or desired.shape[-1] != 2 or desired.shape[-2] < 1:
        raise ValueError(f"desired must have shape (..., T, 2) with T >= 1, got {desired.shape}")
    if not np.all(np.isfinite(desired)):
        raise ValueError("desired contains NaN or inf")
    try:
        np.broadcast_shapes(desired.shape[:-2], batch)
    except ValueError:
        raise ValueError(f"desired batch {desired.shape[:-2]} does not broadcast against the "
                         f"belief's batch {batch}") from None
    return desired


def plan(mean, cov, desired, ckm, config: IsacConfig) -> Plan:
    """Plan (u*_t, k*_{t+1}) from the belief q(s_t) = N(mean, cov) (Sec. IV-B).

    Parameters
    ----------
    mean, cov:
        q(s_t), ``(..., 4)`` and ``(..., 4, 4)`` (symmetric PSD).
    desired:
        y^des_{t+1 … t+T}, ``(..., T, 2)``; its leading dims broadcast against the belief's, so
        agents sharing one desired window may pass ``(T, 2)`` (the backward pass then runs once).
        The horizon T is taken from here.
    ckm:
        ``ckm(positions (n, 2), k (n,)) -> variances (n, 2)``, the diagonal of Σ̂^ckm
        (eq. ``cov_pred``). With ``config.ckm_at == "desired"`` it is called exactly once.
    config:
        The model; ``sigma2``/``sigma0_2`` ``None`` selects the exact improper limits.

    Returns
    -------
    Plan
        ``u``, ``k``, ``log_q_k``, ``efe`` and the horizon's quantities (see :class:`Plan`).

    Notes
    -----
    Runs :func:`fgraph_models.isac.model.graph.planning_schedule` (backward pass, then the forward
    pass with ``Decide(u_τ)`` and ``Decide(k_{τ+1})``) on the planning graph, compiled by
    :mod:`fgraph.core` into one jitted call with the read-out and the EFE
    (:func:`fgraph_models.isac.model.plan_readout.plan_function`, cached per (config, T) and,
    by ``jax.jit``, per batch shape); this call's belief, desired positions and CKM tables
    are its arguments. Every number comes from the factors' sum-product rules. With
    ``config.ckm_at == "predicted"`` the call runs twice (the CKM is queried in between).
    """
    mean, cov = check_belief(mean, cov)
    desired = _check_desired(desired, mean.shape[:-1])
    T = desired.shape[-2]
    planned = plan_function(config, T)
    # one batch axis of n agents (one compiled program per n, whatever the batch's shape); a
    # desired window without batch dimensions stays shared (its backward pass runs once)
    batch = tuple(np.broadcast_shapes(mean.shape[:-1], desired.shape[:-2]))
    n = math.prod(batch)
    mean = np.broadcast_to(mean, (*batch, 4)).reshape(n, 4)
    cov = np.broadcast_to(cov, (*batch, 4, 4)).reshape(n, 4, 4)
    if desired.ndim > 2:
        desired = np.broadcast_to(desired, (*batch, T, 2)).reshape(n, T, 2)
    var = query_ckm(ckm, desired, config)  # (n or none, T, |K|, 2), one call
    out = planned(mean, cov, desired, var)
    if config.ckm_at == "predicted":  # option: re-plan with the CKM at the predicted positions
        var = query_ckm(ckm, out["predicted_positions"], config)
        out = planned(mean, cov, desired, var)
    raise_nonfinite(planning_program(config, T), out.pop("status"), batch)
    out = {key: a.reshape(*batch, *a.shape[1:]) for key, a in out.items()}
    steps = out["efe_steps"]
    return Plan(u=out["u_horizon"][..., 0, :], k=out["k_horizon"][..., 0],
                log_q_k=out["log_q_k_horizon"][..., 0, :], efe=steps.sum(axis=-1),
                support=config.K(), **out)
