"""Compiled kernels of the expected free energy (eq. ``efe``) and of a plan's read-out.

:func:`efe_kernel` is G_τ of :mod:`fgraph_models.isac.model.efe` for every batch element. For a
plan,
:func:`readout_kernel` reads a fused run's kept columns (:class:`fgraph.FusedResult`: the
transitions' messages toward u_τ, the evidence toward k_{τ+1}, the decisions) into q(u_τ),
u*_τ, k*_{τ+1} and the log weights of q(k_{τ+1}) in one pass over the batch, and
:func:`normalise_efe_kernel` normalises q(k_{τ+1}) and computes G_τ of the actions in a second
(the read-out of :mod:`fgraph_models.isac.model.plan_readout` and then :func:`efe_kernel`, without
the
intermediate gathers and passes; numpy's vectorised exp and log run between the two). Both
compute G_τ by one function, :func:`_efe_agent`, so their results are the same to the bit.
The open-loop chain of the risk term enters through its linear functionals
(:class:`fgraph_models.isac.model.efe._OpenLoop`, ``docs/isac/efe.md``): only its position block is
needed.
"""

from __future__ import annotations

import numpy as np

from fgraph._numba import inline, jit

__all__ = ["efe_kernel", "log_det_arg", "normalise_efe_kernel", "readout_kernel"]


@inline
def _efe_agent(out, mean, cov, u_mean, u_cov, log_det_u, log_q_k, q_k, desired, ckm_var, Qg, R,
               log_pk, logdet_R, log_Zy, F, G, H, K, c):  # pragma: no cover - compiled
    """``out[j]`` ← G_τ (τ = t + j) of one batch element: KL[q(u) ‖ p_u] + KL[q(k) ‖ p_k] + the
    risk (the formulas of :func:`fgraph_models.isac.model.efe._efe_numpy`, term by term), the
    open-loop
    chain's position moments from its linear functionals ``F, G, H, K, c``
    (:class:`fgraph_models.isac.model.efe._OpenLoop`). ``log_det_u (T,)`` is log det P^u_τ (numpy's
    vectorised log of :func:`log_det_arg`, outside the kernel)."""
    T, nK, du = u_mean.shape[0], log_q_k.shape[1], 2
    for j in range(T):
        um, uc = u_mean[j], u_cov[j]
        lq, des, var, qk = log_q_k[j], desired[j], ckm_var[j], q_k[j]
        # control complexity KL[N(m_u, P_u) ‖ N(0, R⁻¹)]
        tr_rp = 0.0
        mrm = 0.0
        for a in range(du):
            for b in range(du):
                tr_rp += R[b, a] * uc[b, a]
                mrm += um[a] * R[a, b] * um[b]
        kl_u = 0.5 * (tr_rp + mrm - 2.0 - (logdet_R + log_det_u[j]))
        # sensing complexity KL[q(k) ‖ p_k] and E_q(k)[tr(Q_goal Σ̂^ckm(k))]
        kl_k = 0.0
        tr_qs = 0.0
        for k in range(nK):
            q = qk[k]
            if q > 0.0:
                kl_k += q * (lq[k] - log_pk[k])
            t = 0.0
            for a in range(2):
                t += var[k, a] * Qg[a, a]
            tr_qs += q * t
        # the open-loop chain at s_{τ+1}: C m and tr(Q_goal C P Cᵀ), then the risk
        x0 = 0.0
        x1 = 0.0
        tr_qp = c[j]
        for b in range(4):
            x0 += F[j, 0, b] * mean[b]
            x1 += F[j, 1, b] * mean[b]
            for a in range(4):
                tr_qp += G[j, a, b] * cov[a, b]
        for i in range(j + 1):
            lag, ui, ci = j - i, u_mean[i], u_cov[i]
            x0 += H[lag, 0, 0] * ui[0] + H[lag, 0, 1] * ui[1]
            x1 += H[lag, 1, 0] * ui[0] + H[lag, 1, 1] * ui[1]
            tr_qp += K[lag, 0, 0] * ci[0, 0] + K[lag, 0, 1] * ci[0, 1] \
                + K[lag, 1, 0] * ci[1, 0] + K[lag, 1, 1] * ci[1, 1]
        d0, d1 = x0 - des[0], x1 - des[1]
        quad = d0 * (Qg[0, 0] * d0 + Qg[0, 1] * d1) + d1 * (Qg[1, 0] * d0 + Qg[1, 1] * d1)
        out[j] = kl_u + kl_k + log_Zy + 0.5 * (quad + tr_qp + tr_qs)


def log_det_arg(u_cov: np.ndarray) -> np.ndarray:
    """det P^u of ``u_cov (..., 2, 2)`` (the argument of the log in KL[q(u) ‖ p_u]), by the
    kernels' formula P₀₀ P₁₁ − P₀₁ P₁₀ (numpy's elementwise products: the same numbers)."""
    return u_cov[..., 0, 0] * u_cov[..., 1, 1] - u_cov[..., 0, 1] * u_cov[..., 1, 0]


@jit
def efe_kernel(mean, cov, u_mean, u_cov, log_det_u, log_q_k, desired, ckm_var, q_k, Qg, R,
               log_pk, logdet_R, log_Zy, F, G, H, K, c):  # pragma: no cover - compiled
    """G_τ ``(n, T)`` of every batch element (:func:`_efe_agent`); each input is ``(n or 1,
    *core)`` in the layout of :func:`fgraph.kernels.flat` (1: shared by the batch)."""
    n = max(mean.shape[0], cov.shape[0], u_mean.shape[0], u_cov.shape[0], log_q_k.shape[0],
            desired.shape[0], ckm_var.shape[0])
    s_m, s_p, s_um, s_uc = mean.shape[0] > 1, cov.shape[0] > 1, u_mean.shape[0] > 1, \
        u_cov.shape[0] > 1
    s_q, s_d, s_v = log_q_k.shape[0] > 1, desired.shape[0] > 1, ckm_var.shape[0] > 1
    out = np.empty((n, u_mean.shape[1]))
    for i in range(n):
        _efe_agent(out[i], mean[i * s_m], cov[i * s_p], u_mean[i * s_um], u_cov[i * s_uc],
                   log_det_u[i * s_uc], log_q_k[i * s_q], q_k[i * s_q], desired[i * s_d],
                   ckm_var[i * s_v], Qg, R, log_pk, logdet_R, log_Zy, F, G, H, K, c)
    return out


@jit
def readout_kernel(table, prec_cols, u_cols, k_cols, prior_prec, log_p_cols, prior_log_p
                   ):  # pragma: no cover - compiled
    """A plan's read-out from a fused run's ``table (n, width)``, in one pass over the batch:
    the precision Λ_τ of the transition's message ⑩ toward u_τ (columns ``prec_cols (T, 4)``,
    row-major 2 × 2), u*_τ (``u_cols (T, 2)``), the index of k*_{τ+1} (``k_cols (T,)``) and the
    evidence's log weights toward k_{τ+1} (``log_p_cols (T, |K|)``).

    Returns u*_τ ``(n, T, 2)``; P^u_τ = (Λ_τ + R_goal)⁻¹ ``(n, T, 2, 2)`` (``prior_prec (T, 2,
    2)`` = R_goal; the 2 × 2 inverse in closed form, as
    :func:`fgraph_models.isac.model.plan_readout._control_covariance`) and det P^u_τ ``(n, T)``;
    the indices
    of k*_{τ+1} ``(n, T)``; and log μ⑧ + log p_k minus its maximum over K ``(n, T, |K|)``
    (``prior_log_p (T, |K|)``; the unnormalised log q(k_{τ+1}), shifted for a stable exp).
    """
    n, T, nK = table.shape[0], prec_cols.shape[0], log_p_cols.shape[1]
    u, u_cov = np.empty((n, T, 2)), np.empty((n, T, 2, 2))
    det_u, k_index = np.empty((n, T)), np.empty((n, T), dtype=np.int64)
    shifted = np.empty((n, T, nK))
    for i in range(n):
        for j in range(T):
            cols, Rj = prec_cols[j], prior_prec[j]
            a = table[i, cols[0]] + Rj[0, 0]
            b = 0.5 * ((table[i, cols[1]] + Rj[0, 1]) + (table[i, cols[2]] + Rj[1, 0]))
            d = table[i, cols[3]] + Rj[1, 1]
            r = 1.0 / (a * d - b * b)
            c00, c11, c01 = d * r, a * r, -b * r
            u_cov[i, j, 0, 0] = c00
            u_cov[i, j, 1, 1] = c11
            u_cov[i, j, 0, 1] = u_cov[i, j, 1, 0] = c01
            det_u[i, j] = c00 * c11 - c01 * c01
            u[i, j, 0] = table[i, u_cols[j, 0]]
            u[i, j, 1] = table[i, u_cols[j, 1]]
            k_index[i, j] = np.int64(table[i, k_cols[j]])
            top = table[i, log_p_cols[j, 0]] + prior_log_p[j, 0]
            for k in range(1, nK):
                top = max(top, table[i, log_p_cols[j, k]] + prior_log_p[j, k])
            for k in range(nK):
                shifted[i, j, k] = (table[i, log_p_cols[j, k]] + prior_log_p[j, k]) - top
    return u, u_cov, det_u, k_index, shifted


@jit
def normalise_efe_kernel(u, u_cov, log_det_u, log_q, q, log_total, total, mean, cov, desired,
                         ckm_var, Qg, R, log_pk, logdet_R, log_Zy, F, G, H, K, c
                         ):  # pragma: no cover - compiled
    """q(k_{τ+1}) and log q(k_{τ+1}) normalised in place (``log_q``/``q`` the shifted log
    weights of :func:`readout_kernel` and their exp, ``log_total``/``total`` their row sums
    and its log), then G_τ ``(n, T)`` of the actions (:func:`_efe_agent`). ``mean, cov,
    desired, ckm_var`` are ``(n or 1, *core)`` as in :func:`efe_kernel`."""
    n, T, nK = log_q.shape
    s_m, s_p, s_d, s_v = mean.shape[0] > 1, cov.shape[0] > 1, desired.shape[0] > 1, \
        ckm_var.shape[0] > 1
    efe = np.empty((n, T))
    for i in range(n):
        for j in range(T):
            for k in range(nK):
                log_q[i, j, k] -= log_total[i, j]
                q[i, j, k] /= total[i, j]
        _efe_agent(efe[i], mean[i * s_m], cov[i * s_p], u[i], u_cov[i], log_det_u[i], log_q[i],
                   q[i], desired[i * s_d], ckm_var[i * s_v], Qg, R, log_pk, logdet_R, log_Zy,
                   F, G, H, K, c)
    return efe
