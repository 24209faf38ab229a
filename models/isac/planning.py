"""The planning stage (Sec. IV-B): ``plan`` and its result ``Plan``.

``plan`` runs the backward pass (messages ①–⑩ of Fig. 3(a): the moment-matched observation
message ⑤ over K, ⑦ = ⑤ × ⑥, ⑩ through the transition and the control prior) and then the
forward pass (Fig. 3(b), (c): q(u_τ) and u*_τ = m^u_τ, then eqs. ``P_fuse``/``m_fuse``, V_k,
q(k_{τ+1}) ∝ p_k μ⑧ and k*_{τ+1} = argmax). Only the first actions (u*_t, k*_{t+1}) are
executed (receding horizon); the rest is returned for inspection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import IsacConfig
from .efe import efe_steps
from .inference import check_belief

__all__ = ["Plan", "plan", "query_ckm"]


@dataclass(frozen=True)
class Plan:
    """The result of one planning call; leading dims ``...`` are the batch.

    Backward messages are kept in canonical (information) form because the exact improper
    limit (``sigma2=None`` / ``sigma0_2=None``) makes some of them improper; the moment-form
    properties ``m_tot``, ``P_tot``, ``m_bw``, ``P_bw`` are NaN where a message is improper.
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
    tot_precision: np.ndarray  #: message ⑦ at s_{τ+1}, precision, ``(..., T, 4, 4)``
    tot_eta: np.ndarray  #: message ⑦ at s_{τ+1}, precision-weighted mean, ``(..., T, 4)``
    bw_precision: np.ndarray  #: message ⑩ (⑥) at s_τ, τ = t … t+T, ``(..., T+1, 4, 4)``
    bw_eta: np.ndarray  #: message ⑩ (⑥) at s_τ, ``(..., T+1, 4)``
    forward_mean: np.ndarray  #: forward belief ⑧ q(s_τ), τ = t … t+T, ``(..., T+1, 4)``
    forward_cov: np.ndarray  #: ``(..., T+1, 4, 4)``
    fuse_mean: np.ndarray  #: m^fuse_{τ+1} (eq. ``m_fuse``), ``(..., T, 4)``
    fuse_cov: np.ndarray  #: P^fuse_{τ+1} (eq. ``P_fuse``), ``(..., T, 4, 4)``
    ckm_var: np.ndarray  #: Σ̂^ckm(k) diagonals used by the forward pass, ``(..., T, |K|, 2)``
    support: np.ndarray  #: K, ``(|K|,)``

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
    lead = positions.shape[:-1]
    flat_pos = np.broadcast_to(positions[..., None, :], (*lead, len(K), 2)).reshape(-1, 2)
    flat_k = np.broadcast_to(K, (*lead, len(K))).reshape(-1)
    var = np.asarray(ckm(flat_pos, flat_k), dtype=float)
    n = flat_pos.shape[0]
    if var.shape != (n, 2):
        raise ValueError(f"ckm returned variances of shape {var.shape}, expected ({n}, 2) for "
                         f"{n} (position, k) queries")
    if not np.all(np.isfinite(var)):
        raise ValueError("ckm returned NaN or inf variances")
    if np.any(var <= 0):
        raise ValueError(f"ckm returned non-positive variances (min {var.min():.3g})")
    return var.reshape((*lead, len(K), 2))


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
    """
    mean, cov = check_belief(mean, cov)
    desired = _check_desired(desired, mean.shape[:-1])
    out = _run_plan_vectorised(mean, cov, desired, ckm, config)
    batch = np.broadcast_shapes(mean.shape[:-1], desired.shape[:-2])
    desired_b = np.broadcast_to(desired, batch + desired.shape[-2:])
    steps = efe_steps(np.broadcast_to(mean, (*batch, 4)), np.broadcast_to(cov, (*batch, 4, 4)),
                      out["u_horizon"], out["u_cov"], out["log_q_k_horizon"], desired_b,
                      out["ckm_var"], config)
    return Plan(
        u=out["u_horizon"][..., 0, :], k=out["k_horizon"][..., 0],
        log_q_k=out["log_q_k_horizon"][..., 0, :], efe=steps.sum(axis=-1), efe_steps=steps,
        support=config.K(), **out)


# ---- vectorised implementation (temporary: to be replaced by the compiled schedule) ---------

def _spd_inv(M: np.ndarray) -> np.ndarray:
    """Inverse of symmetric positive-definite matrices via their Cholesky factor."""
    L_inv = np.linalg.inv(np.linalg.cholesky(M))
    out = np.swapaxes(L_inv, -1, -2) @ L_inv
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def _through_sum(prec: np.ndarray, eta: np.ndarray, noise_prec: np.ndarray):
    """(P + N)⁻¹ and (P + N)⁻¹ m for a Gaussian in canonical form (prec = P⁻¹, eta = P⁻¹ m)
    plus an independent zero-mean term of covariance N = noise_prec⁻¹; valid for singular prec
    (Woodbury: (P + N)⁻¹ = Λ − Λ (N⁻¹ + Λ)⁻¹ Λ)."""
    M_inv = _spd_inv(noise_prec + prec)
    out_prec = prec - prec @ M_inv @ prec
    out_prec = 0.5 * (out_prec + np.swapaxes(out_prec, -1, -2))
    out_eta = eta - (prec @ (M_inv @ eta[..., None]))[..., 0]
    return out_prec, out_eta


def _log_normal_2d(diff: np.ndarray, V: np.ndarray) -> np.ndarray:
    """log N(diff; 0, V) for 2x2 SPD V in closed form."""
    a, b, d = V[..., 0, 0], V[..., 0, 1], V[..., 1, 1]
    det = a * d - b * b
    x, y = diff[..., 0], diff[..., 1]
    maha = (d * x * x - 2.0 * b * x * y + a * y * y) / det
    return -0.5 * (2.0 * np.log(2.0 * np.pi) + np.log(det) + maha)


def _run_plan_vectorised(mean, cov, desired, ckm, config: IsacConfig) -> dict:
    from .inference import kalman_update

    A, B, Q = config.A(), config.B(), config.Q()
    R = config.R_goal()
    Qg_inv = np.linalg.inv(config.Q_goal())
    G_prec = np.linalg.inv(Q + B @ np.linalg.inv(R) @ B.T)
    K = config.K()
    log_w = config.log_prior_k()
    w = np.exp(log_w)
    T = desired.shape[-2]
    dbatch = desired.shape[:-2]
    batch = np.broadcast_shapes(mean.shape[:-1], dbatch)
    vel_prec = 0.0 if config.sigma2 is None else 1.0 / config.sigma2
    end_prec = 0.0 if config.sigma0_2 is None else 1.0 / config.sigma0_2

    var_des = query_ckm(ckm, desired, config)  # (..., T, K, 2), one call
    lam_bar = Qg_inv + np.einsum("k,...kd,de->...de", w, var_des, np.eye(2))
    lam_bar_inv = _spd_inv(lam_bar)  # position block of (Σ̄*)⁻¹

    # backward pass, at the desired's own batch shape
    bw_prec = np.zeros((*dbatch, T + 1, 4, 4))
    bw_eta = np.zeros((*dbatch, T + 1, 4))
    tot_prec = np.zeros((*dbatch, T, 4, 4))
    tot_eta = np.zeros((*dbatch, T, 4))
    bw_prec[..., T, :, :] = end_prec * np.eye(4)
    for j in range(T, 0, -1):
        Lt = bw_prec[..., j, :, :].copy()
        Lt[..., :2, :2] += lam_bar_inv[..., j - 1, :, :]
        Lt[..., 2:, 2:] += vel_prec * np.eye(2)
        et = bw_eta[..., j, :].copy()
        et[..., :2] += (lam_bar_inv[..., j - 1, :, :] @ desired[..., j - 1, :, None])[..., 0]
        tot_prec[..., j - 1, :, :], tot_eta[..., j - 1, :] = Lt, et
        S_inv, S_inv_m = _through_sum(Lt, et, G_prec)
        bw_prec[..., j - 1, :, :] = A.T @ S_inv @ A
        bw_eta[..., j - 1, :] = S_inv_m @ A

    # forward pass, at the full batch shape
    m_f = np.broadcast_to(mean, (*batch, 4))
    P_f = np.broadcast_to(cov, (*batch, 4, 4))
    fm, fP, um, uP, fum, fuP, lq, ks, cv = ([m_f], [P_f], [], [], [], [], [], [], [])
    for j in range(T):
        P_pred = A @ P_f @ A.T + Q
        P_pred_inv = _spd_inv(P_pred)
        D_inv, D_inv_m = _through_sum(tot_prec[..., j, :, :], tot_eta[..., j, :], P_pred_inv)
        Am = m_f @ A.T
        Pu = _spd_inv(B.T @ D_inv @ B + R)
        u = (Pu @ (B.T @ (D_inv_m - (D_inv @ Am[..., None])[..., 0])[..., None]))[..., 0]
        s_pred = Am + u @ B.T
        fuse_prec = P_pred_inv + bw_prec[..., j + 1, :, :]
        P_fuse = _spd_inv(fuse_prec)
        m_fuse = (P_fuse @ ((P_pred_inv @ s_pred[..., None])[..., 0]
                            + bw_eta[..., j + 1, :])[..., None])[..., 0]
        if config.ckm_at == "desired":
            var = np.broadcast_to(var_des[..., j, :, :], batch + var_des.shape[-2:])
        else:
            var = query_ckm(ckm, s_pred[..., :2], config)
        V = (Qg_inv + P_fuse[..., None, :2, :2]) + var[..., :, :, None] * np.eye(2)
        diff = (m_fuse[..., :2] - desired[..., j, :])[..., None, :]
        log_q = log_w + _log_normal_2d(diff, V)
        log_q = log_q - np.logaddexp.reduce(log_q, axis=-1, keepdims=True)
        best = np.argmax(log_q, axis=-1)
        var_star = np.take_along_axis(var, best[..., None, None], axis=-2)[..., 0, :]
        lam_star = Qg_inv + var_star[..., :, None] * np.eye(2)
        y_des = np.broadcast_to(desired[..., j, :], (*batch, 2))
        m_f, P_f = kalman_update(s_pred, P_pred, y_des, lam_star)
        fm.append(m_f)
        fP.append(P_f)
        um.append(u)
        uP.append(Pu)
        fum.append(m_fuse)
        fuP.append(P_fuse)
        lq.append(log_q)
        ks.append(K[best])
        cv.append(var)

    def bcast(a, core):
        return np.broadcast_to(a, batch + a.shape[a.ndim - core:])

    return {
        "u_horizon": np.stack(um, -2), "u_cov": np.stack(uP, -3),
        "k_horizon": np.stack(ks, -1), "log_q_k_horizon": np.stack(lq, -2),
        "tot_precision": bcast(tot_prec, 3), "tot_eta": bcast(tot_eta, 2),
        "bw_precision": bcast(bw_prec, 3), "bw_eta": bcast(bw_eta, 2),
        "forward_mean": np.stack(fm, -2), "forward_cov": np.stack(fP, -3),
        "fuse_mean": np.stack(fum, -2), "fuse_cov": np.stack(fuP, -3),
        "ckm_var": np.stack(cv, -3),
    }
