"""A discrete hidden Markov model, declared on fgraph and solved by a forward–backward schedule.

Model: p(z_0) = π, p(z_{t+1} = j | z_t = i) = A[i, j], and per-step log-likelihoods
ℓ_t(s) = log p(x_t | z_t = s) entered as unary factors. :func:`posterior_marginals` runs
:func:`fgraph.forward_backward_schedule` on the chain z_0 … z_{N−1}, compiled by
:mod:`fgraph.core` (one ``lax.scan`` per pass), and returns p(z_t | x_0 … x_{N−1});
:func:`viterbi` runs the forward pass in max-product and backtracks by decisions (one
program of :mod:`fgraph.core`), returning the most probable state sequence.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from scipy.special import logsumexp

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteTransition,
    DiscreteVariable,
    FactorGraph,
    Message,
    forward_backward_schedule,
    forward_schedule,
)
from fgraph.core import Program, compile
from fgraph.validation import check_shape

__all__ = ["build_graph", "posterior_marginals", "viterbi"]


def build_graph(N: int, S: int) -> FactorGraph:
    """Declare the N-step chain: variables ``z{t}`` over states 0 … S−1; factors ``pi``,
    ``lik{t}`` (unary likelihoods, the parameter series ``lik``) and ``trans{t}`` (tied as
    ``trans``)."""
    g = FactorGraph("hmm")
    flat = np.full(S, -np.log(S))
    uniform_T = np.full((S, S), -np.log(S))

    def time_slice(g: FactorGraph, t: int, z_prev: DiscreteVariable | None) -> DiscreteVariable:
        z = DiscreteVariable(f"z{t}", range(S))
        if z_prev is None:
            g.add(CategoricalPrior("pi", z, flat, check=False))
        else:
            g.add(DiscreteTransition(f"trans{t - 1}", z, z_prev, uniform_T, check=False)
                  .tied("trans"))
        g.add(CategoricalPrior(f"lik{t}", z, np.zeros(S), check=False).in_series("lik", t))
        return z

    g.unroll(time_slice, N)
    return g.validate()


@lru_cache(maxsize=16)
def _program(N: int, S: int) -> Program:
    g = build_graph(N, S)
    return compile(g, forward_backward_schedule(g, [f"z{t}" for t in range(N)]))


def _check_log(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if np.isnan(arr).any() or np.isposinf(arr).any():
        raise ValueError(f"hmm: {name} contains NaN or +inf")
    return arr


@lru_cache(maxsize=16)
def _viterbi_program(N: int, S: int) -> Program:
    g = build_graph(N, S)
    chain = [f"z{t}" for t in range(N)]
    back = [Decide(chain[-1])]
    for t in range(N - 2, -1, -1):
        back += [Message(f"trans{t}", chain[t]), Decide(chain[t])]
    return compile(g, (forward_schedule(g, chain) + back).as_max_product())


def _checked(log_pi: Any, log_A: Any, log_lik: Any) -> tuple[Any, ...]:
    """The inputs validated (named errors), with the sizes N and S."""
    log_pi = _check_log(log_pi, "log_pi")
    log_A = _check_log(log_A, "log_A")
    log_lik = _check_log(log_lik, "log_lik")
    sizes = check_shape(log_lik, (..., "N", "S"), "hmm: log_lik (..., N, S)")
    check_shape(log_pi, (..., "S"), "hmm: log_pi (..., S)", sizes)
    check_shape(log_A, (..., "S", "S"), "hmm: log_A (..., S, S)", sizes)
    rows = logsumexp(log_A, axis=-1)
    if not np.allclose(rows, 0.0, atol=1e-8):
        raise ValueError("hmm: log_A rows must be normalised (logsumexp over j of log_A[i, j] = 0)")
    if np.isneginf(log_pi).all(axis=-1).any():
        raise ValueError("hmm: log_pi gives every state zero probability")
    return log_pi, log_A, log_lik, sizes["N"], sizes["S"]


def _updates(prog: Any, log_pi: Any, log_A: Any, log_lik: Any, N: int) -> dict[str, Any]:
    updates: dict[str, dict[str, Any]] = {"pi": {"log_p": log_pi}}
    if N > 1:
        updates["trans"] = {"log_table": log_A}
    if prog.graph.factors["lik0"].series is not None:
        updates["lik"] = {"log_p": log_lik}
    else:
        for t in range(N):
            updates[f"lik{t}"] = {"log_p": log_lik[..., t, :]}
    return updates


def posterior_marginals(log_pi: Any, log_A: Any, log_lik: Any) -> np.ndarray:
    """Smoothed marginals p(z_t = s | x_{0:N−1}) as an array (..., N, S).

    ``log_pi`` (..., S) initial log-probabilities, ``log_A`` (..., S, S) log transition
    matrix (rows i → columns j, each row normalised), ``log_lik`` (..., N, S) per-step
    log-likelihoods; leading batch dimensions broadcast.
    """
    log_pi, log_A, log_lik, N, S = _checked(log_pi, log_A, log_lik)
    prog = _program(N, S)
    res = prog.run(_updates(prog, log_pi, log_A, log_lik, N), check=False)
    return res.stacked_beliefs([f"z{t}" for t in range(N)]).probs()


def viterbi(log_pi: Any, log_A: Any, log_lik: Any) -> np.ndarray:
    """The most probable state sequence ``argmax_z p(z_{0:N−1} | x_{0:N−1})`` as integer
    states ``(..., N)`` (inputs as for :func:`posterior_marginals`; ties go to the lowest
    state). Max-product forward pass, then backtracking: ``z_{N−1}`` is the argmax of its
    max-marginal, each earlier ``z_t`` the argmax given the decided ``z_{t+1}``."""
    log_pi, log_A, log_lik, N, S = _checked(log_pi, log_A, log_lik)
    prog = _viterbi_program(N, S)
    res = prog.run(_updates(prog, log_pi, log_A, log_lik, N), check=False)
    batch = log_lik.shape[:-2]
    return np.stack([np.broadcast_to(np.asarray(res.decisions[f"z{t}"]), batch)
                     for t in range(N)], axis=-1).astype(np.int64)
