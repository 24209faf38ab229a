"""Schedules: explicit ordered lists of message updates and decisions.

A :class:`Schedule` is a tuple of steps:

- :class:`Message` ``(factor, variable)``: recompute the factor→variable message with the
  factor's rule toward ``variable``. Its inputs, the variable→factor messages on the factor's
  other edges, are *implicit*: the product of the latest messages that the variable's other
  factors have sent so far (or the clamp, if the variable is observed or decided). A schedule
  therefore lists only factor→variable updates.
- :class:`Decide` ``(variable)``: take the mode of the variable's current belief (the product
  of all its incoming messages) and clamp the variable there from then on: planning's u* and
  k* (``argmax q(u_τ)``, ``argmax q(k_{τ+1})`` of the paper's Sec. III-C).

Evidence factors need no step: their clamps are in place before the first step.

Builders: :func:`forward_schedule`, :func:`backward_schedule` and
:func:`forward_backward_schedule` on a chain of variables, :func:`tree_schedule` (every message
of a tree, exact marginals everywhere) and :func:`flooding_schedule` (all messages, repeated
until the largest change is below ``tol`` or ``max_iter`` sweeps; for loopy graphs).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

from fgraph.factors.evidence import Evidence
from fgraph.graph import FactorGraph

__all__ = [
    "Decide",
    "Message",
    "Schedule",
    "backward_schedule",
    "flooding_schedule",
    "forward_backward_schedule",
    "forward_schedule",
    "residual_schedule",
    "tree_schedule",
]


@dataclass(frozen=True)
class Message:
    """Update the message from ``factor`` to ``variable``.

    ``collapse`` applies to rules whose exact message is a mixture (the switching
    observation): True moment-matches it; False (keep the mixture) is refused by the compiler,
    which has no mixture messages, and drawn unmarked by :mod:`fgraph.render`.
    """

    factor: str
    variable: str
    collapse: bool = True

    def __str__(self) -> str:
        return f"{self.factor} -> {self.variable}"


@dataclass(frozen=True)
class Decide:
    """Clamp ``variable`` at the mode of its current belief."""

    variable: str

    def __str__(self) -> str:
        return f"decide {self.variable}"


Step = Message | Decide


@dataclass(frozen=True)
class Schedule:
    """An ordered tuple of steps, run once (``max_iter=1``) or repeated as sweeps until the
    largest message change is below ``tol`` (at most ``max_iter`` sweeps). ``damping`` α
    (0 ≤ α < 1, iterated schedules of :mod:`fgraph.core` only) replaces each new normalised
    message by ``(1 − α) new + α old``: in probabilities for categoricals, in canonical
    (natural) parameters for Gaussians."""

    steps: tuple[Step, ...]
    max_iter: int = 1
    tol: float | None = None
    damping: float = 0.0
    #: max-product (MAP) rules instead of sum-product (discrete graphs, :mod:`fgraph.core`)
    max_product: bool = False
    #: iterated schedules: every message of a sweep computed from the previous sweep's
    #: messages (parallel / Jacobi updates, as pgmpy and PGMax do) instead of in order
    parallel: bool = False
    #: variables whose beliefs this schedule leaves partial on purpose (a filter's); reading
    #: the belief of any other variable that a factor never sent to is refused
    partial: frozenset[str] = frozenset()
    #: residual belief propagation (iterated, parallel schedules): each sweep computes every
    #: message from the current ones and commits only the ``residual`` messages whose change
    #: is largest, per batch element (0: commit all, plain flooding)
    residual: int = 0

    def __post_init__(self) -> None:
        steps = tuple(self.steps)
        for i, s in enumerate(steps):
            if not isinstance(s, (Message, Decide)):
                raise ValueError(f"schedule step {i}: expected Message or Decide, got {s!r}")
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "partial", frozenset(self.partial))
        if self.parallel and not self.iterative:
            raise ValueError("schedule: parallel applies to iterated schedules only")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
            raise ValueError(f"schedule: max_iter must be an int, got {self.max_iter!r}")
        if self.max_iter < 1:
            raise ValueError(f"schedule: max_iter must be >= 1, got {self.max_iter}")
        if self.tol is not None and not self.tol >= 0:
            raise ValueError(f"schedule: tol must be >= 0, got {self.tol}")
        if not 0.0 <= self.damping < 1.0:
            raise ValueError(f"schedule: damping must be in [0, 1), got {self.damping}")
        if self.damping and not self.iterative:
            raise ValueError("schedule: damping applies to iterated schedules only")
        if isinstance(self.residual, bool) or not isinstance(self.residual, int) \
                or self.residual < 0:
            raise ValueError(f"schedule: residual must be an int >= 0, got {self.residual!r}")
        if self.residual and not (self.iterative and self.parallel):
            raise ValueError("schedule: residual applies to iterated parallel schedules only "
                             "(use residual_schedule)")
        if self.iterative and any(isinstance(s, Decide) for s in steps):
            raise ValueError("schedule: Decide steps are not allowed in an iterated schedule")

    @property
    def iterative(self) -> bool:
        """Repeated sweeps from uniform messages with a convergence check (flooding)."""
        return self.max_iter > 1 or self.tol is not None

    def __iter__(self) -> Iterator[Step]:
        return iter(self.steps)

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, i: int) -> Step:
        return self.steps[i]

    def __add__(self, other: Schedule | Sequence[Step]) -> Schedule:
        if isinstance(other, Schedule):
            if self.iterative or other.iterative:
                raise ValueError("schedule: iterated schedules cannot be concatenated")
            if self.max_product != other.max_product:
                raise ValueError("schedule: a max-product and a sum-product schedule cannot "
                                 "be concatenated")
            return Schedule((*self.steps, *other.steps), max_product=self.max_product,
                            partial=self.partial | other.partial)
        return Schedule((*self.steps, *tuple(other)), max_product=self.max_product,
                        partial=self.partial)

    def as_max_product(self) -> Schedule:
        """The same steps with max-product (MAP) rules: beliefs are max-marginals."""
        return replace(self, max_product=True)

    def with_partial(self, variables: Sequence[str]) -> Schedule:
        """The same schedule declaring ``variables``' beliefs partial (see ``partial``)."""
        return replace(self, partial=self.partial | frozenset(variables))

    def messages(self) -> tuple[Message, ...]:
        """The message steps, in order."""
        return tuple(s for s in self.steps if isinstance(s, Message))


# --------------------------------------------------------------------------- tree collection


def _collect(
    graph: FactorGraph, factor: str, variable: str, emitted: set[tuple[str, str]],
    out: list[Step], clamped: frozenset[str],
) -> None:
    """Append (post-order) every message a tree needs to compute factor → variable.

    Iterative depth-first search; raises ``ValueError`` on a cycle.
    """
    stack: list[tuple[str, str, bool]] = [(factor, variable, False)]
    active: set[tuple[str, str]] = set()
    while stack:
        f, v, expanded = stack.pop()
        key = (f, v)
        if key in emitted:
            continue
        if expanded:
            active.discard(key)
            emitted.add(key)
            out.append(Message(f, v))
            continue
        if key in active:
            raise ValueError(
                f"graph '{graph.name}': the message {f} -> {v} depends on itself (the graph "
                "has a cycle); use flooding_schedule for loopy graphs"
            )
        active.add(key)
        stack.append((f, v, True))
        fac = graph.factor(f)
        for u in fac.inputs_for(v):
            if u in clamped:
                continue
            for g in graph.neighbors(u):
                if g != f and (g, u) not in emitted:
                    if (g, u) in active:
                        raise ValueError(
                            f"graph '{graph.name}': the message {g} -> {u} depends on itself "
                            "(the graph has a cycle); use flooding_schedule for loopy graphs"
                        )
                    stack.append((g, u, False))


def _link(graph: FactorGraph, a: str, b: str) -> set[str]:
    shared = set(graph.neighbors(a)) & set(graph.neighbors(b))
    if not shared:
        raise ValueError(f"graph '{graph.name}': chain variables '{a}' and '{b}' share no factor")
    return shared


def _chain_pass(
    graph: FactorGraph, chain: Sequence[str], emitted: set[tuple[str, str]], reverse: bool
) -> list[Step]:
    chain = list(chain)
    if not chain:
        raise ValueError(f"graph '{graph.name}': the chain is empty")
    for v in chain:
        graph.variable(v)
    order = range(len(chain) - 1, -1, -1) if reverse else range(len(chain))
    out: list[Step] = []
    clamped = graph.clamped
    for t in order:
        ahead = t - 1 if reverse else t + 1
        skip = _link(graph, chain[t], chain[ahead]) if 0 <= ahead < len(chain) else set()
        for f in graph.neighbors(chain[t]):
            if f not in skip and not isinstance(graph.factors[f], Evidence):
                _collect(graph, f, chain[t], emitted, out, clamped)
    return out


def forward_schedule(graph: FactorGraph, chain: Sequence[str]) -> Schedule:
    """Filtering order on the chain ``chain`` (variable names, in time order): at each t,
    every message into ``chain[t]`` except the one from the next link (a Kalman filter or
    HMM forward pass on a tree-structured slice)."""
    return Schedule(tuple(_chain_pass(graph, chain, set(), reverse=False)),
                    partial=frozenset(chain))


def backward_schedule(graph: FactorGraph, chain: Sequence[str]) -> Schedule:
    """The mirror of :func:`forward_schedule`: from the chain's end back to its start."""
    return Schedule(tuple(_chain_pass(graph, chain, set(), reverse=True)),
                    partial=frozenset(chain))


def forward_backward_schedule(graph: FactorGraph, chain: Sequence[str]) -> Schedule:
    """Forward pass, then the backward pass reusing the side messages already computed:
    afterwards every chain variable's belief is its exact marginal (RTS smoother, HMM
    forward–backward) on a tree."""
    emitted: set[tuple[str, str]] = set()
    fwd = _chain_pass(graph, chain, emitted, reverse=False)
    bwd = _chain_pass(graph, chain, emitted, reverse=True)
    return Schedule((*fwd, *bwd))


def tree_schedule(graph: FactorGraph) -> Schedule:
    """Every factor→variable message of a tree (Evidence excluded) in a valid order, so
    that every belief is exact; ``ValueError`` if the graph has a cycle."""
    graph.validate()
    emitted: set[tuple[str, str]] = set()
    out: list[Step] = []
    clamped = graph.clamped
    for v in graph.variables:
        for f in graph.neighbors(v):
            if not isinstance(graph.factors[f], Evidence):
                _collect(graph, f, v, emitted, out, clamped)
    return Schedule(tuple(out))


def flooding_schedule(
    graph: FactorGraph, max_iter: int = 100, tol: float = 1e-10, damping: float = 0.0,
    *, parallel: bool = False, max_product: bool = False,
) -> Schedule:
    """Loopy belief propagation: one sweep updates every factor→variable message
    (declaration order, Evidence excluded); sweeps repeat until the largest change of any
    normalised message is at most ``tol`` or ``max_iter`` sweeps ran (then the run warns and
    reports ``converged=False``). Messages start uniform; ``damping``, ``parallel`` and
    ``max_product`` as in :class:`Schedule`."""
    graph.validate()
    steps = tuple(
        Message(f.name, v)
        for f in graph.factors.values()
        if not isinstance(f, Evidence)
        for v in f.edges
        if f.role_of(v) in f.rules()  # edges without a rule only receive
    )
    return Schedule(steps, max_iter=max_iter, tol=tol, damping=damping, parallel=parallel,
                    max_product=max_product)


def residual_schedule(
    graph: FactorGraph, updates: int = 1, max_iter: int | None = None, tol: float = 1e-10,
    damping: float = 0.0, *, max_product: bool = False,
) -> Schedule:
    """Residual belief propagation (Elidan, McGraw and Koller, 2006): the messages of
    :func:`flooding_schedule`, but each sweep commits only the ``updates`` messages whose
    new value differs most from the current one (per batch element; ties commit together),
    so that the messages far from their fixed point are updated first. ``updates=1`` is
    residual BP exactly; larger values commit more messages per sweep.

    Every sweep computes all candidate messages from the current ones (one vectorised
    flooding sweep), so a sweep costs what a parallel flooding sweep costs and the run stops
    when no message would change by more than ``tol`` (the same convergence test as
    flooding); ``max_iter`` counts sweeps, by default enough for every message to be
    committed 100 times. ``damping`` applies to the committed messages."""
    if isinstance(updates, bool) or not isinstance(updates, int) or updates < 1:
        raise ValueError(f"residual_schedule: updates must be an int >= 1, got {updates!r}")
    base = flooding_schedule(graph, max_iter=2, tol=tol, damping=damping, parallel=True,
                             max_product=max_product)
    if max_iter is None:
        n = len(base.steps)
        max_iter = max(100, -(-100 * n // min(updates, n)))
    return replace(base, max_iter=max_iter, residual=updates)
