"""An independent, hand-unrolled numpy transcription of the paper's equations.

This module is the **test oracle and the benchmark baseline**; the agent never uses it. It is
written to be read beside the paper: one line per equation, explicit inverses exactly where the
paper writes them, one agent at a time (``plan_looped``, ``infer_looped``). ``plan_batched`` is
the same transcription naively batched over leading dimensions with ``np.linalg.inv`` (the
batched baseline of ``benchmarks/bench_plan.py``).

Only finite σ², σ₀² are transcribed (the paper's case); the exact improper limit is tested as
the limit of growing constants.

The forward propagation for τ > t, which the paper leaves open, is transcribed as documented in
``docs/isac/model.md``: q(s_{τ+1}) is the prediction N(A m^f_τ + B u*_τ, A P^f_τ Aᵀ + Q) fused with
the observation factor's message under k*_{τ+1}: the paper's message ⑤ with the mixture over K
replaced by the decided k*, N(s_{τ+1}; [y^des_{τ+1}; 0], diag(Λ_{k*}, σ² I₂)) with
Λ_k = Q_goal⁻¹ + Σ̂^ckm(k).

``ckm_at="predicted"`` (beyond the paper) is transcribed as two passes: plan with the CKM at the
desired positions, query the CKM once at that plan's predicted positions C ŝ^pred_{τ+1}
(ŝ^pred_{τ+1} = A m^f_τ + B u*_τ), and plan again with those variances.
"""

from __future__ import annotations

import numpy as np

from fgraph_models.isac.model.config import IsacConfig

__all__ = ["infer_looped", "plan_batched", "plan_looped"]

inv = np.linalg.inv


def _log_normal(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    """log N(x; mean, cov) for one 2-D point."""
    diff = x - mean
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * (len(x) * np.log(2 * np.pi) + logdet + diff @ inv(cov) @ diff)


def _require_finite_constants(config: IsacConfig) -> None:
    if config.sigma2 is None or config.sigma0_2 is None:
        raise ValueError("reference: only finite sigma2 and sigma0_2 are transcribed "
                         "(the exact limit is tested as the limit of growing constants)")


def _query_ckm(ckm, positions: np.ndarray, ks: np.ndarray) -> np.ndarray:
    var = np.asarray(ckm(positions, ks), dtype=float)
    if var.shape != (len(positions), 2) or not np.all(np.isfinite(var)) or np.any(var <= 0):
        raise ValueError(f"reference: ckm returned invalid variances, shape {var.shape}")
    return var


def infer_one(m, P, u, y, Sigma_loc, config: IsacConfig):
    """Prediction, then eqs. ``kf_update_cov`` and ``kf_update_mean``, for one agent."""
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    m_pred = A @ m + B @ u  # m^s_{t|t-1}
    P_pred = A @ P @ A.T + Q  # P^s_{t|t-1}
    P_new = inv(inv(P_pred) + C.T @ inv(Sigma_loc) @ C)  # eq. kf_update_cov
    m_new = P_new @ (C.T @ inv(Sigma_loc) @ y + inv(P_pred) @ m_pred)  # eq. kf_update_mean
    return m_new, P_new


def infer_looped(mean, cov, u, y, obs_cov, config: IsacConfig):
    """``infer_one`` looped over the leading batch dimensions."""
    mean, cov = np.asarray(mean, float), np.asarray(cov, float)
    batch = mean.shape[:-1]
    u, y = np.broadcast_to(u, (*batch, 2)), np.broadcast_to(y, (*batch, 2))
    obs_cov = np.broadcast_to(obs_cov, (*batch, 2, 2))
    out_m, out_P = np.empty((*batch, 4)), np.empty((*batch, 4, 4))
    for idx in np.ndindex(*batch):
        out_m[idx], out_P[idx] = infer_one(mean[idx], cov[idx], u[idx], y[idx], obs_cov[idx],
                                           config)
    return out_m, out_P


def plan_one(m, P, desired, ckm, config: IsacConfig) -> dict:
    """Sec. IV-B for one agent: backward pass (messages ①–⑩ of Fig. 3(a)), then forward pass.

    Index j = 0 … T stands for τ = t + j. Returns every intermediate quantity.
    """
    _require_finite_constants(config)
    K = config.K()
    nK = len(K)
    T = len(desired)
    # CKM at the desired positions (Sec. IV-B), one call for all τ and k.
    var = _query_ckm(ckm, np.repeat(desired, nK, axis=0), np.tile(K, T)).reshape(T, nK, 2)
    out = _plan_one_table(m, P, desired, var, config)
    if config.ckm_at == "predicted":
        positions = out["predicted_positions"]
        var = _query_ckm(ckm, np.repeat(positions, nK, axis=0), np.tile(K, T)).reshape(T, nK, 2)
        out = _plan_one_table(m, P, desired, var, config)
    return out


def _plan_one_table(m, P, desired, var_des, config: IsacConfig) -> dict:
    """``plan_one`` given the CKM variances ``var_des (T, |K|, 2)``."""
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    Qg_inv, R = inv(config.Q_goal()), config.R_goal()
    R_inv = inv(R)
    K = config.K()
    nK = len(K)
    w = np.exp(config.log_prior_k())  # w_k = p_k(k) / Σ_k' p_k(k')
    T = len(desired)
    sigma2, sigma0_2 = config.sigma2, config.sigma0_2

    Lam = Qg_inv + np.einsum("tkd,de->tkde", var_des, np.eye(2))  # Λ_k = Q_goal⁻¹ + Σ̂^ckm(k)

    # ---- backward pass ----
    m_bw = np.zeros((T + 1, 4))
    P_bw = np.zeros((T + 1, 4, 4))
    m_tot = np.zeros((T + 1, 4))
    P_tot = np.zeros((T + 1, 4, 4))
    m_bw[T], P_bw[T] = np.zeros(4), sigma0_2 * np.eye(4)  # terminal: m = 0, P = σ₀² I
    for j in range(T, 0, -1):
        Lam_bar = np.einsum("k,kde->de", w, Lam[j - 1])  # Σ_k w_k Λ_k
        Sig_bar = np.zeros((4, 4))  # Σ̄* = diag(Σ_k w_k Λ_k, σ² I₂)
        Sig_bar[:2, :2], Sig_bar[2:, 2:] = Lam_bar, sigma2 * np.eye(2)
        mu_bar = np.concatenate([desired[j - 1], np.zeros(2)])  # μ̄ = [y^des; 0]
        # message ⑦: fuse ⑤ = N(μ̄, Σ̄*) with ⑥ = N(m^bw, P^bw)
        P_tot[j] = inv(inv(Sig_bar) + inv(P_bw[j]))
        m_tot[j] = P_tot[j] @ (inv(Sig_bar) @ mu_bar + inv(P_bw[j]) @ m_bw[j])
        # message ⑩: through the transition and the control prior ⑨
        S = P_tot[j] + Q + B @ R_inv @ B.T
        P_bw[j - 1] = inv(A.T @ inv(S) @ A)
        m_bw[j - 1] = P_bw[j - 1] @ A.T @ inv(S) @ m_tot[j]

    # ---- forward pass ----
    m_f = np.zeros((T + 1, 4))
    P_f = np.zeros((T + 1, 4, 4))
    m_f[0], P_f[0] = m, P
    u = np.zeros((T, 2))
    P_u = np.zeros((T, 2, 2))
    m_fuse = np.zeros((T, 4))
    P_fuse = np.zeros((T, 4, 4))
    log_q_k = np.zeros((T, nK))
    k_star = np.zeros(T, dtype=np.int64)
    s_preds = np.zeros((T, 4))
    for j in range(T):
        # optimal control: messages ⑧, ⑦ → ⑩ → q(u_τ) with the prior ⑨
        P_pred = A @ P_f[j] @ A.T + Q
        D = P_pred + P_tot[j + 1]
        P_u[j] = inv(B.T @ inv(D) @ B + R)
        u[j] = P_u[j] @ B.T @ inv(D) @ (m_tot[j + 1] - A @ m_f[j])  # u* = m^u
        # sensing allocation: message ⑤ (eqs. P_fuse, m_fuse), then ⑧ and q(k)
        s_pred = A @ m_f[j] + B @ u[j]
        P_fuse[j] = inv(inv(P_pred) + inv(P_bw[j + 1]))  # eq. P_fuse
        m_fuse[j] = P_fuse[j] @ (inv(P_pred) @ s_pred + inv(P_bw[j + 1]) @ m_bw[j + 1])  # m_fuse
        s_preds[j] = s_pred
        for i in range(nK):
            V = Qg_inv + np.diag(var_des[j, i]) + C @ P_fuse[j] @ C.T  # V_k
            log_q_k[j, i] = np.log(w[i]) + _log_normal(C @ m_fuse[j], desired[j], V)
        log_q_k[j] -= np.logaddexp.reduce(log_q_k[j])  # q(k) ∝ p_k · μ⑧(k)
        best = int(np.argmax(log_q_k[j]))
        k_star[j] = K[best]
        # forward propagation (documented choice): prediction × observation message ⑤ under k*
        Sig_star = np.zeros((4, 4))  # diag(Λ_{k*}, σ² I₂)
        Sig_star[:2, :2], Sig_star[2:, 2:] = Qg_inv + np.diag(var_des[j, best]), sigma2 * np.eye(2)
        mu_bar = np.concatenate([desired[j], np.zeros(2)])
        P_f[j + 1] = inv(inv(P_pred) + inv(Sig_star))
        m_f[j + 1] = P_f[j + 1] @ (inv(P_pred) @ s_pred + inv(Sig_star) @ mu_bar)
    return {
        "u": u[0], "k": k_star[0], "log_q_k": log_q_k[0],
        "u_horizon": u, "u_cov": P_u, "k_horizon": k_star, "log_q_k_horizon": log_q_k,
        "m_tot": m_tot[1:], "P_tot": P_tot[1:], "m_bw": m_bw, "P_bw": P_bw,
        "forward_mean": m_f, "forward_cov": P_f, "fuse_mean": m_fuse, "fuse_cov": P_fuse,
        "ckm_var": var_des, "predicted_positions": s_preds[:, :2],
    }


def plan_looped(mean, cov, desired, ckm, config: IsacConfig) -> dict:
    """``plan_one`` looped over the leading batch dimensions; arrays stacked per key."""
    mean, cov, desired = (np.asarray(a, float) for a in (mean, cov, desired))
    batch = mean.shape[:-1]
    results = [plan_one(mean[idx], cov[idx], desired[idx], ckm, config)
               for idx in np.ndindex(*batch)]
    return {key: np.stack([r[key] for r in results]).reshape(batch + np.shape(results[0][key]))
            for key in results[0]}


def plan_batched(mean, cov, desired, ckm, config: IsacConfig) -> dict:
    """The same transcription, naively batched over leading dims (CKM at desired positions).

    Returns ``u``, ``k``, ``log_q_k`` (first step) and the horizon's ``u_horizon``,
    ``k_horizon``. The benchmark's batched baseline.
    """
    _require_finite_constants(config)
    if config.ckm_at != "desired":
        raise ValueError("reference.plan_batched transcribes ckm_at='desired' only")
    mean, cov, desired = (np.asarray(a, float) for a in (mean, cov, desired))
    batch, T = mean.shape[:-1], desired.shape[-2]
    A, B, Q, C = config.A(), config.B(), config.Q(), config.C()
    Qg_inv, R = inv(config.Q_goal()), config.R_goal()
    K = config.K()
    nK = len(K)
    logw = config.log_prior_k()
    w = np.exp(logw)
    positions = np.broadcast_to(desired[..., None, :], (*batch, T, nK, 2)).reshape(-1, 2)
    ks = np.broadcast_to(K, (*batch, T, nK)).reshape(-1)
    var = _query_ckm(ckm, positions, ks).reshape((*batch, T, nK, 2))
    Lam = Qg_inv + var[..., :, None] * np.eye(2)  # (..., T, K, 2, 2)
    Lam_bar = np.einsum("k,...kde->...de", w, Lam)  # (..., T, 2, 2)
    Sig_bar_inv = np.zeros((*batch, T, 4, 4))
    Sig_bar_inv[..., :2, :2] = inv(Lam_bar)
    Sig_bar_inv[..., 2:, 2:] = np.eye(2) / config.sigma2
    mu_bar = np.concatenate([desired, np.zeros((*batch, T, 2))], axis=-1)
    S_add = Q + B @ inv(R) @ B.T

    m_bw = [None] * (T + 1)
    P_bw = [None] * (T + 1)
    m_tot = [None] * (T + 1)
    P_tot = [None] * (T + 1)
    m_bw[T] = np.zeros((*batch, 4))
    P_bw[T] = np.broadcast_to(config.sigma0_2 * np.eye(4), (*batch, 4, 4))
    for j in range(T, 0, -1):
        P_bw_inv = inv(P_bw[j])
        P_tot[j] = inv(Sig_bar_inv[..., j - 1, :, :] + P_bw_inv)
        rhs = (Sig_bar_inv[..., j - 1, :, :] @ mu_bar[..., j - 1, :, None]
               + P_bw_inv @ m_bw[j][..., None])
        m_tot[j] = (P_tot[j] @ rhs)[..., 0]
        S_inv = inv(P_tot[j] + S_add)
        P_bw[j - 1] = inv(A.T @ S_inv @ A)
        m_bw[j - 1] = (P_bw[j - 1] @ A.T @ S_inv @ m_tot[j][..., None])[..., 0]

    m_f, P_f = mean, cov
    us, k_all, lq_all = [], [], []
    for j in range(T):
        P_pred = A @ P_f @ A.T + Q
        D_inv = inv(P_pred + P_tot[j + 1])
        P_u = inv(B.T @ D_inv @ B + R)
        u = (P_u @ B.T @ D_inv @ (m_tot[j + 1] - m_f @ A.T)[..., None])[..., 0]
        s_pred = m_f @ A.T + u @ B.T
        P_pred_inv, P_bw_inv = inv(P_pred), inv(P_bw[j + 1])
        P_fuse = inv(P_pred_inv + P_bw_inv)
        m_fuse = (P_fuse @ (P_pred_inv @ s_pred[..., None] + P_bw_inv @ m_bw[j + 1][..., None]))
        m_fuse = m_fuse[..., 0]
        V = Lam[..., j, :, :, :] + (C @ P_fuse @ C.T)[..., None, :, :]
        diff = (m_fuse @ C.T - desired[..., j, :])[..., None, :]
        maha = np.einsum("...kd,...kde,...ke->...k", diff, inv(V), diff)
        log_q = logw - 0.5 * (2 * np.log(2 * np.pi) + np.linalg.slogdet(V)[1] + maha)
        log_q = log_q - np.logaddexp.reduce(log_q, axis=-1, keepdims=True)
        best = np.argmax(log_q, axis=-1)
        Lam_star = np.take_along_axis(Lam[..., j, :, :, :], best[..., None, None, None],
                                      axis=-3)[..., 0, :, :]
        Lam_star_inv = inv(Lam_star)
        obs_prec = C.T @ Lam_star_inv @ C + np.diag([0.0, 0.0, 1.0, 1.0]) / config.sigma2
        P_f = inv(P_pred_inv + obs_prec)
        m_f = (P_f @ (P_pred_inv @ s_pred[..., None]
                      + C.T @ Lam_star_inv @ desired[..., j, :, None]))[..., 0]
        us.append(u)
        k_all.append(K[best])
        lq_all.append(log_q)
    return {"u": us[0], "k": k_all[0], "log_q_k": lq_all[0],
            "u_horizon": np.stack(us, axis=-2), "k_horizon": np.stack(k_all, axis=-1)}
