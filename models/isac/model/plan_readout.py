"""Reading a plan out of the engine's run (Sec. IV-B): the decisions and the action posteriors
q(u_τ), q(k_{τ+1}) stacked over the horizon, and, lazily, the forward, fused and backward
messages that :class:`fgraph_models.isac.model.planning.Plan` exposes for inspection.

Everything here reads messages that the planning schedule's sum-product rules computed; the
small compiled passes (2 × 2 inverses of q(u), the normalisation of log q(k) over |K|) only
replace numpy sequences that are slow on short trailing axes.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from fgraph import kernels, multiply
from fgraph.fusion import FusedResult
from fgraph.gaussian import as_canonical, as_moment
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.efe import _constants, _open_loop
from fgraph_models.isac.model.efe_kernels import normalise_efe_kernel, readout_kernel

__all__ = ["backward_totals", "extract_actions", "extract_actions_with_efe", "extract_states",
           "predicted_positions"]


def _moment(batch, *msgs):
    g = as_moment(multiply(list(msgs)))
    return (np.broadcast_to(g.mean, (*batch, g.mean.shape[-1])),
            np.broadcast_to(g.cov, (*batch, *g.cov.shape[-2:])))


def _canonical(batch, *msgs):
    g = as_canonical(multiply(list(msgs)))
    return (np.broadcast_to(g.eta, (*batch, g.eta.shape[-1])),
            np.broadcast_to(g.prec, (*batch, *g.prec.shape[-2:])))


def extract_actions(result, T: int, batch: tuple) -> dict:
    """The decisions and the action posteriors q(u_τ), q(k_{τ+1}), from the engine's run.

    q(u_τ) is the product of the control prior ⑨ and the transition's message ⑩ (both in
    canonical form: precisions add), q(k_{τ+1}) the product of p_k and the evidence ⑧; the
    products are taken for all τ at once (stacked over the horizon). The decisions are the
    clamps the engine's ``Decide`` steps left on u_τ and k_{τ+1}.
    """
    prior_prec, prior_log_p, labels = _static_priors(result, T)
    items = _action_items(T)
    prec = _batched(result.stacked(items[0], "prec"), batch, 3)
    u_cov = _control_covariance(prec, prior_prec)
    log_q = _batched(result.stacked(items[1], "log_p"), batch, 2)
    log_q, q = _log_normalized(log_q, prior_log_p)  # finite, as p_k and the evidence
    u = _batched(result.stacked(items[2], "mean"), batch, 2)
    k_index = _batched(result.stacked(items[3], "index"), batch, 1)
    return {"u_horizon": u, "u_cov": u_cov, "k_horizon": labels[k_index],
            "log_q_k_horizon": log_q, "q_k": q}


def extract_actions_with_efe(result, T: int, batch: tuple, mean: np.ndarray, cov: np.ndarray,
                             desired: np.ndarray, var: np.ndarray, config: IsacConfig
                             ) -> tuple[dict, np.ndarray] | None:
    """:func:`extract_actions` and the EFE of the actions
    (:func:`fgraph_models.isac.model.efe.efe_steps`)
    in one compiled pass over the kept columns of a fused run (:meth:`FusedResult.columns`),
    the same numbers to the bit: no gathered copies of the messages, no pass per quantity.

    ``mean (..., 4)``, ``cov (..., 4, 4)``, ``desired (..., T, 2)`` and ``var (..., T, |K|, 2)``
    broadcast against ``batch``. Returns ``(actions, efe_steps)``, or ``None`` where this path
    does not apply (the engine ran, the kernels are off, a message was not kept, or a batch of a
    few agents: :func:`_log_normalized` normalises those with numpy's reductions)."""
    if not (kernels.ENABLED and isinstance(result, FusedResult) and result.batch == batch):
        return None
    n, nK = math.prod(batch), len(config.subcarriers)
    if n * T * nK < _KERNEL_MIN_SIZE:
        return None
    items = _action_items(T)
    cols = [result.columns(it, field) for it, field in zip(items, ("prec", "log_p", "mean",
                                                                   "index"), strict=True)]
    if any(c is None for c in cols):
        return None
    prec_cols, log_p_cols, u_cols, k_cols = cols
    prior_prec, prior_log_p, labels = _static_priors(result, T)
    u, u_cov, det_u, k_index, log_q = readout_kernel(
        result.table, prec_cols, u_cols, k_cols[:, 0], kernels.plain(prior_prec), log_p_cols,
        kernels.plain(prior_log_p))
    q = np.exp(log_q)  # numpy's exp and log are vectorised; numba's are not
    total = _row_sum(q.reshape(-1, nK)).reshape(q.shape[:2])
    log_total, log_det_u = np.log(total), np.log(det_u)
    c = _constants(config)
    shared = [kernels.flat(a, core, batch) for a, core in ((mean, 1), (cov, 2), (desired, 2),
                                                           (var, 3))]
    steps = normalise_efe_kernel(u, u_cov, log_det_u, log_q, q, log_total, total, *shared,
                                 c.Qg, c.R, c.log_pk, c.logdet_R, c.log_Zy,
                                 *_open_loop(config, T))
    actions = {"u_horizon": u.reshape(*batch, T, 2), "u_cov": u_cov.reshape(*batch, T, 2, 2),
               "k_horizon": labels[k_index.reshape(*batch, T)],
               "log_q_k_horizon": log_q.reshape(*batch, T, nK), "q_k": q.reshape(*batch, T, nK)}
    return actions, steps.reshape(*batch, T)


#: the size (agents × T × |K|) from which q(k) is normalised by compiled passes
_KERNEL_MIN_SIZE = 512


@lru_cache(maxsize=32)
def _action_items(T: int) -> tuple[list, list, list, list]:
    """The messages and clamps :func:`extract_actions` stacks over the horizon."""
    return ([(f"transition{j}", f"u{j}") for j in range(T)],
            [(f"observation{j}", f"k{j}") for j in range(1, T + 1)],
            [f"u{j}" for j in range(T)], [f"k{j}" for j in range(1, T + 1)])


def _batched(a: np.ndarray, batch: tuple, core: int) -> np.ndarray:
    """``a`` broadcast to the plan's batch (its messages may share a smaller one)."""
    shape = (*batch, *a.shape[a.ndim - core:])
    return a if a.shape == shape else np.broadcast_to(a, shape)


def _control_covariance(prec: np.ndarray, prior_prec: np.ndarray) -> np.ndarray:
    """P^u_τ = (Λ_τ + R_goal)⁻¹ for the transitions' precisions ``prec (..., T, 2, 2)`` and the
    control priors' ``prior_prec (T, 2, 2)``, the 2 × 2 inverse in closed form (q(u) is
    proper: R_goal ≻ 0); one compiled pass with the kernels."""
    if kernels.ENABLED:
        flat = kernels.plain(prec.reshape(-1, *prec.shape[-3:]))
        return _control_covariance_kernel(flat, kernels.plain(prior_prec)).reshape(prec.shape)
    prec = prec + prior_prec
    a, b, d = prec[..., 0, 0], 0.5 * (prec[..., 0, 1] + prec[..., 1, 0]), prec[..., 1, 1]
    r = 1.0 / (a * d - b * b)
    u_cov = np.empty(prec.shape)
    u_cov[..., 0, 0], u_cov[..., 1, 1] = d * r, a * r
    u_cov[..., 0, 1] = u_cov[..., 1, 0] = -b * r
    return u_cov


@kernels.jit
def _control_covariance_kernel(prec, prior):  # pragma: no cover - compiled
    out = np.empty(prec.shape)
    for i in range(prec.shape[0]):
        for j in range(prec.shape[1]):
            P, R = prec[i, j], prior[j]
            a = P[0, 0] + R[0, 0]
            b = 0.5 * ((P[0, 1] + R[0, 1]) + (P[1, 0] + R[1, 0]))
            d = P[1, 1] + R[1, 1]
            r = 1.0 / (a * d - b * b)
            out[i, j, 0, 0] = d * r
            out[i, j, 1, 1] = a * r
            out[i, j, 0, 1] = out[i, j, 1, 0] = -b * r
    return out


def _log_normalized(log_p: np.ndarray, prior: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``log_p' − logsumexp(log_p')`` over the last (short) axis, ``log_p' = log_p + prior``
    (``log_p (..., T, K)``, ``prior (T, K)``), for finite values, and the probabilities. The
    max and the sum run over the |K| columns (numpy's reductions over a short last axis are
    ~10× slower than |K| elementwise passes over the batch)."""
    if log_p.size >= _KERNEL_MIN_SIZE and kernels.ENABLED:
        # the prior added and the row maxima subtracted in one compiled pass, the exp and log
        # vectorised by numpy, then the row sums and the normalisation compiled
        shape = log_p.shape
        rows = kernels.plain(log_p.reshape(-1, *shape[-2:]))
        prior = np.zeros(shape[-2:]) if prior is None else kernels.plain(prior)
        shifted = _shifted_rows(rows, prior).reshape(-1, shape[-1])
        e = np.exp(shifted)
        total = _row_sum(e)
        _normalise_rows(shifted, e, np.log(total), total)
        return shifted.reshape(shape), e.reshape(shape)
    if prior is not None:
        log_p = log_p + prior
    if log_p.size < _KERNEL_MIN_SIZE:  # a few agents: numpy's reductions beat |K| passes
        shifted = log_p - log_p.max(axis=-1, keepdims=True)
        e = np.exp(shifted)
        total = e.sum(axis=-1, keepdims=True)
        shifted -= np.log(total)
        e /= total
        return shifted, e
    top = log_p[..., 0].copy()
    for k in range(1, log_p.shape[-1]):
        np.maximum(top, log_p[..., k], out=top)
    shifted = log_p - top[..., None]
    e = np.exp(shifted)
    total = e[..., 0].copy()
    for k in range(1, e.shape[-1]):
        total += e[..., k]
    shifted -= np.log(total)[..., None]
    e /= total[..., None]
    return shifted, e


@kernels.jit
def _shifted_rows(log_p, prior):  # pragma: no cover - compiled
    """(log_p + prior) minus its maximum over the last axis; ``log_p (m, T, K)``."""
    m, T, K = log_p.shape
    out = np.empty(log_p.shape)
    for i in range(m):
        for j in range(T):
            top = log_p[i, j, 0] + prior[j, 0]
            for k in range(1, K):
                top = max(top, log_p[i, j, k] + prior[j, k])
            for k in range(K):
                out[i, j, k] = (log_p[i, j, k] + prior[j, k]) - top
    return out


@kernels.jit
def _row_sum(a):  # pragma: no cover - compiled
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        t = a[i, 0]
        for k in range(1, a.shape[1]):
            t += a[i, k]
        out[i] = t
    return out


@kernels.jit
def _normalise_rows(shifted, e, log_total, total):  # pragma: no cover - compiled
    """shifted −= log Σ, e /= Σ, row by row, in place."""
    for i in range(shifted.shape[0]):
        for k in range(shifted.shape[1]):
            shifted[i, k] -= log_total[i]
            e[i, k] /= total[i]


def _static_priors(result, T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The goal priors' parameters as the engine's messages carry them, stacked over the
    horizon: R_goal ``(T, 2, 2)`` (control priors ⑨), log p_k ``(T, |K|)`` and the labels of K.
    They are static parameters of the compiled program, so they are read once per program."""
    first = result.message("prior_u0", "u0")
    cached = _STATIC_PRIORS.get(id(first))
    if cached is None or cached[0] is not first:
        prec = np.stack([as_canonical(result.message(f"prior_u{j}", f"u{j}")).prec
                         for j in range(T)])
        pk = [result.message(f"prior_k{j}", f"k{j}") for j in range(1, T + 1)]
        log_p = np.stack([m.log_p for m in pk])
        labels = np.asarray(pk[0].support.labels, dtype=np.int64)
        for arr in (prec, log_p, labels):
            arr.flags.writeable = False
        # the entry keeps `first` alive, so its id cannot be reused by another message
        cached = _STATIC_PRIORS[id(first)] = (first, prec, log_p, labels)
    return cached[1:]


_STATIC_PRIORS: dict[int, tuple] = {}


def predicted_positions(result, T: int, batch: tuple) -> np.ndarray:
    """C ŝ^pred_{τ+1}: the means of the transitions' forward messages (predictions under u*)."""
    pred = [as_moment(result.message(f"transition{j - 1}", f"s{j}")).mean[..., :2]
            for j in range(1, T + 1)]
    return np.stack([np.broadcast_to(p, (*batch, 2)) for p in pred], -2)


def extract_states(result, T: int, batch: tuple) -> dict:
    """Forward beliefs, fused beliefs and backward messages, from the engine's messages."""
    msg = result.message
    fm, fP = zip(*([_moment(batch, msg("belief", "s0"))]
                   + [_moment(batch, msg(f"transition{j - 1}", f"s{j}"),
                              msg(f"observation{j}", f"s{j}")) for j in range(1, T + 1)]))
    future = [msg(f"transition{j}", f"s{j}") for j in range(1, T)] + [msg("terminal", f"s{T}")]
    fum, fuP = zip(*(_moment(batch, msg(f"transition{j - 1}", f"s{j}"), future[j - 1])
                     for j in range(1, T + 1)))
    bw_eta, bw_prec = zip(*[_canonical(batch, msg(f"transition{j}", f"s{j}")) for j in range(T)]
                          + [_canonical(batch, msg("terminal", f"s{T}"))])
    return {"bw_precision": np.stack(bw_prec, -3), "bw_eta": np.stack(bw_eta, -2),
            "forward_mean": np.stack(fm, -2), "forward_cov": np.stack(fP, -3),
            "fuse_mean": np.stack(fum, -2), "fuse_cov": np.stack(fuP, -3),
            "predicted_positions": predicted_positions(result, T, batch)}


def backward_totals(program, result, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Message ⑦ at s_{τ+1}: the backward observation message ⑤ (the observation factor's rule
    toward s on the goal priors' messages, as the backward pass ran it; the forward pass later
    overwrote it with the message under k*) times ⑥. For inspection only (lazy)."""
    T = var.shape[-3]
    msg = result.message
    future = [msg(f"transition{j}", f"s{j}") for j in range(1, T)] + [msg("terminal", f"s{T}")]
    batch = result.belief("s0").mean.shape[:-1]
    etas, precs = [], []
    for j in range(1, T + 1):
        factor = program.graph.factor(f"observation{j}")
        prepared = factor.with_params(covariance=var[..., j - 1, :, :])
        five = factor.rules()["x"].fn(prepared, msg(f"prior_y{j}", f"y{j}"),
                                      msg(f"prior_k{j}", f"k{j}"), collapse=True)
        tot = as_canonical(multiply([five, future[j - 1]]))
        b = np.broadcast_shapes(batch, tot.eta.shape[:-1], var.shape[:-3])
        etas.append(np.broadcast_to(tot.eta, (*b, 4)))
        precs.append(np.broadcast_to(tot.prec, (*b, 4, 4)))
    return np.stack(etas, -2), np.stack(precs, -3)
