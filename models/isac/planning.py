"""The planning stage (Sec. IV-B): ``plan`` and its result ``Plan``.

``plan`` runs the backward pass (messages ①–⑩ of Fig. 3(a): the moment-matched observation
message ⑤ over K, ⑦ = ⑤ × ⑥, ⑩ through the transition and the control prior) and then the
forward pass (Fig. 3(b), (c): q(u_τ) and u*_τ = m^u_τ, then eqs. ``P_fuse``/``m_fuse``, V_k,
q(k_{τ+1}) ∝ p_k μ⑧ and k*_{τ+1} = argmax). Only the first actions (u*_t, k*_{t+1}) are
executed (receding horizon); the rest is returned for inspection.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, partial

import numpy as np

from fgraph import kernels, multiply
from fgraph.gaussian import as_canonical, as_moment

from .config import IsacConfig
from .efe import efe_unchecked
from .graph import planning_program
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
    ckm_var: np.ndarray  #: Σ̂^ckm(k) diagonals the plan used, ``(..., T, |K|, 2)``
    support: np.ndarray  #: K, ``(|K|,)``
    _states: object = field(default=None, repr=False, compare=False)
    _backward: object = field(default=None, repr=False, compare=False)

    # ---- inspection quantities, read from the engine's messages on first access ----------
    @cached_property
    def _state_values(self) -> dict:
        return self._states()

    @cached_property
    def _tot(self) -> tuple[np.ndarray, np.ndarray]:
        return self._backward()

    @property
    def bw_precision(self) -> np.ndarray:
        """Message ⑩ (⑥) at s_τ, τ = t … t+T, precision, ``(..., T+1, 4, 4)``."""
        return self._state_values["bw_precision"]

    @property
    def bw_eta(self) -> np.ndarray:
        """Message ⑩ (⑥) at s_τ, precision-weighted mean, ``(..., T+1, 4)``."""
        return self._state_values["bw_eta"]

    @property
    def forward_mean(self) -> np.ndarray:
        """Forward belief ⑧ q(s_τ), τ = t … t+T, mean ``(..., T+1, 4)``."""
        return self._state_values["forward_mean"]

    @property
    def forward_cov(self) -> np.ndarray:
        """Forward belief ⑧ q(s_τ), covariance ``(..., T+1, 4, 4)``."""
        return self._state_values["forward_cov"]

    @property
    def fuse_mean(self) -> np.ndarray:
        """m^fuse_{τ+1} (eq. ``m_fuse``), ``(..., T, 4)``."""
        return self._state_values["fuse_mean"]

    @property
    def fuse_cov(self) -> np.ndarray:
        """P^fuse_{τ+1} (eq. ``P_fuse``), ``(..., T, 4, 4)``."""
        return self._state_values["fuse_cov"]

    @property
    def predicted_positions(self) -> np.ndarray:
        """C ŝ^pred_{τ+1} = C (A m^f_τ + B u*_τ), ``(..., T, 2)``."""
        return self._state_values["predicted_positions"]

    @property
    def tot_precision(self) -> np.ndarray:
        """Message ⑦ at s_{τ+1} (⑤ × ⑥ of the backward pass), precision, ``(..., T, 4, 4)``."""
        return self._tot[1]

    @property
    def tot_eta(self) -> np.ndarray:
        """Message ⑦ at s_{τ+1}, precision-weighted mean, ``(..., T, 4)``."""
        return self._tot[0]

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
    flat_pos = np.repeat(positions.reshape(-1, 2), nK, axis=0)  # each position, |K| times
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
    Runs :func:`models.isac.graph.planning_schedule` (backward pass, then the forward pass with
    ``Decide(u_τ)`` and ``Decide(k_{τ+1})``) on the planning graph, compiled once per
    (config, T) and run by fgraph's engine with this call's belief, desired positions and CKM
    tables as parameters. Every number comes from the factors' sum-product rules.
    """
    mean, cov = check_belief(mean, cov)
    desired = _check_desired(desired, mean.shape[:-1])
    T = desired.shape[-2]
    program = planning_program(config, T)
    var = query_ckm(ckm, desired, config)  # (..., T, |K|, 2), one call
    result = program.run(_updates(mean, cov, desired, var), check=False)
    if config.ckm_at == "predicted":  # option: re-plan with the CKM at the predicted positions
        var = query_ckm(ckm, _predicted_positions(result, T, _batch(mean, var)), config)
        result = program.run(_updates(mean, cov, desired, var), check=False)
    batch = _batch(mean, var)
    out = _extract_actions(result, T, batch)
    var_b = np.broadcast_to(var, (*batch, *var.shape[-3:]))
    desired_b = np.broadcast_to(desired, batch + desired.shape[-2:])
    steps = efe_unchecked(np.broadcast_to(mean, (*batch, 4)),
                          np.broadcast_to(cov, (*batch, 4, 4)), out["u_horizon"], out["u_cov"],
                          out["log_q_k_horizon"], desired_b, var_b, config, out.pop("q_k"))
    return Plan(
        u=out["u_horizon"][..., 0, :], k=out["k_horizon"][..., 0],
        log_q_k=out["log_q_k_horizon"][..., 0, :], efe=steps.sum(axis=-1), efe_steps=steps,
        ckm_var=var_b, support=config.K(),
        _states=partial(_extract_states, result, T, batch),
        _backward=partial(_backward_totals, program, result, var), **out)


def _updates(mean, cov, desired, var) -> dict:
    """Per-call factor parameters: the belief, the desired positions, the CKM tables."""
    T = desired.shape[-2]
    # Σ̂^ckm(k) = diag(σ_x², σ_y²): the observation factors take the diagonals, laid out
    # (T, ..., |K|, 2), the horizon axis first, so that each step's is one contiguous block
    tables = np.ascontiguousarray(np.moveaxis(var, -3, 0)) if var.ndim > 3 else var
    desired_t = np.ascontiguousarray(np.moveaxis(desired, -2, 0)) if desired.ndim > 2 else desired
    updates = {"belief": {"mean": mean, "cov": cov}}
    for j in range(1, T + 1):
        updates[f"observation{j}"] = {"covariance": tables[j - 1]}
        updates[f"prior_y{j}"] = {"mean": desired_t[j - 1]}
    return updates


def _batch(mean: np.ndarray, var: np.ndarray) -> tuple[int, ...]:
    """The plan's batch: the belief's batch broadcast with the desired window's (``var``)."""
    return np.broadcast_shapes(mean.shape[:-1], var.shape[:-3])


def _moment(batch, *msgs):
    g = as_moment(multiply(list(msgs)))
    return (np.broadcast_to(g.mean, (*batch, g.mean.shape[-1])),
            np.broadcast_to(g.cov, (*batch, *g.cov.shape[-2:])))


def _canonical(batch, *msgs):
    g = as_canonical(multiply(list(msgs)))
    return (np.broadcast_to(g.eta, (*batch, g.eta.shape[-1])),
            np.broadcast_to(g.prec, (*batch, *g.prec.shape[-2:])))


def _stacked(values: list[np.ndarray], batch: tuple, core: tuple) -> np.ndarray:
    """``values`` (each ``(..., *core)``) stacked along a horizon axis after the batch."""
    shape = (*batch, *core)
    if any(v.shape != shape for v in values):
        values = [np.broadcast_to(v, shape) for v in values]
    if not batch:
        return np.array(values)  # one C-level copy (np.stack costs ~4× more on small arrays)
    return np.stack(values, axis=len(batch))


def _extract_actions(result, T: int, batch: tuple) -> dict:
    """The decisions and the action posteriors q(u_τ), q(k_{τ+1}), from the engine's run.

    q(u_τ) is the product of the control prior ⑨ and the transition's message ⑩ (both in
    canonical form: precisions add), q(k_{τ+1}) the product of p_k and the evidence ⑧; the
    products are taken for all τ at once (stacked over the horizon). The decisions are the
    clamps the engine's ``Decide`` steps left on u_τ and k_{τ+1}.
    """
    msg, clamp = result.message, result.clamp
    prior_prec, prior_log_p, labels = _static_priors(result, T)
    prec = _stacked([msg(f"transition{j}", f"u{j}").prec for j in range(T)], batch, (2, 2))
    u_cov = _control_covariance(prec, prior_prec)
    log_q = _stacked([msg(f"observation{j}", f"k{j}").log_p for j in range(1, T + 1)], batch,
                     (len(labels),))
    log_q, q = _log_normalized(log_q, prior_log_p)  # finite, as p_k and the evidence
    u = _stacked([clamp(f"u{j}").mean for j in range(T)], batch, (2,))
    k_index = _stacked([clamp(f"k{j}").index for j in range(1, T + 1)], batch, ())
    return {"u_horizon": u, "u_cov": u_cov, "k_horizon": labels[k_index],
            "log_q_k_horizon": log_q, "q_k": q}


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
    if log_p.size >= 512 and kernels.ENABLED:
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
    if log_p.size < 512:  # a few agents: numpy's reductions beat |K| passes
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


def _predicted_positions(result, T: int, batch: tuple) -> np.ndarray:
    """C ŝ^pred_{τ+1}: the means of the transitions' forward messages (predictions under u*)."""
    pred = [as_moment(result.message(f"transition{j - 1}", f"s{j}")).mean[..., :2]
            for j in range(1, T + 1)]
    return np.stack([np.broadcast_to(p, (*batch, 2)) for p in pred], -2)


def _extract_states(result, T: int, batch: tuple) -> dict:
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
            "predicted_positions": _predicted_positions(result, T, batch)}


def _backward_totals(program, result, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
