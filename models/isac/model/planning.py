"""The planning stage (Sec. IV-B): ``plan`` and its result ``Plan``.

``plan`` runs the backward pass (messages ①–⑩ of Fig. 3(a): the moment-matched observation
message ⑤ over K, ⑦ = ⑤ × ⑥, ⑩ through the transition and the control prior) and then the
forward pass (Fig. 3(b), (c): q(u_τ) and u*_τ = m^u_τ, then eqs. ``P_fuse``/``m_fuse``, V_k,
q(k_{τ+1}) ∝ p_k μ⑧ and k*_{τ+1} = argmax). Only the first actions (u*_t, k*_{t+1}) are
executed (receding horizon); the rest is returned for inspection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from fgraph import Result, kernels
from fgraph.fusion import FusedProgram, FusionError
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.efe import efe_unchecked
from fgraph_models.isac.model.graph import planning_program
from fgraph_models.isac.model.inference import check_belief
from fgraph_models.isac.model.plan_readout import (
    _batched,
    backward_totals,
    extract_actions,
    extract_actions_with_efe,
    extract_states,
    predicted_positions,
)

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
    pass with
    ``Decide(u_τ)`` and ``Decide(k_{τ+1})``) on the planning graph, compiled once per
    (config, T) and run by fgraph's engine with this call's belief, desired positions and CKM
    tables as parameters. Every number comes from the factors' sum-product rules.
    """
    mean, cov = check_belief(mean, cov)
    desired = _check_desired(desired, mean.shape[:-1])
    T = desired.shape[-2]
    program = planning_program(config, T)
    var = query_ckm(ckm, desired, config)  # (..., T, |K|, 2), one call
    batch = _batch(mean, var)
    updates = _updates(mean, cov, desired, var)
    result = _run(program, config, T, updates, batch)
    if config.ckm_at == "predicted":  # option: re-plan with the CKM at the predicted positions
        var = query_ckm(ckm, predicted_positions(result, T, batch), config)
        updates = _updates(mean, cov, desired, var)
        result = _run(program, config, T, updates, batch)
    engine_result = _EngineResult(program, updates, result)
    var_b = _batched(var, batch, 3)
    fast = extract_actions_with_efe(result, T, batch, mean, cov, desired, var, config)
    if fast is not None:  # one compiled pass over the fused run's kept columns
        out, steps = fast
        out.pop("q_k")
    else:
        out = extract_actions(result, T, batch)
        steps = efe_unchecked(_batched(mean, batch, 1), _batched(cov, batch, 2),
                              out["u_horizon"], out["u_cov"], out["log_q_k_horizon"],
                              _batched(desired, batch, 2), var_b, config, out.pop("q_k"))
    return Plan(
        u=out["u_horizon"][..., 0, :], k=out["k_horizon"][..., 0],
        log_q_k=out["log_q_k_horizon"][..., 0, :], efe=steps.sum(axis=-1), efe_steps=steps,
        ckm_var=var_b, support=config.K(),
        _states=lambda: extract_states(engine_result(), T, batch),
        _backward=lambda: backward_totals(program, engine_result(), var), **out)


#: the largest batch that plans on the fused program (:mod:`fgraph.fusion`; its lane form,
#: :mod:`fgraph.fusion_vm_lanes`, for batches of 4 or more); ``None``: every batch, the
#: default (the fused program is faster than the engine at every batch size that
#: ``benchmarks/bench_plan.py`` measures); 0: every plan runs the engine
FUSED_MAX_BATCH: int | None = None

_FUSED: dict[tuple, FusedProgram | None] = {}


def fused_program(config: IsacConfig, T: int, updates: dict) -> FusedProgram | None:
    """The planning program lowered to one compiled pass (:class:`fgraph.FusedProgram`),
    cached per (config, T); ``updates`` are a call's engine updates (they show the messages'
    forms). ``None`` where the schedule has no fused lowering (or numba is off)."""
    key = (config, T)
    if key not in _FUSED:
        if len(_FUSED) >= 64:
            _FUSED.clear()
        keep = [(f"transition{j}", f"u{j}") for j in range(T)]
        keep += [(f"observation{j}", f"k{j}") for j in range(1, T + 1)]
        if config.ckm_at == "predicted":
            keep += [(f"transition{j - 1}", f"s{j}") for j in range(1, T + 1)]
        try:
            _FUSED[key] = FusedProgram(planning_program(config, T), updates, keep) \
                if kernels.ENABLED else None
        except FusionError:
            _FUSED[key] = None
    return _FUSED[key]


def _run(program, config: IsacConfig, T: int, updates: dict, batch: tuple):
    """The planning schedule run on ``updates``: by the fused program for batches up to
    :data:`FUSED_MAX_BATCH` (the engine where it returns ``None``: another parameter layout,
    or a matrix that is not positive definite, which the engine's rules then name)."""
    if kernels.ENABLED and (FUSED_MAX_BATCH is None or math.prod(batch) <= FUSED_MAX_BATCH):
        fused = fused_program(config, T, updates)
        if fused is not None:
            result = fused.run(updates)
            if result is not None:
                return result
    return program.run(updates, check=False)


class _EngineResult:
    """The engine's :class:`fgraph.Result` of a plan's run, computed on first use when the plan
    ran on the fused program (which keeps only the messages the plan reads): the inspection
    quantities of :class:`Plan` read every message."""

    def __init__(self, program, updates: dict, result) -> None:
        self._program, self._updates = program, updates
        self._result = result if isinstance(result, Result) else None

    def __call__(self):
        if self._result is None:
            self._result = self._program.run(self._updates, check=False)
        return self._result


def _updates(mean, cov, desired, var) -> dict:
    """Per-call factor parameters: the belief, the desired positions, the CKM tables."""
    T = desired.shape[-2]
    # Σ̂^ckm(k) = diag(σ_x², σ_y²): the observation factors take the diagonals, (..., |K|, 2)
    # per step (views into the CKM's answer, copied once into the fused program's block)
    updates = {"belief": {"mean": mean, "cov": cov}}
    for j in range(1, T + 1):
        updates[f"observation{j}"] = {"covariance": var[..., j - 1, :, :]}
        updates[f"prior_y{j}"] = {"mean": desired[..., j - 1, :]}
    return updates


def _batch(mean: np.ndarray, var: np.ndarray) -> tuple[int, ...]:
    """The plan's batch: the belief's batch broadcast with the desired window's (``var``)."""
    return np.broadcast_shapes(mean.shape[:-1], var.shape[:-3])
