"""Expected free energy of categorical observations, term by term.

The model is pymdp's: hidden-state factors f = 1..F with marginal beliefs q(s_f), an
observation model per modality m, ``A[m][o, s_1, ..., s_F] = p(o_m = o | s)``, transitions per
factor ``B[f][s', s, u] = p(s_f' = s' | s_f = s, u_f = u)`` and log-preferences ``C[m]`` of
shape ``(o_m,)`` (or ``(T, o_m)``, one row per planning step). The predictive is factorised as
in pymdp: ``q(s | pi) = prod_f q(s_f | pi)`` and ``q(o_m | pi) = sum_s A[m][:, s] q(s | pi)``.

Per planning step, with ``ln C~_m`` the log-preference used (``preferences="raw"``: ``C_m``
itself, pymdp 1.x; ``"softmax"``: ``log softmax(C_m)``, pymdp's numpy API):

- utility      ``U = sum_m sum_o q(o_m) ln C~_m(o)``
- ambiguity    ``H = sum_m E_q(s)[ H[p(o_m | s)] ]``
- information gain, ``info_gain="per_modality"`` (pymdp 1.x):
  ``I = sum_m ( H[q(o_m)] - E_q(s) H[p(o_m | s)] )``;
  ``info_gain="joint"`` (pymdp's numpy API, ``spm_MDP_G``): the mutual information between s
  and the joint of all modalities, ``I = H[q(o_1, ..., o_M)] - E_q(s) H[p(o_1..o_M | s)]``.
- risk         ``R = -U - (H[q(o)] of the same kind)``: with softmaxed preferences this is
  ``KL[q(o) || softmax C]`` (per modality summed, or of the joint); with raw preferences it is
  that KL shifted by the constant ``sum_m logsumexp C_m``.
- EFE          ``G = R + H = -U - I``.

``numerics="exact"`` uses ``0 log 0 = 0`` and no added constants. ``numerics="pymdp"``
reproduces the peer's constants: with ``per_modality`` pymdp 1.x's (every logarithm's
argument clipped below at float64 eps), with ``joint`` the numpy API's (``log(x + 1e-16)``,
joint states with ``q(s) <= e^-16`` skipped in ``spm_MDP_G``, ``log(p + e^-16)`` inside it).

Every function takes beliefs with leading batch dimensions (agents, policies, ...), which
broadcast against each other; the model arrays (A, B, C) are shared by the batch.
"""

from __future__ import annotations

import string
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (64-bit mode)

__all__ = [
    "INFO_GAIN",
    "NUMERICS",
    "PREFERENCES",
    "PYMDP_LEGACY_EPS",
    "PYMDP_LEGACY_STATE_FLOOR",
    "PYMDP_MINVAL",
    "EFETerms",
    "categorical_efe",
    "check_options",
    "policy_efe",
    "predict_observations",
    "predict_states",
    "rollout",
]

INFO_GAIN = ("per_modality", "joint")
PREFERENCES = ("raw", "softmax")
NUMERICS = ("exact", "pymdp")
#: pymdp 1.x clips the argument of every logarithm below at this value (``maths.MINVAL``).
PYMDP_MINVAL = float(np.finfo(np.float64).eps)
#: pymdp's numpy API adds this inside its logarithms (``spm_log_single``).
PYMDP_LEGACY_EPS = 1e-16
#: pymdp's numpy API skips joint states at or below this probability in ``spm_MDP_G``.
PYMDP_LEGACY_STATE_FLOOR = float(np.exp(-16.0))

_STATE = string.ascii_uppercase
_OBS = string.ascii_lowercase


class EFETerms(NamedTuple):
    """The EFE and its terms, each of the batch's shape (lower ``efe`` is better).

    ``efe == risk + ambiguity == -utility - info_gain`` (up to rounding)."""

    efe: Any
    risk: Any
    ambiguity: Any
    utility: Any
    info_gain: Any


def check_options(info_gain: str, preferences: str, numerics: str) -> None:
    """``ValueError`` naming the option whose value is not one of the known definitions."""
    for name, value, known in (("info_gain", info_gain, INFO_GAIN),
                               ("preferences", preferences, PREFERENCES),
                               ("numerics", numerics, NUMERICS)):
        if value not in known:
            raise ValueError(f"{name}={value!r} is not one of {known}")


def _xlogx(x: Any, numerics: str, eps: float = 0.0) -> Any:
    """``x log x`` with ``0 log 0 = 0`` (exact), pymdp 1.x's clipped form, or ``x log(x + eps)``."""
    if numerics == "exact":
        pos = x > 0
        return jnp.where(pos, x * jnp.log(jnp.where(pos, x, 1.0)), 0.0)
    if eps:
        return x * jnp.log(x + eps)
    return jax.scipy.special.xlogy(x, jnp.clip(x, PYMDP_MINVAL))


def categorical_kl(log_q: Any, log_p: Any, axis: int = -1) -> Any:
    """``KL[q ‖ p] = Σ q (log q − log p)`` over ``axis`` from normalised log-probabilities
    (``0 log 0 = 0``: entries with ``q = 0``, ``log_q = −inf``, contribute nothing); the
    complexity of a categorical action posterior against its prior. Arrays broadcast."""
    log_q, log_p = jnp.asarray(log_q), jnp.asarray(log_p)
    q = jnp.exp(log_q)
    pos = q > 0
    return jnp.sum(jnp.where(pos, q * (log_q - jnp.where(pos, log_p, 0.0)), 0.0), axis=axis)


def _state_sub(n: int) -> str:
    return _STATE[:n]


def predict_states(B: Sequence[Any], qs: Sequence[Any], action: Any) -> list[Any]:
    """One step forward: ``q(s_f') = sum_s B[f][:, s, u_f] q(s_f)`` for every factor.

    ``action`` is an integer array ``(*batch, F)``; its batch broadcasts against the beliefs'."""
    action = jnp.asarray(action)
    out = []
    for f, (B_f, q_f) in enumerate(zip(B, qs, strict=True)):
        B_u = jnp.moveaxis(jnp.asarray(B_f), -1, 0)[action[..., f]]  # (*batch, s', s)
        out.append(jnp.einsum("...ij,...j->...i", B_u, q_f))
    return out


def rollout(B: Sequence[Any], qs: Sequence[Any], policies: Any) -> list[list[Any]]:
    """Predicted state marginals ``q(s_tau | pi)`` for tau = 1..T under every policy.

    ``policies``: integers ``(P, T, F)``; ``qs[f]``: ``(*agents, s_f)``. Returns, per step, the
    list of factor marginals of shape ``(*agents, P, s_f)``."""
    policies = jnp.asarray(policies)
    current = [jnp.asarray(q)[..., None, :] for q in qs]
    steps = []
    for t in range(policies.shape[1]):
        current = predict_states(B, current, policies[:, t, :])
        steps.append(current)
    return steps


def predict_observations(A: Sequence[Any], qs: Sequence[Any]) -> list[Any]:
    """``q(o_m) = sum_s A[m][:, s] prod_f q(s_f)`` per modality, ``(*batch, o_m)``."""
    n = len(qs)
    subs = _state_sub(n)
    spec = f"a{subs}," + ",".join(f"...{c}" for c in subs) + "->...a"
    return [jnp.einsum(spec, jnp.asarray(A_m), *qs) for A_m in A]


def _expect_over_states(table: Any, qs: Sequence[Any]) -> Any:
    """``sum_s table[s] prod_f q(s_f)``, ``(*batch,)``."""
    subs = _state_sub(len(qs))
    spec = f"{subs}," + ",".join(f"...{c}" for c in subs) + "->..."
    return jnp.einsum(spec, table, *qs)


def _log_preference(C_m: Any, t: int, preferences: str, numerics: str) -> Any:
    C_m = jnp.asarray(C_m)
    if C_m.ndim == 2:
        C_m = C_m[t]
    if preferences == "raw":
        return C_m
    if numerics == "exact":
        return jax.nn.log_softmax(C_m)
    return jnp.log(jax.nn.softmax(C_m) + PYMDP_LEGACY_EPS)


def categorical_efe(A: Sequence[Any], C: Sequence[Any], qs: Sequence[Any], *, t: int = 0,
                    info_gain: str = "per_modality", preferences: str = "raw",
                    numerics: str = "exact") -> EFETerms:
    """The EFE terms of one planning step, for predicted state marginals ``qs[f]``
    ``(*batch, s_f)``; ``t`` picks the row of time-indexed preferences."""
    check_options(info_gain, preferences, numerics)
    if info_gain == "per_modality":
        return _per_modality_efe(A, C, qs, t, preferences, numerics)
    qo = predict_observations(A, qs)
    utility = sum((q_m * _log_preference(C_m, t, preferences, numerics)).sum(-1)
                  for q_m, C_m in zip(qo, C, strict=True))
    if numerics == "exact":
        ambiguity = sum(_expect_over_states(-_xlogx(jnp.asarray(A_m), numerics).sum(0), qs)
                        for A_m in A)
        joint = _joint_observations(A, qs)
        axes = tuple(range(joint.ndim - len(A), joint.ndim))
        gain = -_xlogx(joint, numerics).sum(axes) - ambiguity
    else:
        gain, ambiguity = _legacy_joint_gain(A, qs)
    efe = -utility - gain
    return EFETerms(efe=efe, risk=efe - ambiguity, ambiguity=ambiguity, utility=utility,
                    info_gain=gain)


def _joint_states(qs: Sequence[Any]) -> Any:
    """``prod_f q(s_f)`` flattened over the joint state, ``(*batch, s_1 * ... * s_F)``."""
    joint = qs[0]
    for q in qs[1:]:
        joint = (joint[..., :, None] * q[..., None, :]).reshape(
            *jnp.broadcast_shapes(joint.shape[:-1], q.shape[:-1]), -1)
    return joint


def _per_modality_efe(A: Sequence[Any], C: Sequence[Any], qs: Sequence[Any], t: int,
                      preferences: str, numerics: str) -> EFETerms:
    """The per-modality definition as two matrix products over the flattened joint state:
    every modality's ``q(o_m)`` at once (A stacked along outcomes) and the summed ambiguity."""
    joint = _joint_states([jnp.asarray(q) for q in qs])
    S = joint.shape[-1]
    A = [jnp.asarray(A_m) for A_m in A]
    stacked = jnp.concatenate([A_m.reshape(A_m.shape[0], S) for A_m in A], 0)
    ln_c = jnp.concatenate([_log_preference(C_m, t, preferences, numerics) for C_m in C])
    h_a = sum(-_xlogx(A_m, numerics).sum(0).reshape(S) for A_m in A)
    qo = joint @ stacked.T  # (*batch, sum_m o_m)
    utility = qo @ ln_c
    ambiguity = joint @ h_a
    gain = -_xlogx(qo, numerics).sum(-1) - ambiguity
    efe = -utility - gain
    return EFETerms(efe=efe, risk=efe - ambiguity, ambiguity=ambiguity, utility=utility,
                    info_gain=gain)


def _joint_observations(A: Sequence[Any], qs: Sequence[Any]) -> Any:
    """``q(o_1, ..., o_M) = sum_s prod_m A[m][o_m, s] prod_f q(s_f)``, ``(*batch, o_1..o_M)``."""
    subs = _state_sub(len(qs))
    obs = _OBS[:len(A)]
    spec = (",".join(f"{o}{subs}" for o in obs) + "," + ",".join(f"...{c}" for c in subs)
            + f"->...{obs}")
    return jnp.einsum(spec, *[jnp.asarray(A_m) for A_m in A], *qs)


def _legacy_joint_gain(A: Sequence[Any], qs: Sequence[Any]) -> tuple[Any, Any]:
    """pymdp numpy API's ``spm_MDP_G`` (joint of modalities, its constants): the gain and the
    ambiguity it implies (``-sum_s q(s) sum_o p(o|s) log(p(o|s) + e^-16)`` over kept states)."""
    n, M = len(qs), len(A)
    subs, obs = _state_sub(n), _OBS[:M]
    outer = jnp.einsum(",".join(f"...{c}" for c in subs) + f"->...{subs}", *qs)
    kept = jnp.where(outer > PYMDP_LEGACY_STATE_FLOOR, outer, 0.0)
    po = jnp.einsum(",".join(f"{o}{subs}" for o in obs) + f"->{obs}{subs}",
                    *[jnp.asarray(A_m) for A_m in A])
    neg_h = (po * jnp.log(po + PYMDP_LEGACY_STATE_FLOOR)).sum(tuple(range(M)))  # (s_1..s_F)
    expected = jnp.einsum(f"{subs},...{subs}->...", neg_h, kept)
    qo = jnp.einsum(f"{obs}{subs},...{subs}->...{obs}", po, kept)
    axes = tuple(range(qo.ndim - M, qo.ndim))
    gain = expected - (qo * jnp.log(qo + PYMDP_LEGACY_EPS)).sum(axes)
    return gain, -expected


def policy_efe(A: Sequence[Any], B: Sequence[Any], C: Sequence[Any], qs: Sequence[Any],
               policies: Any, *, info_gain: str = "per_modality", preferences: str = "raw",
               numerics: str = "exact") -> EFETerms:
    """Each policy's EFE, summed over its T steps, with its terms: arrays ``(*agents, P)``.

    ``qs[f]``: the current beliefs ``(*agents, s_f)``; ``policies``: ``(P, T, F)``."""
    check_options(info_gain, preferences, numerics)
    total = None
    for t, q_t in enumerate(rollout(B, qs, policies)):
        terms = categorical_efe(A, C, q_t, t=t, info_gain=info_gain, preferences=preferences,
                                numerics=numerics)
        total = terms if total is None else EFETerms(*(a + b for a, b in zip(total, terms)))
    assert total is not None
    return total
