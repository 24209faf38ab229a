"""The engine: run a schedule on a graph, returning messages, beliefs and decisions.

:func:`compile` resolves a schedule once into a :class:`Program`, a flat list of bound rule
calls over integer message slots; :meth:`Program.run` re-runs it on new parameters (new prior
means, evidence values, callback tables: ``updates={factor_name: {param: value}}``) without
re-validating the graph or the schedule. :func:`run` is ``compile(graph, schedule).run()``.

Semantics (see :mod:`fgraph.schedule`): a step ``Message(f, v)`` calls ``f``'s rule toward
``v`` on the variable→factor messages of ``f``'s other edges. The message from a variable u
to f is implicit: the clamp if u is observed (an Evidence factor) or decided, else the product
of the messages u's other factors have sent so far (a variable no other factor has reached
yet sends the uniform message). Which messages exist at each step is known when compiling, so
the run itself does no bookkeeping: such a product is a step of its own, and a product that
several rules read is formed once as long as none of its inputs is rewritten in between
(common-subexpression elimination at compile time). Every message carries leading batch
dimensions, so one run serves a whole batch (e.g. many agents or chains).

A belief is the product of all messages into a variable (the clamp, if clamped). Gaussian
beliefs come back in moment form when proper, canonical form otherwise.
"""

from __future__ import annotations

import gc
from collections.abc import Mapping
from functools import partial
from typing import Any

import numpy as np

from fgraph.categorical import Categorical, uniform
from fgraph.factors.evidence import Evidence, one_hot, point_mass_of
from fgraph.gaussian import (
    CanonicalGaussian,
    diffuse,
    to_canonical,
    to_moment,
)
from fgraph.graph import FactorGraph
from fgraph.products import multiply, multiply2
from fgraph.result import Result
from fgraph.schedule import Decide, Schedule
from fgraph.variables import DiscreteVariable, Variable

__all__ = ["Program", "Result", "compile", "multiply", "run"]


def _uniform(var: Variable) -> Any:
    if isinstance(var, DiscreteVariable):
        return uniform(var.support)
    return diffuse(var.dim)


def _decide(var: Variable, belief: Any) -> Any:
    """The clamp at the belief's mode: a point mass (Gaussian) or one-hot (discrete)."""
    if isinstance(var, DiscreteVariable):
        return one_hot(var, belief.mode_index())
    if isinstance(belief, CanonicalGaussian):
        belief = to_moment(belief, name=f"belief of '{var.name}' (to decide it)")
    return point_mass_of(belief.mean)


def _delta(a: Any, b: Any) -> float:
    """Largest change between two messages' parameters (for flooding convergence)."""
    if isinstance(a, Categorical):
        pa, pb = a.probs(), b.probs()
        return float(np.max(np.abs(pa - pb)))
    if type(a) is not type(b) or isinstance(a, CanonicalGaussian):
        ca = a if isinstance(a, CanonicalGaussian) else to_canonical(a)
        cb = b if isinstance(b, CanonicalGaussian) else to_canonical(b)
        return float(max(np.max(np.abs(ca.eta - cb.eta)), np.max(np.abs(ca.prec - cb.prec))))
    return float(max(np.max(np.abs(a.mean - b.mean)), np.max(np.abs(a.cov - b.cov))))


# --------------------------------------------------------------------------- compilation


class Program:
    """A schedule compiled against a graph: bound rules over integer message slots."""

    def __init__(self, graph: FactorGraph, schedule: Schedule) -> None:
        graph.validate()
        if not isinstance(schedule, Schedule):
            schedule = Schedule(tuple(schedule))
        if schedule.damping:
            raise ValueError("schedule: damping is run by fgraph.core.compile only")
        self.graph = graph
        self.schedule = schedule
        self.factor_names = list(graph.factors)
        findex = {n: i for i, n in enumerate(self.factor_names)}
        self._index = findex
        self.ties: dict[str, list[int]] = {}
        for n, f in graph.factors.items():
            if f.tie is not None:
                if f.tie in findex:
                    raise ValueError(f"factor '{n}': tie '{f.tie}' is also a factor's name")
                self.ties.setdefault(f.tie, []).append(findex[n])
        for tie, members in self.ties.items():
            kinds = {type(graph.factors[self.factor_names[j]]) for j in members}
            if len(kinds) > 1:
                raise ValueError(f"tie '{tie}': ties factors of different families {kinds}")
        self.slot_of: dict[tuple[str, str], int] = {}
        self._consts: list[tuple[int, Any]] = []
        clamp: dict[str, int] = {}
        self._evidence: list[tuple[int, int]] = []
        for f in graph.factors.values():
            if isinstance(f, Evidence):
                s = self._slot((f.name, f.edges[0]))
                self._evidence.append((s, findex[f.name]))
                clamp[f.edges[0]] = s
        self.evidence_slots = dict(clamp)
        available: dict[str, list[int]] = {v: [] for v in graph.variables}
        self._iter_init: list[tuple[int, Any]] = []
        if schedule.iterative:
            for st in schedule.messages():
                s = self._slot((st.factor, st.variable))
                if s not in available[st.variable]:
                    available[st.variable].append(s)
                    self._iter_init.append((s, _uniform(graph.variable(st.variable))))
        self._sender = {s: key[0] for key, s in self.slot_of.items()}
        uniform_slot: dict[str, int] = {}
        self.decisions: list[tuple[str, int]] = []
        steps: list[tuple[Any, int, tuple[int, ...], int, int]] = []
        written: dict[int, int] = {}  # slot -> index of the last step that writes it
        products: dict[tuple[int, ...], tuple[int, int]] = {}  # inputs -> (slot, step index)

        def product_of(spec: tuple[int, ...]) -> int:
            """The slot holding the product of the messages in ``spec``: a product step,
            or the slot of an earlier identical product whose inputs were not rewritten
            since (each distinct product is formed once between changes of its inputs)."""
            if len(spec) == 1:
                return spec[0]
            hit = products.get(spec)
            if hit is not None and all(written.get(j, -1) < hit[1] for j in spec):
                return hit[0]
            at = len(steps)
            slot = self._slot(("#product", spec, at))
            steps.append((_product_pair if len(spec) == 2 else _product_step, -1, spec, slot,
                          len(spec)))
            products[spec] = (slot, at)
            written[slot] = at
            return slot

        for i, st in enumerate(schedule.steps):
            where = f"schedule step {i} ({st})"
            if isinstance(st, Decide):
                var = graph.variable(st.variable)
                if st.variable in clamp:
                    raise ValueError(f"{where}: variable '{st.variable}' is already clamped")
                spec = tuple(available[st.variable])
                if not spec:
                    raise ValueError(f"{where}: no message has reached '{st.variable}' yet")
                out = self._slot(("#decide", st.variable, i))
                steps.append((partial(_decide_step, var), -1, (product_of(spec),), out, 1))
                written[out] = len(steps) - 1
                clamp[st.variable] = out
                self.decisions.append((st.variable, out))
                continue
            factor = graph.factor(st.factor)
            rule = factor.rule(st.variable)
            options = {"collapse": st.collapse} if "collapse" in rule.options else {}
            specs = []
            for u in factor.inputs_for(st.variable):
                if u in clamp:
                    specs.append(clamp[u])
                    continue
                others = tuple(s for s in available[u] if self._sender.get(s) != factor.name)
                if not others:
                    if u not in uniform_slot:
                        uniform_slot[u] = self._slot(("#uniform", u))
                        self._consts.append((uniform_slot[u], _uniform(graph.variable(u))))
                    specs.append(uniform_slot[u])
                else:
                    specs.append(product_of(others))
            out = self._slot((st.factor, st.variable))
            self._sender[out] = st.factor
            if out not in available[st.variable]:
                available[st.variable].append(out)
            fn = partial(rule.fn, **options) if options else rule.fn
            steps.append((fn, findex[st.factor], tuple(specs), out, len(specs)))
            written[out] = len(steps) - 1
        self.steps = _with_frees(steps, self._product_slots(), schedule.iterative)
        self.final_clamp = clamp
        self.incoming_slots = {
            v: tuple(self.slot_of[(f, v)] for f in graph.neighbors(v) if (f, v) in self.slot_of)
            for v in graph.variables
        }
        self.n_slots = len(self.slot_of)

    def _product_slots(self) -> set[int]:
        return {s for key, s in self.slot_of.items() if key[0] == "#product"}

    def _slot(self, key: tuple[Any, ...]) -> int:
        if key not in self.slot_of:
            self.slot_of[key] = len(self.slot_of)
        return self.slot_of[key]

    def prepared(
        self, updates: Mapping[str, Mapping[str, Any]] | None, check: bool = True
    ) -> list[Any]:
        """Per-factor prepared parameters, with ``updates`` applied (validated unless
        ``check=False``)."""
        factors = self.graph.factors
        prep = [factors[n].prepared for n in self.factor_names]
        if updates:
            index = self._index
            for name, upd in updates.items():
                i = index.get(name)
                if i is not None:
                    prep[i] = factors[name].with_params(check, **upd)
                    continue
                members = self.ties.get(name)
                if members is None:
                    raise ValueError(
                        f"updates: graph '{self.graph.name}' has no factor or tie '{name}'"
                    )
                shared = factors[self.factor_names[members[0]]].with_params(check, **upd)
                for j in members:
                    prep[j] = shared
        return prep

    def run(
        self, updates: Mapping[str, Mapping[str, Any]] | None = None, check: bool = True
    ) -> Result:
        """Run the compiled schedule; ``updates`` replace factor parameters for this run.

        ``check=False`` skips validating the updates (for callers that validated them).
        """
        paused = gc.isenabled()  # see `_execute`: no cycles are made, so pause the cyclic GC
        if paused:
            gc.disable()
        try:
            return self._run(updates, check)
        finally:
            if paused:
                gc.enable()

    def _run(self, updates: Mapping[str, Mapping[str, Any]] | None, check: bool) -> Result:
        prep = self.prepared(updates, check)
        prep.append(None)  # the parameters of a Decide step (factor index -1)
        msgs: list[Any] = [None] * self.n_slots
        for s, m in self._consts:
            msgs[s] = m
        for s, fi in self._evidence:
            msgs[s] = prep[fi].message
        for s, m in self._iter_init:
            msgs[s] = m
        steps = self.steps
        if not self.schedule.iterative:
            _execute(steps, msgs, prep)
            return Result(self, msgs, iterations=1, converged=None)
        tol = self.schedule.tol if self.schedule.tol is not None else 0.0
        converged = False
        it = 0
        for it in range(1, self.schedule.max_iter + 1):  # noqa: B007
            change = _execute(steps, msgs, prep, track=True)
            if change <= tol:
                converged = True
                break
        return Result(self, msgs, iterations=it, converged=converged)


def _with_frees(steps: list, products: set[int], iterative: bool) -> list:
    """The steps with, for each, the product slots it reads for the last time (released after
    it). A variable→factor product is internal to the run (a :class:`Result` reads only the
    factors' messages and the clamps), so it is dropped as soon as its readers ran: with a
    large batch its arrays (e.g. 1000 × 4 × 4) are freed while still in cache and the next
    rule's outputs reuse that memory, instead of each product staying alive until the run
    ends. An iterated schedule keeps them (its steps run again)."""
    last: dict[int, int] = {}
    if not iterative:
        for i, (_, _, specs, _, _) in enumerate(steps):
            for s in specs:
                if s in products:
                    last[s] = i
    frees: list[list[int]] = [[] for _ in steps]
    for s, i in last.items():
        frees[i].append(s)
    return [(*step, tuple(free)) for step, free in zip(steps, frees)]


def _decide_step(var: Variable, prep: Any, belief: Any) -> Any:
    return _decide(var, belief)


def _product_step(prep: Any, *msgs: Any) -> Any:
    """A variable→factor message: the product of the messages the variable's other factors
    sent (a step of its own, so that a product several rules read is formed once)."""
    return multiply(list(msgs))


def _product_pair(prep: Any, a: Any, b: Any) -> Any:
    """:func:`_product_step` of two messages (the chain case), without packing them."""
    return multiply2(a, b)


def _execute(steps: list, msgs: list, prep: list, track: bool = False) -> float:
    """Run the bound steps over the message slots.

    A long chain keeps thousands of message objects alive in ``msgs``; Python's cyclic
    garbage collector would rescan them on every collection although the run creates no
    reference cycles (reference counting frees every temporary). :meth:`Program.run`
    therefore pauses the cyclic collector for the run and restores it afterwards, which
    takes 10–25 % off a 1000-step smoother.
    """
    change = 0.0
    for fn, fi, specs, out, arity, free in steps:
        # every input is one slot (products are steps of their own): dispatch by arity
        # without building an argument list
        if arity == 1:
            new = fn(prep[fi], msgs[specs[0]])
        elif arity == 2:
            new = fn(prep[fi], msgs[specs[0]], msgs[specs[1]])
        elif arity == 0:
            new = fn(prep[fi])
        else:
            new = fn(prep[fi], *[msgs[s] for s in specs])
        if track and msgs[out] is not None:
            change = max(change, _delta(msgs[out], new))
        msgs[out] = new
        if free:
            for s in free:
                msgs[s] = None
    return change


def compile(graph: FactorGraph, schedule: Schedule) -> Program:
    """Resolve ``schedule`` on ``graph`` once into a re-runnable :class:`Program`."""
    return Program(graph, schedule)


def run(
    graph: FactorGraph,
    schedule: Schedule,
    updates: Mapping[str, Mapping[str, Any]] | None = None,
) -> Result:
    """Compile and run ``schedule`` once."""
    return Program(graph, schedule).run(updates)
