"""Parallel (Jacobi) sweeps of discrete messages, vectorised over edges.

An iterated schedule with ``parallel=True`` computes every message of a sweep from the
previous sweep's messages, so the sweep's steps are independent: this module runs all the
steps of one kind at once instead of one by one. The messages of the sweep live in one
array per support size ``S``, ``(n, S, B)`` (row = message, batch last); the
variable→factor products of a sweep are index sums over those rows; the factor→variable
messages of one family, edge key and incoming support sizes are one call of the family's
rule (the same function as everywhere else, ``jax.vmap``-ed over the rows), with the factors'
parameters stacked once before the loop. Damping and the convergence test are those of
:mod:`fgraph.core.products`, applied to whole arrays.

:func:`plan` says whether an :class:`~fgraph.core.program.IterateOp` can run this way
(parallel, discrete messages only, each message written once per sweep); the backend falls
back to its step-by-step sweep otherwise (and always when running eagerly).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core.families import adapter
from fgraph.core.messages import Categorical, categorical_from_log, log_probs
from fgraph.core.ops import IterateOp, MessageOp, ProductOp

__all__ = ["SweepPlan", "categorical_from_log_rows", "commit_largest", "plan", "run"]


@dataclass
class _Group:
    """Message steps run as one vmapped rule call."""

    ops: list[int]  # body positions
    factors: list[str]
    inputs: list[list[tuple[int, int]]]  # per step, per input: (support size, bank row)
    out_rows: list[int]
    size: int  # output support size


@dataclass
class SweepPlan:
    """Where each message of a parallel sweep lives: per support size ``S``, one bank of
    rows ``[state | once | external | products]``; ``state`` rows are iterated, ``once``
    rows (messages that read nothing) computed before the sweeps, ``external`` rows are
    messages computed before the iterate block (clamps, uniform messages)."""

    state_rows: dict[int, tuple[int, int]]  # slot -> (S, row)
    once_rows: dict[int, tuple[int, int]]  # slot -> (S, row within the once block)
    ext_slots: dict[int, list[int]]  # S -> external slots, after the state and once rows
    products: dict[tuple[int, int], tuple[list[int], np.ndarray]]  # (S, k) -> (slots, idx)
    groups: list[_Group]
    once_groups: list[_Group]
    n_state: dict[int, int]
    n_once: dict[int, int]


def plan(program: Any, op: IterateOp) -> SweepPlan | None:
    """The vectorised layout of ``op``'s sweep, or None where it does not apply."""
    if not op.parallel:
        return None
    graph = program.graph

    def var_size(v: str) -> int | None:
        return len(graph.variable(v).support) if program.is_discrete(v) else None

    once = set(op.once)
    state = dict.fromkeys(s for s, _ in op.init)
    state_rows: dict[int, tuple[int, int]] = {}
    n_state: dict[int, int] = {}
    for s, v in op.init:
        S = var_size(v)
        if S is None:
            return None
        state_rows[s] = (S, n_state.get(S, 0))
        n_state[S] = n_state.get(S, 0) + 1
    once_rows: dict[int, tuple[int, int]] = {}
    n_once: dict[int, int] = {}
    written: set[int] = set()
    prod_out: dict[int, int] = {}
    for k, bop in enumerate(op.body):
        if not isinstance(bop, MessageOp | ProductOp):
            return None
        S = var_size(bop.variable)
        if S is None:
            return None
        if k in once:
            once_rows[bop.out] = (S, n_once.get(S, 0))
            n_once[S] = n_once.get(S, 0) + 1
        elif isinstance(bop, MessageOp):
            if bop.out not in state or bop.out in written:
                return None
            written.add(bop.out)
        else:
            prod_out[bop.out] = S
    rows: dict[int, tuple[int, int]] = dict(state_rows)
    for s, (S, row) in once_rows.items():
        rows[s] = (S, n_state.get(S, 0) + row)
    ext_slots: dict[int, list[int]] = {}

    def place(s: int, S: int) -> None:
        if s in rows or s in prod_out:
            return
        ext = ext_slots.setdefault(S, [])
        rows[s] = (S, n_state.get(S, 0) + n_once.get(S, 0) + len(ext))
        ext.append(s)

    for k, bop in enumerate(op.body):
        if isinstance(bop, ProductOp):
            for s in bop.inputs:
                place(s, prod_out[bop.out])
        elif k not in once:
            f = graph.factors[bop.factor]
            for u, s in zip(f.inputs_for(bop.variable), bop.inputs):
                Su = var_size(u)
                if Su is None:
                    return None
                place(s, Su)
    offset = {S: n_state.get(S, 0) + n_once.get(S, 0) + len(ext_slots.get(S, []))
              for S in set(n_state) | set(n_once) | set(ext_slots)}
    products: dict[tuple[int, int], tuple[list[int], list[list[int]]]] = {}
    for bop in op.body:
        if isinstance(bop, ProductOp):
            S = prod_out[bop.out]
            slots, idx = products.setdefault((S, len(bop.inputs)), ([], []))
            slots.append(bop.out)
            idx.append([rows[s][1] for s in bop.inputs])
    for (S, _), (slots, _) in products.items():  # products follow, in this order
        for s in slots:
            rows[s] = (S, offset.get(S, 0))
            offset[S] = offset.get(S, 0) + 1
    groups: dict[Any, _Group] = {}
    once_groups: dict[Any, _Group] = {}
    for k, bop in enumerate(op.body):
        if not isinstance(bop, MessageOp):
            continue
        f = graph.factors[bop.factor]
        ad = adapter(f)
        role = f.role_of(bop.variable)
        ins = [rows[s] for s in bop.inputs]
        key = (f.family, ad.role(f, role), repr(sorted(ad.static(f, role).items())),
               tuple(S for S, _ in ins), _param_signature(f))
        table, out = (once_groups, once_rows) if k in once else (groups, state_rows)
        g = table.get(key)
        if g is None:
            g = table[key] = _Group([], [], [], [], out[bop.out][0])
        g.ops.append(k)
        g.factors.append(bop.factor)
        g.inputs.append(ins)
        g.out_rows.append(out[bop.out][1])
    return SweepPlan(state_rows, once_rows, ext_slots,
                     {k: (v[0], np.asarray(v[1], dtype=np.int32)) for k, v in products.items()},
                     list(groups.values()), list(once_groups.values()), n_state, n_once)


def _param_signature(f: Any) -> Any:
    """Factors whose parameters have different keys or ranks cannot share one call."""
    arrays = adapter(f).arrays(f, f.params)
    return tuple(sorted((k, len(v) if isinstance(v, tuple) else np.ndim(v))
                        for k, v in arrays.items()))


def run(r: Any, op: IterateOp, sp: SweepPlan, damp: Any, bad: Any,
        ok: int, base: int) -> tuple[list[tuple[dict[int, int], Any]], Any, Any, Any]:
    """Run ``op`` by ``sp`` in the backend's run state ``r`` (its ``apply``, ``params``,
    ``get`` and ``status``): returns the messages as ``(rows by slot, stacked
    Categorical)`` blocks, the status, the last sweep's largest change and the number of
    sweeps; ``damp``/``bad`` are the backend's."""
    B = r.status.shape[0]
    sizes = sorted(set(sp.n_state) | set(sp.n_once) | set(sp.ext_slots))

    def full(a: Any) -> Any:
        return jnp.broadcast_to(a, (*a.shape[:-1], B))

    def stacked_params(g: _Group) -> Any:
        n = len(g.factors)
        kind, p = r.stacked_params(tuple(g.factors))  # a tie, a slice of a series, or a stack
        if kind == "const":
            return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(full(a), (n, *full(a).shape)),
                                          p)
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (*a.shape[:-1], B)), p)

    def call(g: _Group, p: Any, ins: list[Any]) -> Any:
        first = op.body[g.ops[0]]
        return jax.vmap(lambda pp, *ms: r.apply(first, list(ms), pp))(p, *ins)

    def check(status: Any, g: _Group, out: Any) -> Any:
        ids = jnp.asarray(np.array([base + k for k in g.ops], dtype=np.int32))
        b = jax.vmap(bad)(out)  # (n_g, B)
        return jnp.minimum(status, jnp.min(jnp.where(b, ids[:, None], ok), axis=0))

    status = r.status
    once = {S: jnp.zeros((sp.n_once.get(S, 0), S, B)) for S in sizes}
    for g in sp.once_groups:
        out = call(g, stacked_params(g), [])
        status = check(status, g, out)
        once[g.size] = once[g.size].at[np.asarray(g.out_rows)].set(full(out.log_p))
    ext = {S: jnp.concatenate([once[S], *([jnp.stack([full(log_probs(r.get(s)))
                                                      for s in sp.ext_slots[S]])]
                                          if sp.ext_slots.get(S) else [])])
           for S in sizes}
    state0 = {S: jnp.full((sp.n_state.get(S, 0), S, B), -np.log(S)) for S in sizes}
    params = [stacked_params(g) for g in sp.groups]

    def sweep(state: dict[int, Any], status: Any) -> tuple[dict[int, Any], Any, Any]:
        bank = {S: jnp.concatenate([state[S], ext[S]]) for S in sizes}
        prods: dict[int, list[Any]] = {}
        for (S, k), (_, idx) in sp.products.items():
            total = sum(bank[S][idx[:, j]] for j in range(k))
            prods.setdefault(S, []).append(categorical_from_log_rows(total))
        for S, parts in prods.items():
            bank[S] = jnp.concatenate([bank[S], *parts])
        new = dict(state)
        delta = jnp.asarray(0.0)
        for g, p in zip(sp.groups, params):
            ins = [Categorical(bank[S][np.asarray([row[j][1] for row in g.inputs])])
                   for j, (S, _) in enumerate(g.inputs[0])]
            out = call(g, p, ins)
            old = Categorical(state[g.size][np.asarray(g.out_rows)])
            if op.damping:
                out = jax.vmap(lambda a, b: damp(a, b, op.damping))(old, out)
            lp = out.log_p
            delta = jnp.maximum(delta, jnp.max(jnp.abs(jnp.exp(lp) - jnp.exp(old.log_p))))
            status = check(status, g, out)
            new[g.size] = new[g.size].at[np.asarray(g.out_rows)].set(lp)
        if op.residual:
            new = commit_largest(state, new, op.residual)
        return new, status, delta

    # every sweep, the first included, inside the loop: a sweep outside it would start from
    # constants, which XLA constant-folds (slowly, for large graphs)
    def cond(c: tuple[Any, ...]) -> Any:
        return (c[3] == 0) | ((c[3] < op.max_iter) & (c[2] > op.tol))

    def step(c: tuple[Any, ...]) -> tuple[Any, ...]:
        s2, st2, d2 = sweep(c[0], c[1])
        return s2, st2, d2, c[3] + 1

    state, status, delta, it = jax.lax.while_loop(
        cond, step, (state0, status, jnp.asarray(np.inf), jnp.asarray(0)))
    blocks = []
    for S in sizes:
        rows = {s: row for s, (S2, row) in sp.state_rows.items() if S2 == S}
        if rows:
            blocks.append((rows, Categorical(state[S])))
        rows = {s: row for s, (S2, row) in sp.once_rows.items() if S2 == S}
        if rows:
            blocks.append((rows, Categorical(once[S])))
    return blocks, status, delta, it


def commit_largest(old: dict[int, Any], new: dict[int, Any], k: int) -> dict[int, Any]:
    """Residual belief propagation's commit: of the candidate messages ``new`` (banks of log
    probabilities ``(n, S, B)`` per support size ``S``), keep, per batch element, the ``k``
    whose change from ``old`` (largest absolute difference of probabilities) is largest
    (ties included); every other message keeps its ``old`` value."""
    sizes = [S for S in sorted(new) if new[S].shape[0]]
    if not sizes:
        return new
    res = {S: jnp.max(jnp.abs(jnp.exp(new[S]) - jnp.exp(old[S])), axis=1) for S in sizes}
    every = jnp.concatenate([res[S] for S in sizes])  # (n_messages, B)
    n = every.shape[0]
    if k >= n:
        return new
    threshold = jnp.sort(every, axis=0)[n - k]  # (B,)
    out = dict(new)
    for S in sizes:
        keep = res[S] >= threshold
        out[S] = jnp.where(keep[:, None, :], new[S], old[S])
    return out


def categorical_from_log_rows(total: Any) -> Any:
    """Rows ``(n, S, B)`` of unnormalised log-weights, normalised over ``S``."""
    return jax.vmap(lambda a: categorical_from_log(a).log_p)(total)
