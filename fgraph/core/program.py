"""``compile(graph, schedule)``: the typed intermediate form that the backend runs.

A :class:`Program` is a flat tuple of steps over integer message *slots*:

- :class:`MessageOp` — a factor's rule toward one edge, reading the slots of its incoming
  messages (a clamp, a product, a single message, or the uniform message);
- :class:`ProductOp` — a variable→factor message, the product of the messages the
  variable's other factors sent (formed once while its inputs are not rewritten:
  common-subexpression elimination at compile time);
- :class:`DecideOp` — clamp a variable at the mode of its belief (planning's decisions);
- :class:`FreeOp` — the product slots no later step reads (released by the eager backend);
- :class:`LoopOp` — the steps of one tied time slice, repeated over consecutive slices
  (compiled as one ``lax.scan``): found automatically where a graph built with
  :meth:`fgraph.FactorGraph.unroll` gives slices whose steps have the same signature
  (same families, same ties or parameter series, the same relative wiring);
- :class:`IterateOp` — a sweep repeated until the largest change of a normalised message
  is at most ``tol`` or ``max_iter`` sweeps ran, with optional damping (a schedule with
  ``max_iter > 1`` or a ``tol``: flooding / loopy belief propagation).

The semantics are those of :mod:`fgraph.schedule`: the message from a variable to a factor
is the clamp if the variable is observed or decided, else the product of the latest
messages its other factors sent (the uniform message if none has yet).
"""

from __future__ import annotations

from typing import Any

from fgraph.core.checks import check_schedule
from fgraph.core.families import adapter
from fgraph.core.missing import check_missing
from fgraph.core.ops import DecideOp, FreeOp, IterateOp, LoopOp, MessageOp, ProductOp
from fgraph.factors.evidence import Evidence
from fgraph.graph import FactorGraph
from fgraph.schedule import Decide, Schedule
from fgraph.variables import DiscreteVariable

__all__ = [
    "DecideOp",
    "FreeOp",
    "IterateOp",
    "LoopOp",
    "MessageOp",
    "ProductOp",
    "Program",
    "compile",
]


class Program:
    """A schedule compiled against a graph (see the module docstring); run it with
    :meth:`run` (jitted) or :meth:`run_eager`."""

    def __init__(self, graph: FactorGraph, schedule: Schedule) -> None:
        graph.validate()
        if not isinstance(schedule, Schedule):
            schedule = Schedule(tuple(schedule))
        self.graph = graph
        self.schedule = schedule
        self.ties: dict[str, list[str]] = {}
        self.series: dict[str, list[str]] = {}
        for name, f in graph.factors.items():
            adapter(f)  # raises for a family without rules
            if f.tie is not None and f.series is not None:
                raise ValueError(f"factor '{name}': is both tied ('{f.tie}') and in series "
                                 f"'{f.series[0]}'")
            if f.tie is not None:
                self.ties.setdefault(f.tie, []).append(name)
            if f.series is not None:
                self.series.setdefault(f.series[0], []).append(name)
        for group, members in (*self.ties.items(), *self.series.items()):
            if group in graph.factors or group in graph.variables:
                raise ValueError(f"tie or series '{group}' is also the name of a factor or "
                                 "variable")
            families = {graph.factors[m].family for m in members}
            if len(families) > 1:
                raise ValueError(f"tie or series '{group}' groups factors of different "
                                 f"families {sorted(families)}")
        if set(self.ties) & set(self.series):
            raise ValueError(f"names used both as a tie and a series: "
                             f"{sorted(set(self.ties) & set(self.series))}")
        for name, members in self.series.items():
            idx = sorted(graph.factors[m].series[1] for m in members)
            if idx != list(range(len(members))):
                raise ValueError(f"series '{name}': indices must be 0..{len(members) - 1} "
                                 f"once each, got {idx}")
            self.series[name] = sorted(members, key=lambda m: graph.factors[m].series[1])
        self.incomplete = check_schedule(graph, schedule)  # named errors before anything runs
        check_missing(graph)
        self.slot_key: list[tuple[Any, ...]] = []
        self._slot_index: dict[tuple[Any, ...], int] = {}
        self.home: list[tuple[int, Any] | None] = []
        flat, self.clamp, self.decisions, self.consts = self._flatten()
        self.message_slots = {k[1:]: s for s, k in enumerate(self.slot_key) if k[0] == "m"}
        self.incoming = {
            v: tuple(self.message_slots[(f, v)] for f in graph.neighbors(v)
                     if (f, v) in self.message_slots and f not in self._evidence)
            for v in graph.variables
        }
        if schedule.iterative:
            n_ev = len(self._evidence)
            once: tuple[int, ...] = ()
            if schedule.parallel:  # messages that read nothing (priors) are computed once
                once = tuple(k for k, op in enumerate(flat[n_ev:])
                             if isinstance(op, MessageOp) and not op.inputs)
                fixed = {flat[n_ev + k].out for k in once}
                self._iter_init = [s for s in self._iter_init if s not in fixed]
            init = tuple((s, self.slot_key[s][2]) for s in self._iter_init)
            self.ops = (*flat[:n_ev], IterateOp(tuple(flat[n_ev:]), init,
                                                float(schedule.tol or 0.0),
                                                schedule.max_iter, schedule.damping,
                                                schedule.parallel, once, schedule.residual))
        else:
            self.ops = _with_frees(self._loops(flat), self._products)
        self.n_slots = len(self.slot_key)

    # ----- slots --------------------------------------------------------------------------
    def _slot(self, key: tuple[Any, ...], home: tuple[int, Any] | None) -> int:
        s = self._slot_index.get(key)
        if s is None:
            s = self._slot_index[key] = len(self.slot_key)
            self.slot_key.append(key)
            self.home.append(home)
        return s

    def _slice(self, name: str) -> tuple[int, int] | None:
        return self.graph.slice_of.get(name)

    def _rel(self, s: int, t: int | None) -> tuple[Any, ...]:
        h = self.home[s]
        if h is None or t is None:
            return ("abs", s)
        return ("rel", h[0] - t, h[1])

    def _message_slot(self, f: str, v: str) -> int:
        sl = self._slice(f)
        home = None if sl is None else (sl[0], ("m", sl[1], self.graph.factors[f].role_of(v)))
        return self._slot(("m", f, v), home)

    # ----- flattening the schedule ---------------------------------------------------------
    def _flatten(self) -> tuple[list[Any], dict[str, int], list[tuple[str, int]], list[int]]:
        g, schedule = self.graph, self.schedule
        ops: list[Any] = []
        clamp: dict[str, int] = {}
        self._evidence = set()
        self._products: set[int] = set()
        for f in g.factors.values():
            if isinstance(f, Evidence):
                self._evidence.add(f.name)
                s = self._message_slot(f.name, f.edges[0])
                ops.append(MessageOp(f.name, f.edges[0], (), s))
                clamp[f.edges[0]] = s
        available: dict[str, list[int]] = {v: [] for v in g.variables}
        self._iter_init: list[int] = []
        if schedule.iterative:
            for st in schedule.messages():
                s = self._message_slot(st.factor, st.variable)
                if s not in available[st.variable]:
                    available[st.variable].append(s)
                    self._iter_init.append(s)
        consts: list[int] = []
        uniform: dict[str, int] = {}
        decisions: list[tuple[str, int]] = []
        written: dict[int, int] = {}
        products: dict[tuple[int, ...], tuple[int, int]] = {}
        count: dict[tuple[Any, ...], int] = {}

        def product_of(spec: tuple[int, ...], var: str, t: int | None) -> int:
            if len(spec) == 1:
                return spec[0]
            hit = products.get(spec)
            if hit is not None and all(written.get(j, -1) < hit[1] for j in spec):
                return hit[0]
            at = len(ops)
            local = ("p", tuple(self._rel(j, t) for j in spec))
            if t is None:
                s = self._slot(("p", spec, at), None)
            else:
                n = count.get((t, local), 0)
                count[(t, local)] = n + 1
                s = self._slot(("p", spec, at), (t, (*local, n)))
            self._products.add(s)
            ops.append(ProductOp(var, spec, s))
            products[spec] = (s, at)
            written[s] = at
            return s

        for i, st in enumerate(schedule.steps):
            where = f"schedule step {i} ({st})"
            if isinstance(st, Decide):
                g.variable(st.variable)
                if st.variable in clamp:
                    raise ValueError(f"{where}: variable '{st.variable}' is already clamped")
                spec = tuple(available[st.variable])
                if not spec:
                    raise ValueError(f"{where}: no message has reached '{st.variable}' yet")
                sl = self._slice(st.variable)
                t = None if sl is None else sl[0]
                inp = product_of(spec, st.variable, t)
                out = self._slot(("d", st.variable, i),
                                 None if sl is None else (t, ("d", sl[1])))
                ops.append(DecideOp(st.variable, inp, out))
                written[out] = len(ops) - 1
                clamp[st.variable] = out
                decisions.append((st.variable, out))
                continue
            factor = g.factor(st.factor)
            factor.rule(st.variable)  # raises for an unknown edge or a missing rule
            if not st.collapse:
                raise ValueError(f"{where}: fgraph.core moment-matches mixtures; it has no "
                                 "uncollapsed (collapse=False) messages yet")
            sl = self._slice(st.factor)
            t = None if sl is None else sl[0]
            specs = []
            marginals = adapter(factor).marginals
            inputs = factor.inputs_for(st.variable)
            if marginals:  # then the incoming messages on every edge, and its own latest
                inputs = (*inputs, *factor.edges)
            for u in inputs:
                if u in clamp:
                    specs.append(clamp[u])
                    continue
                others = tuple(s for s in available[u] if self.slot_key[s][1] != factor.name)
                if not others:
                    if u not in uniform:
                        usl = self._slice(u)
                        uniform[u] = self._slot(("u", u), None if usl is None
                                                else (usl[0], ("u", usl[1])))
                        consts.append(uniform[u])
                    specs.append(uniform[u])
                else:
                    specs.append(product_of(others, u, t))
            if marginals:
                specs.extend(self._own_message(factor.name, u, available, uniform, consts)
                             for u in factor.edges)
            out = self._message_slot(st.factor, st.variable)
            if out not in available[st.variable]:
                available[st.variable].append(out)
            ops.append(MessageOp(st.factor, st.variable, tuple(specs), out))
            written[out] = len(ops) - 1
        return ops, clamp, decisions, consts

    def _own_message(self, f: str, u: str, available: dict[str, list[int]],
                     uniform: dict[str, int], consts: list[int]) -> int:
        """Marginal inputs: the slot of the latest message ``f -> u`` (a rule multiplies it by
        the incoming message on ``u`` to form the marginal q(u)), the uniform message on ``u``
        while ``f`` has sent none."""
        s = self._slot_index.get(("m", f, u))
        if s is not None and s in available[u]:
            return s
        if u not in uniform:
            usl = self._slice(u)
            uniform[u] = self._slot(("u", u), None if usl is None else (usl[0], ("u", usl[1])))
            consts.append(uniform[u])
        return uniform[u]

    # ----- loops over tied slices ----------------------------------------------------------
    def _op_slice(self, op: Any) -> int | None:
        if isinstance(op, MessageOp):
            sl = self._slice(op.factor)
        else:
            sl = self.home[op.out]
        return None if sl is None else sl[0]

    def _signature(self, op: Any, t: int) -> tuple[Any, ...]:
        if isinstance(op, MessageOp):
            f = self.graph.factors[op.factor]
            group = (("tie", f.tie) if f.tie is not None else
                     ("series", f.series[0]) if f.series is not None else ("own", f.family))
            return ("m", group, self._slice(op.factor)[1], f.role_of(op.variable),
                    tuple(self._rel(s, t) for s in op.inputs), self._rel(op.out, t))
        if isinstance(op, ProductOp):
            return ("p", tuple(self._rel(s, t) for s in op.inputs), self._rel(op.out, t))
        return ("d", self._rel(op.input, t), self._rel(op.out, t))

    def _period(self, flat: list[Any], slices: list[int | None], i: int
                ) -> tuple[int, int] | None:
        """``(L, step)`` if the L steps from ``i`` repeat right after, every step moved by one
        slice (``step`` = ±1) with the same signature; the shortest such L. A period may span
        slices (e.g. a backward pass whose slice reads the next slice's observation)."""
        t0 = slices[i]
        sig = self._rel_signature
        L = 1
        while i + 2 * L <= len(flat):
            t = slices[i + L]
            if t is None or abs(t - t0) > 2:
                break
            step = t - t0
            if abs(step) == 1 and sig(flat[i + L], t0 + step) == sig(flat[i], t0) and all(
                    slices[i + L + k] is not None and slices[i + k] is not None
                    and slices[i + L + k] - slices[i + k] == step
                    and sig(flat[i + L + k], t0 + step) == sig(flat[i + k], t0)
                    for k in range(L)):
                return L, step
            L += 1
        return None

    def _rel_signature(self, op: Any, t_ref: int) -> tuple[Any, ...]:
        t = self._op_slice(op)
        return (t - t_ref, self._signature(op, t_ref))

    def _loops(self, flat: list[Any]) -> tuple[Any, ...]:
        """Replace each run of repeated slices by a :class:`LoopOp`: the steps from i that
        repeat (:meth:`_period`) form the body, and the run extends while the next L steps
        are the body moved by one more slice in the same direction."""
        slices = [self._op_slice(op) for op in flat]
        out: list[Any] = []
        before: set[int] = set(self.consts)
        sig = self._rel_signature
        i = 0
        while i < len(flat):
            loop, end = None, i + 1
            found = None if slices[i] is None else self._period(flat, slices, i)
            if found is not None:
                L, step = found
                t0 = slices[i]
                iters = [flat[i:i + L]]
                j = i + L
                while j + L <= len(flat) and all(
                        slices[j + k] is not None
                        and slices[j + k] == slices[i + k] + len(iters) * step
                        and sig(flat[j + k], t0 + len(iters) * step) == sig(flat[i + k], t0)
                        for k in range(L)):
                    iters.append(flat[j:j + L])
                    j += L
                loop = self._make_loop(iters, before)
                if loop is None and len(iters) > 2:  # the first slice may differ in wiring
                    first = {op.out for op in iters[0]}
                    loop = self._make_loop(iters[1:], before | first)
                    if loop is not None:
                        out.extend(iters[0])
                        before |= first
                if loop is not None:
                    end = j
            if loop is not None:
                out.append(loop)
                for op in flat[i:end]:
                    before.add(op.out)
            else:
                out.append(flat[i])
                before.add(flat[i].out)
            i = end
        return tuple(out)

    def _make_loop(self, iters: list[list[Any]], before: set[int]) -> LoopOp | None:
        n, body = len(iters), iters[0]
        writer = [{op.out: k for k, op in enumerate(ops)} for ops in iters]
        wiring: list[tuple[tuple[str, int], ...]] = []
        xs: list[tuple[int, ...]] = []
        carry_init: dict[int, int] = {}
        for k, op in enumerate(body):
            ins = op.inputs if not isinstance(op, DecideOp) else (op.input,)
            wires = []
            for p in range(len(ins)):
                col = [(it[k].inputs if not isinstance(it[k], DecideOp) else (it[k].input,))[p]
                       for it in iters]
                kinds = set()
                for j, s in enumerate(col):
                    k2 = writer[j].get(s)
                    if k2 is not None and k2 < k:
                        kinds.add(("local", k2))
                    elif j > 0 and s in writer[j - 1]:
                        kinds.add(("carry", writer[j - 1][s]))
                    elif any(s in writer[jj] for jj in range(j - 1)):
                        return None  # reads a slice two or more back
                    else:
                        kinds.add(("pre", 0))
                if len(kinds) == 1 and ("pre", 0) in kinds:
                    if not all(s in before for s in col):
                        return None
                    wires.append(("xs", len(xs)))
                    xs.append(tuple(col))
                elif len(kinds) == 2 and ("pre", 0) in kinds and all(
                        kd == "carry" for kd, _ in kinds - {("pre", 0)}):
                    (_, k2), = kinds - {("pre", 0)}
                    if col[0] not in before:
                        return None
                    if not all(s in writer[j - 1] for j, s in enumerate(col) if j > 0):
                        return None
                    if carry_init.get(k2, col[0]) != col[0]:
                        return None
                    carry_init[k2] = col[0]
                    wires.append(("carry", k2))
                elif len(kinds) == 1 and next(iter(kinds))[0] == "local":
                    wires.append(next(iter(kinds)))
                else:
                    return None
            wiring.append(tuple(wires))
        factors = tuple(tuple(it[k].factor for it in iters) if isinstance(op, MessageOp)
                        else None for k, op in enumerate(body))
        outs = tuple(tuple(it[k].out for it in iters) for k in range(len(body)))
        return LoopOp(n, tuple(body), tuple(wiring), tuple(sorted(carry_init.items())),
                      tuple(xs), outs, factors)

    # ----- views ---------------------------------------------------------------------------
    def describe(self) -> str:
        """The steps, one per line (loops and iterate blocks with their bodies indented)."""
        lines: list[str] = []

        def show(ops: tuple[Any, ...], indent: str) -> None:
            for op in ops:
                if isinstance(op, LoopOp):
                    lines.append(f"{indent}loop over {op.n} slices:")
                    show(op.body, indent + "  ")
                elif isinstance(op, IterateOp):
                    lines.append(f"{indent}iterate (tol={op.tol}, max_iter={op.max_iter}, "
                                 f"damping={op.damping}"
                                 + (f", residual={op.residual}" if op.residual else "")
                                 + "):")
                    show(op.body, indent + "  ")
                elif isinstance(op, MessageOp):
                    lines.append(f"{indent}message {op.factor} -> {op.variable}")
                elif isinstance(op, ProductOp):
                    lines.append(f"{indent}product on {op.variable} of {len(op.inputs)}")
                elif isinstance(op, DecideOp):
                    lines.append(f"{indent}decide {op.variable}")
                else:
                    lines.append(f"{indent}free {len(op.slots)}")

        show(self.ops, "")
        return "\n".join(lines)

    def is_discrete(self, variable: str) -> bool:
        return isinstance(self.graph.variable(variable), DiscreteVariable)

    def run(self, updates: Any = None, check: bool = True) -> Any:
        """Run the program compiled by ``jax.jit`` (see :func:`fgraph.core.backend.run`)."""
        from fgraph.core.backend import run

        return run(self, updates, check=check, jit=True)

    def function(self, params: Any) -> Any:
        """This program as a pure JAX function of the arrays named in ``params``
        (``{factor, tie or series: array names}``), every other parameter a constant: a
        :class:`fgraph.core.function.PureProgram`, for ``jax.jit`` / ``jax.vmap`` / ``jax.grad``
        and the caller's own ``jax.numpy`` code."""
        from fgraph.core.function import PureProgram

        return PureProgram(self, params)

    def run_eager(self, updates: Any = None, check: bool = True) -> Any:
        """Run the same rule source without ``jax.jit`` (debugging; same results)."""
        from fgraph.core.backend import run

        return run(self, updates, check=check, jit=False)


def _with_frees(ops: tuple[Any, ...], products: set[int]) -> tuple[Any, ...]:
    """``ops`` with a :class:`FreeOp` after the last top-level step that reads each product."""
    last: dict[int, int] = {}
    for i, op in enumerate(ops):
        if isinstance(op, LoopOp):
            reads = [s for col in op.xs for s in col] + [s for _, s in op.carry_init]
        elif isinstance(op, DecideOp):
            reads = [op.input]
        elif isinstance(op, MessageOp | ProductOp):
            reads = list(op.inputs)
        else:
            reads = []
        for s in reads:
            if s in products:
                last[s] = i
    frees: dict[int, list[int]] = {}
    for s, i in last.items():
        frees.setdefault(i, []).append(s)
    out: list[Any] = []
    for i, op in enumerate(ops):
        out.append(op)
        if i in frees:
            out.append(FreeOp(tuple(sorted(frees[i]))))
    return tuple(out)


def compile(graph: FactorGraph, schedule: Schedule) -> Program:
    """Resolve ``schedule`` on ``graph`` into a :class:`Program`."""
    return Program(graph, schedule)
