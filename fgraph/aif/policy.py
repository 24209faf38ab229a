"""Policies, the policy posterior and action selection (pymdp's conventions).

- ``q(pi) = softmax(-gamma G + log E)`` over the last axis (policies), habits ``E`` (uniform
  when not given) and precision ``gamma``;
- the first-action marginal of control factor f: ``q(u_f) = sum_pi q(pi) [pi_0,f == u]``;
- ``deterministic`` selection takes its argmax and *reports* ties (actions whose marginal is
  within ``tie_tol`` of the largest): a tie is never broken silently, see :class:`ActionChoice`;
- ``stochastic`` selection draws from ``softmax(alpha log q(u_f))`` with a seeded JAX key.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import fgraph.core  # noqa: F401  (64-bit mode)

__all__ = ["ActionChoice", "TieError", "action_marginals", "all_policies", "policy_posterior",
           "select_action"]


class TieError(ValueError):
    """Deterministic selection met a tie and was told to refuse it (``on_tie="raise"``)."""


class ActionChoice(NamedTuple):
    """``action``: ``(*agents, F)`` integers; ``tied``: ``(*agents, F)`` booleans, True where
    two or more actions share the largest marginal (deterministic selection then picked
    the lowest index among them; stochastic draws are never tied); ``marginals``: per factor
    ``(*agents, U_f)``."""

    action: Any
    tied: Any
    marginals: list[Any]


def all_policies(num_controls: Sequence[int], horizon: int) -> np.ndarray:
    """Every sequence of ``horizon`` joint actions, ``(prod(U)^horizon, horizon, F)``, in
    lexicographic order (pymdp's ``construct_policies`` order for a full policy space)."""
    if horizon < 1:
        raise ValueError(f"horizon={horizon} must be at least 1")
    joint = list(itertools.product(*[range(int(u)) for u in num_controls]))
    seqs = list(itertools.product(joint, repeat=horizon))
    return np.asarray(seqs, dtype=np.int32).reshape(len(seqs), horizon, len(num_controls))


def policy_posterior(efe: Any, gamma: float = 16.0, E: Any | None = None,
                     log_floor: float | None = None) -> Any:
    """``softmax(-gamma G + log E)`` over the last axis. ``log_floor`` clips ``E`` below at
    that value inside the log (pymdp's numerics); None takes ``log E`` exactly."""
    efe = jnp.asarray(efe)
    if E is None:
        log_e = 0.0
    else:
        E = jnp.asarray(E)
        log_e = jnp.log(E) if log_floor is None else jnp.log(jnp.clip(E, log_floor))
    return jax.nn.softmax(-gamma * efe + log_e, axis=-1)


def action_marginals(q_pi: Any, policies: Any, num_controls: Sequence[int]) -> list[Any]:
    """First-action marginals per control factor, ``(*agents, U_f)``."""
    q_pi = jnp.asarray(q_pi)
    first = jnp.asarray(policies)[:, 0, :]
    out = []
    for f, U in enumerate(num_controls):
        onehot = (first[:, f][:, None] == jnp.arange(U)[None, :]).astype(q_pi.dtype)  # (P, U)
        out.append(q_pi @ onehot)
    return out


def select_action(marginals: Sequence[Any], mode: str = "deterministic", *, alpha: float = 16.0,
                  key: Any | None = None, tie_tol: float = 1e-12,
                  on_tie: str = "report") -> ActionChoice:
    """The action per control factor from its first-action marginal.

    ``mode="deterministic"``: the argmax; ties (marginals within ``tie_tol`` of the largest,
    absolutely) are reported in ``tied``, or refused with :class:`TieError` when
    ``on_tie="raise"`` (eager inputs only). ``mode="stochastic"``: a draw from
    ``softmax(alpha log q(u_f))`` with ``key`` (a ``jax.random`` key, required), one subkey
    per factor."""
    if mode not in ("deterministic", "stochastic"):
        raise ValueError(f"mode={mode!r} is not one of ('deterministic', 'stochastic')")
    if on_tie not in ("report", "raise"):
        raise ValueError(f"on_tie={on_tie!r} is not one of ('report', 'raise')")
    marginals = [jnp.asarray(m) for m in marginals]
    if mode == "deterministic":
        actions, tied = [], []
        for m in marginals:
            top = m.max(-1, keepdims=True)
            near = m >= top - tie_tol
            actions.append(jnp.argmax(m, -1))
            tied.append(near.sum(-1) > 1)
        action, tie = jnp.stack(actions, -1), jnp.stack(tied, -1)
        if on_tie == "raise" and bool(np.any(np.asarray(tie))):
            where = np.argwhere(np.asarray(tie))[0]
            raise TieError(f"deterministic action selection: a tie between actions of control "
                           f"factor {int(where[-1])} at batch element {tuple(where[:-1].tolist())}")
        return ActionChoice(action=action, tied=tie, marginals=marginals)
    if key is None:
        raise ValueError("stochastic action selection needs key= (a seeded jax.random key)")
    keys = jax.random.split(key, len(marginals))
    actions = []
    for k, m in zip(keys, marginals, strict=True):
        pos = m > 0
        logits = jnp.where(pos, alpha * jnp.log(jnp.where(pos, m, 1.0)), -jnp.inf)
        actions.append(jax.random.categorical(k, logits, axis=-1))
    action = jnp.stack(actions, -1)
    return ActionChoice(action=action, tied=jnp.zeros(action.shape, bool), marginals=marginals)
