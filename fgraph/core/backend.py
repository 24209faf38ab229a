"""The JAX backend: runs a :class:`~fgraph.core.program.Program` eagerly or under ``jax.jit``.

One Python function (:func:`execute`) walks the program's steps and calls the rules of
:mod:`fgraph.core.rules`; :func:`run` calls it directly (eager: every rule dispatched one by
one, for debugging) or through ``jax.jit`` (the same rule source traced once per structure
and shapes, cached in memory on the program). A :class:`~fgraph.core.program.LoopOp`
becomes one ``lax.scan`` over the tied slices (the eager path loops in Python), an
:class:`~fgraph.core.program.IterateOp` a ``lax.while_loop``.

Importing :mod:`fgraph.core` turns on JAX's 64-bit mode (``jax_enable_x64``), which is
process-wide: every JAX array created afterwards in the process defaults to float64/int64.

Every message a step computes is checked for NaN (and ±inf for Gaussians, +inf for
categoricals) per batch element inside the compiled run; the first failing step (a
covariance that lost positive definiteness, an improper message where a proper one was
needed) is raised afterwards as :class:`NonFiniteMessage`, naming the factor, the edge and
the batch element. Parameters are validated (named errors) before anything runs.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core import parallel
from fgraph.core.families import adapter
from fgraph.core.messages import (
    Canonical,
    Categorical,
    Discrete,
    OneHot,
    PointMass,
    as_canonical,
    as_moment,
    to_moment,
)
from fgraph.core.messages_vmp import uniform_precision
from fgraph.core.ops import DecideOp, FreeOp, IterateOp, LoopOp, MessageOp, ProductOp
from fgraph.core.params import compiled_params, prepare
from fgraph.core.products import belief, change, change_by_element, damp, multiply
from fgraph.core.rules import lookup
from fgraph.core.rules.discrete_factor import MAX_SUFFIX
from fgraph.core.xla import jit
from fgraph.variables import DiscreteVariable, PrecisionVariable

if TYPE_CHECKING:
    from fgraph.core.program import Program

jax.config.update("jax_enable_x64", True)

__all__ = ["OK", "NonFiniteMessage", "execute", "raise_nonfinite", "run"]

#: the status of a batch element whose messages were all finite
OK = _OK = np.iinfo(np.int32).max


class NonFiniteMessage(ValueError):
    """A message computed inside a run is not finite (a matrix lost positive definiteness,
    or an improper message reached a rule that needs a proper one)."""


# --------------------------------------------------------------------------- execution


@dataclass(frozen=True)
class BlockRef:
    """Element ``j`` of the stacked outputs ``blocks[block]`` of a loop."""

    block: int
    j: int


def _uniform(var: Any) -> Any:
    if isinstance(var, PrecisionVariable):
        return uniform_precision(var.dim)
    if isinstance(var, DiscreteVariable):
        S = len(var.support)
        return Categorical(jnp.full((S, 1), -math.log(S)))
    return Canonical(jnp.zeros((var.dim, 1)), jnp.zeros((var.dim, var.dim, 1)))


def _bad(m: Any) -> Any:
    """Per batch element: True where the message is not finite."""
    if isinstance(m, OneHot):
        return jnp.zeros((1,), bool)
    if isinstance(m, Discrete):
        lp = m.log_p
        return jnp.any(jnp.isnan(lp) | jnp.isposinf(lp) | jnp.all(jnp.isneginf(lp), axis=0,
                                                                   keepdims=True), axis=0)
    out = None
    for leaf in jax.tree_util.tree_leaves(m):
        b = jnp.any(~jnp.isfinite(leaf), axis=tuple(range(leaf.ndim - 1)))
        out = b if out is None else out | b
    return out


def _decide(var: Any, msg: Any) -> Any:
    if isinstance(var, DiscreteVariable):
        if isinstance(msg, OneHot):
            return msg
        return OneHot(jnp.argmax(msg.log_p, axis=0).astype(jnp.int32), msg.size)
    if isinstance(msg, PointMass):
        return msg
    return PointMass(as_moment(msg).mean)


class _Run:
    """The state of one trace (or eager run) of a program."""

    def __init__(self, program: Program, P: dict[str, dict[str, Any]], jit: bool,
                 size: int) -> None:
        self.program = program
        self.graph = program.graph
        self.P = P
        self.jit = jit
        self.msgs: dict[int, Any] = {}
        self.blocks: list[Any] = []
        self.names: list[tuple[str, str]] = []
        self.status = jnp.full((size,), _OK, jnp.int32)
        self.iterations = jnp.asarray(1)
        self.delta = jnp.asarray(0.0)

    # parameters
    def params(self, factor: str) -> Any:
        f = self.graph.factors[factor]
        if f.tie is not None:
            return self.P["t"][f.tie]
        if f.series is not None:
            i = f.series[1]
            return jax.tree_util.tree_map(lambda a: a[i], self.P["s"][f.series[0]])
        return self.P["f"][factor]

    def stacked_params(self, names: tuple[str, ...]) -> tuple[str, Any] | None:
        fs = [self.graph.factors[n] for n in names]
        if fs[0].tie is not None and all(f.tie == fs[0].tie for f in fs):
            return ("const", self.P["t"][fs[0].tie])
        if fs[0].series is not None and all(
                f.series is not None and f.series[0] == fs[0].series[0] for f in fs):
            idx = [f.series[1] for f in fs]
            arr = self.P["s"][fs[0].series[0]]
            step = idx[1] - idx[0] if len(idx) > 1 else 1
            if step in (1, -1) and all(b - a == step for a, b in itertools.pairwise(idx)):
                lo, hi = min(idx), max(idx)
                sl = jax.tree_util.tree_map(lambda a: a[lo:hi + 1], arr)
                if step == -1:
                    sl = jax.tree_util.tree_map(lambda a: a[::-1], sl)
                return ("xs", sl)
        return _stack([self.params(n) for n in names])

    # messages
    def get(self, s: int) -> Any:
        v = self.msgs[s]
        if isinstance(v, BlockRef):
            return jax.tree_util.tree_map(lambda a: a[v.j], self.blocks[v.block])
        return v

    def gather(self, slots: tuple[int, ...]) -> Any | None:
        """The messages in ``slots`` stacked along a new leading axis (slices of a loop's
        stacked outputs where they are consecutive); None if their types differ."""
        pieces: list[Any] = []
        i = 0
        vals = [self.msgs[s] for s in slots]
        if len(vals) > 1 and all(isinstance(v, BlockRef) and v.block == vals[0].block
                                 for v in vals):  # one gather from one block
            idx = np.asarray([v.j for v in vals])
            return jax.tree_util.tree_map(lambda a: a[idx], self.blocks[vals[0].block])
        while i < len(vals):
            v = vals[i]
            if isinstance(v, BlockRef):
                j = i + 1
                step = None
                while j < len(vals) and isinstance(vals[j], BlockRef) and \
                        vals[j].block == v.block and vals[j].j - vals[j - 1].j in (1, -1) and \
                        (step is None or vals[j].j - vals[j - 1].j == step):
                    step = vals[j].j - vals[j - 1].j
                    j += 1
                lo, hi = sorted((v.j, vals[j - 1].j))
                piece = jax.tree_util.tree_map(lambda a, lo=lo, hi=hi: a[lo:hi + 1],
                                               self.blocks[v.block])
                if step == -1:
                    piece = jax.tree_util.tree_map(lambda a: a[::-1], piece)
                pieces.append(piece)
                i = j
            else:
                pieces.append(jax.tree_util.tree_map(lambda a: a[None], v))
                i += 1
        out = _stack(pieces, concat=True)
        return None if out is None else out[1]

    def check(self, m: Any, op_id: Any) -> None:
        self.status = jnp.minimum(self.status, jnp.where(_bad(m), op_id, _OK))

    def apply(self, op: Any, ins: list[Any], p: Any = None) -> Any:
        if isinstance(op, ProductOp):
            return multiply(ins)
        if isinstance(op, DecideOp):
            return _decide(self.graph.variable(op.variable), ins[0])
        f = self.graph.factors[op.factor]
        role = f.role_of(op.variable)
        ad = adapter(f)
        key = ad.role(f, role) + (MAX_SUFFIX if self.program.schedule.max_product else "")
        fn = lookup(f.family, key, tuple(ins),
                    f"factor '{f.name}' ({f.family}) -> '{op.variable}'")
        return fn(self.params(op.factor) if p is None else p, *ins, **ad.static(f, role))

    def name_of(self, op: Any, factor: str | None = None) -> tuple[str, str]:
        if isinstance(op, MessageOp):
            return (factor or op.factor, op.variable)
        if isinstance(op, ProductOp):
            return ("(product)", op.variable)
        return ("(decision)", op.variable)

    # steps
    def run_ops(self, ops: tuple[Any, ...]) -> None:
        for op in ops:
            if isinstance(op, FreeOp):
                if not self.jit:
                    for s in op.slots:
                        self.msgs.pop(s, None)
            elif isinstance(op, LoopOp):
                self.run_loop(op)
            elif isinstance(op, IterateOp):
                self.run_iterate(op)
            else:
                ins = [self.get(s) for s in (op.inputs if not isinstance(op, DecideOp)
                                             else (op.input,))]
                out = self.apply(op, ins)
                self.check(out, len(self.names))
                self.names.append(self.name_of(op))
                self.msgs[op.out] = out

    def run_loop(self, op: LoopOp) -> None:
        L = len(op.body)
        base = len(self.names)
        for j in range(op.n):
            for k, bop in enumerate(op.body):
                self.names.append(self.name_of(bop, op.factors[k][j] if op.factors[k] else None))
        xs_m = [self.gather(col) for col in op.xs]
        xs_p = [None if names is None else self.stacked_params(names) for names in op.factors]
        carry0 = {k: self.get(s) for k, s in op.carry_init}
        scan_ok = self.jit and all(x is not None for x in xs_m) and all(
            x is not None for x, names in zip(xs_p, op.factors) if names is not None)

        def body(carry: tuple[Any, ...], x: tuple[Any, ...]) -> tuple[Any, list[Any]]:
            cmsgs, status, j = carry
            xm, xp = x
            local: dict[int, Any] = {}
            for k, bop in enumerate(op.body):
                ins = [local[i] if kind == "local" else cmsgs[i] if kind == "carry" else xm[i]
                       for kind, i in op.wiring[k]]
                p = None
                if isinstance(bop, MessageOp):
                    kind, val = xs_p[k]
                    p = val if kind == "const" else xp[k]
                out = self.apply(bop, ins, p)
                status = jnp.minimum(status, jnp.where(_bad(out), base + j * L + k, _OK))
                local[k] = out
            return ({k: local[k] for k in cmsgs}, status, j + 1), [local[k] for k in range(L)]

        xp_scan = [None if v is None or v[0] == "const" else v[1] for v in xs_p]
        if scan_ok:
            carry = (carry0, self.status, jnp.asarray(0))
            x0 = jax.tree_util.tree_map(lambda a: a[0], (xs_m, xp_scan))
            for _ in range(4):
                try:
                    shapes = jax.eval_shape(body, carry, x0)[0]
                except (TypeError, ValueError):
                    shapes = None
                    break
                fixed = _broadcast_like(carry, shapes)
                if fixed is None:
                    shapes = None
                    break
                if fixed[1]:
                    carry = fixed[0]
                    continue
                break
            if shapes is not None:
                carry, ys = jax.lax.scan(body, carry, (xs_m, xp_scan))
                self.status = carry[1]
                for k in range(L):
                    self.blocks.append(ys[k])
                    for j in range(op.n):
                        self.msgs[op.outs[k][j]] = BlockRef(len(self.blocks) - 1, j)
                return
        # unrolled: the eager path, and any loop whose messages change type across slices
        carry = (carry0, self.status, jnp.asarray(0))
        xs_iter = [None if x is None else x for x in xs_m]
        for j in range(op.n):
            xm = [self.get(col[j]) if x is None else
                  jax.tree_util.tree_map(lambda a, j=j: a[j], x)
                  for col, x in zip(op.xs, xs_iter)]
            xp = [None if v is None or v[0] == "const" else
                  jax.tree_util.tree_map(lambda a, j=j: a[j], v[1]) for v in xs_p]
            carry, outs = body(carry, (xm, xp))
            for k in range(L):
                self.msgs[op.outs[k][j]] = outs[k]
        self.status = carry[1]

    def run_iterate(self, op: IterateOp) -> None:
        base = len(self.names)
        for bop in op.body:
            self.names.append(self.name_of(bop))
        sp = parallel.plan(self.program, op) if self.jit else None
        if sp is not None:  # vectorised over edges (fgraph.core.parallel)
            blocks, self.status, self.delta, self.iterations = parallel.run(
                self, op, sp, damp, _bad, _OK, base)
            for rows, stacked in blocks:
                for s, row in rows.items():
                    self.msgs[s] = BlockRef(len(self.blocks), row)
                self.blocks.append(stacked)
            return
        for s, var in op.init:
            self.msgs[s] = _uniform(self.graph.variable(var))
        for k in op.once:
            bop = op.body[k]
            out = self.apply(bop, [])
            self.check(out, base + k)
            self.msgs[bop.out] = out
        state_slots = tuple(dict.fromkeys(s for s, _ in op.init))

        def sweep(state: dict[int, Any], status: Any) -> tuple[dict[int, Any], Any, Any]:
            msgs = dict(self.msgs)
            msgs.update(state)
            delta = jnp.asarray(0.0)
            for k, bop in enumerate(op.body):
                if k in op.once:
                    continue
                # parallel: the iterated messages are read as the previous sweep left them
                ins = [state[s] if op.parallel and s in state else msgs[s]
                       for s in (bop.inputs if not isinstance(bop, DecideOp) else (bop.input,))]
                out = self.apply(bop, ins)
                if isinstance(bop, MessageOp) and bop.out in state:
                    old = msgs[bop.out]
                    if op.damping:
                        out = damp(old, out, op.damping)
                    delta = jnp.maximum(delta, change(old, out))
                status = jnp.minimum(status, jnp.where(_bad(out), base + k, _OK))
                msgs[bop.out] = out
            if op.residual:
                return commit_largest(state, msgs, state_slots, op.residual,
                                      self.status.shape[0]), status, delta
            return {s: msgs[s] for s in state_slots}, status, delta

        state0 = {s: self.msgs[s] for s in state_slots}
        state, status, delta = sweep(state0, self.status)
        if op.max_iter == 1:
            self.msgs.update(state)
            self.status, self.delta, self.iterations = status, delta, jnp.asarray(1)
            return
        if not self.jit:
            it = 1
            while it < op.max_iter and float(delta) > op.tol:
                state, status, delta = sweep(state, status)
                it += 1
            self.msgs.update(state)
            self.status, self.delta, self.iterations = status, delta, jnp.asarray(it)
            return
        for _ in range(4):
            shapes = jax.eval_shape(lambda s, st: sweep(s, st)[0], state, status)
            fixed = _broadcast_like(state, shapes)
            if fixed is None:
                raise ValueError("iterate: a message changes its form between sweeps; "
                                 "run the schedule with run_eager to see which")
            state = fixed[0]
            if not fixed[1]:
                break

        def cond(c: tuple[Any, ...]) -> Any:
            _, _, d, it = c
            return (it < op.max_iter) & (d > op.tol)

        def step(c: tuple[Any, ...]) -> tuple[Any, ...]:
            s, st, _, it = c
            s2, st2, d2 = sweep(s, st)
            return s2, st2, d2, it + 1

        state, status, delta, it = jax.lax.while_loop(cond, step, (state, status, delta,
                                                                   jnp.asarray(1)))
        self.msgs.update(state)
        self.status, self.delta, self.iterations = status, delta, it



def commit_largest(old: dict[int, Any], new: dict[int, Any], slots: tuple[int, ...], k: int,
                   size: int) -> dict[int, Any]:
    """Residual belief propagation's commit for a step-by-step sweep: of the candidate
    messages ``new[s]`` (``s`` in ``slots``), keep per batch element the ``k`` whose change
    from ``old[s]`` is largest (ties included); the others keep their old value (the
    vectorised sweep's counterpart is :func:`fgraph.core.parallel.commit_largest`)."""
    if k >= len(slots):
        return {s: new[s] for s in slots}
    res = jnp.stack([change_by_element(old[s], new[s], size) for s in slots])  # (n, B)
    threshold = jnp.sort(res, axis=0)[len(slots) - k]
    out = {}
    for i, s in enumerate(slots):
        keep = res[i] >= threshold
        a, b = new[s], old[s]
        if jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(b):
            a, b = as_canonical(a), as_canonical(b)  # a Gaussian in two forms: compare in one
        out[s] = jax.tree_util.tree_map(lambda x, y, keep=keep: jnp.where(keep, x, y), a, b)
    return out

def _stack(trees: list[Any], concat: bool = False) -> tuple[str, Any] | None:
    """Stack (or concatenate) same-typed pytrees along a new (or the existing) leading axis,
    broadcasting their batch axes; None if their structures differ."""
    structs = {jax.tree_util.tree_structure(t) for t in trees}
    if len(structs) != 1:
        return None
    leaves = [jax.tree_util.tree_leaves(t) for t in trees]
    out = []
    for col in zip(*leaves):
        try:
            if concat:
                shape = jnp.broadcast_shapes(*(a.shape[1:] for a in col))
                out.append(jnp.concatenate([jnp.broadcast_to(a, (a.shape[0], *shape))
                                            for a in col]))
            else:
                shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in col))
                out.append(jnp.stack([jnp.broadcast_to(a, shape) for a in col]))
        except ValueError:
            return None
    return ("xs", jax.tree_util.tree_unflatten(structs.pop(), out))


def _broadcast_like(carry: Any, shapes: Any) -> tuple[Any, bool] | None:
    """``carry``'s message leaves broadcast to the shapes a step returns for them (a batch
    axis of size 1 grows to B); None if the structures differ; the flag says if any grew."""
    try:
        if jax.tree_util.tree_structure(carry[0] if isinstance(carry, tuple) else carry) != \
                jax.tree_util.tree_structure(shapes[0] if isinstance(carry, tuple) else shapes):
            return None
    except (TypeError, IndexError):
        return None
    target = shapes[0] if isinstance(carry, tuple) else shapes
    msgs = carry[0] if isinstance(carry, tuple) else carry
    grew = False
    new_leaves = []
    for a, s in zip(jax.tree_util.tree_leaves(msgs), jax.tree_util.tree_leaves(target)):
        if a.shape != s.shape:
            try:
                shape = jnp.broadcast_shapes(a.shape, s.shape)
            except ValueError:
                return None
            if shape != a.shape:
                a = jnp.broadcast_to(a, shape)
                grew = True
        new_leaves.append(a)
    new = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(msgs), new_leaves)
    return ((new, *carry[1:]) if isinstance(carry, tuple) else new), grew


def _belief_groups(r: _Run) -> list[tuple[list[str], list[Any]]]:
    """Non-clamped variables grouped by the form of their incoming messages (each group's
    beliefs are computed in one vectorised call)."""
    program = r.program
    groups: dict[Any, list[str]] = {}
    for v, slots in program.incoming.items():
        if v in program.clamp or not slots or any(s not in r.msgs for s in slots):
            continue
        key = []
        for s in slots:
            m = r.msgs[s]
            if isinstance(m, BlockRef):
                blk = r.blocks[m.block]
                key.append((jax.tree_util.tree_structure(blk),
                            tuple(a.shape[1:] for a in jax.tree_util.tree_leaves(blk))))
            else:
                key.append((jax.tree_util.tree_structure(m),
                            tuple(a.shape for a in jax.tree_util.tree_leaves(m))))
        groups.setdefault(tuple(key), []).append(v)
    out = []
    for vs in groups.values():
        k = len(program.incoming[vs[0]])
        stacked = [r.gather(tuple(program.incoming[v][j] for v in vs)) for j in range(k)]
        out.append((vs, stacked))
    return out


def _full_belief(*msgs: Any) -> tuple[Any, Any]:
    b = belief(list(msgs))
    if isinstance(b, Canonical):
        return b, to_moment(b)
    return b, None


def execute(program: Program, batch: tuple[int, ...], tree: dict[str, dict[str, Any]],
            jit: bool = True) -> dict[str, Any]:
    """Run ``program`` on the parameter ``tree`` (:func:`prepare`); traceable by JAX."""
    P = compiled_params(program, tree, batch)
    r = _Run(program, P, jit, int(np.prod(batch)) if batch else 1)
    for s in program.consts:
        r.msgs[s] = _uniform(program.graph.variable(program.slot_key[s][1]))
    r.run_ops(program.ops)
    beliefs = []
    for vs, stacked in _belief_groups(r):
        beliefs.append((vs, jax.vmap(_full_belief)(*stacked)))
    program._op_names = r.names
    keep = {s: r.msgs[s] for s in (*program.message_slots.values(),
                                   *(s for _, s in program.decisions)) if s in r.msgs}
    used = sorted({v.block for v in keep.values() if isinstance(v, BlockRef)})
    return {
        "beliefs": [b for _, b in beliefs],
        "belief_vars": [vs for vs, _ in beliefs],
        "slots": {s: v for s, v in keep.items() if not isinstance(v, BlockRef)},
        "refs": {s: (v.block, v.j) for s, v in keep.items() if isinstance(v, BlockRef)},
        "blocks": {b: r.blocks[b] for b in used},
        "status": r.status,
        "iterations": r.iterations,
        "delta": r.delta,
    }


def run(program: Program, updates: Mapping[str, Mapping[str, Any]] | None = None,
        check: bool = True, jit: bool = True) -> Any:
    """Validate ``updates``, run ``program`` (jitted, or eagerly with ``jit=False``), raise
    :class:`NonFiniteMessage` for a non-finite message, and return a
    :class:`fgraph.core.result.Result`."""
    from fgraph.core.result import Result

    tree, batch = prepare(program, updates, check)
    if jit:
        cache = program.__dict__.setdefault("_jitted", {})
        fn = cache.get(batch)
        if fn is None:
            fn = cache[batch] = _jitted(program, batch)
        out, meta = fn(tree)
    else:
        out = execute(program, batch, tree, jit=False)
        meta = {"belief_vars": out.pop("belief_vars"), "refs": out.pop("refs")}
    raise_nonfinite(program, np.asarray(out["status"]), batch)
    result = Result(program, out, meta, batch)
    result.params_tree = tree  # the parameters this run used (for Result.free_energy)
    return result


def raise_nonfinite(program: Program, status: np.ndarray, batch: tuple[int, ...]) -> None:
    """Raise :class:`NonFiniteMessage` for the first failing step of a run's ``status`` (per
    batch element, :data:`OK` where every message was finite), naming its factor, edge and
    batch element."""
    if (status < _OK).any():
        flat = int(np.argmin(status))
        op = int(status.reshape(-1)[flat])
        factor, variable = program._op_names[op]
        where = np.unravel_index(flat, batch) if batch and status.size > 1 else ()
        at = f" at batch element {tuple(int(i) for i in where)}" if where else ""
        raise NonFiniteMessage(
            f"graph '{program.graph.name}': the message {factor} -> {variable} is not "
            f"finite{at} (a covariance or precision lost positive definiteness, or an "
            "improper message reached a rule that needs a proper one)")


def _jitted(program: Program, batch: tuple[int, ...]) -> Any:
    meta: dict[str, Any] = {}

    def traced(tree: dict[str, dict[str, Any]]) -> dict[str, Any]:
        out = execute(program, batch, tree, jit=True)
        meta["belief_vars"] = out.pop("belief_vars")
        meta["refs"] = out.pop("refs")
        return out

    compiled = jit(traced)

    def call(tree: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
        return compiled(tree), meta

    return call

