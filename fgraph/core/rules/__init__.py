"""The rule table: one small pure function per (factor family, edge, incoming message forms).

A rule is registered with :func:`rule` and looked up by :func:`lookup` on the *types* of the
incoming messages (the ReactiveMP habit)::

    @rule("LinearGaussian", "y", Gaussian)
    def to_output(p, x): ...

``p`` is the factor's parameters as arrays in the compiled layout (static dimensions first,
batch last, see :mod:`fgraph.core.linalg`); the positional messages are the incoming
messages on the edges the factor declares for that rule, in order. A registered type matches
its subclasses; among several matching signatures the most specific one wins (the smallest
total distance in the classes' method resolution orders). A rule may take keyword arguments
that the family's adapter fixes at compile time (``static``, e.g. which input of a
linear-Gaussian factor the message goes to). Rules hold no state: anything worth
memoising is shared by the compiler (a product that several rules read is formed once) and
by XLA (common subexpressions of one compiled program).

Importing this package registers the rules of every built-in family.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["RULES", "lookup", "rule"]

#: (family, role) -> list of (incoming types, function)
RULES: dict[tuple[str, str], list[tuple[tuple[type, ...], Callable[..., Any]]]] = {}


Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]


def rule(family: str, role: str, *types: type) -> Decorator:
    """Register the decorated function as the rule of ``family`` toward edge ``role`` for
    incoming messages of ``types`` (one per incoming edge, in the rule's order)."""

    def register(fn: Callable[..., Any]) -> Callable[..., Any]:
        entries = RULES.setdefault((family, role), [])
        if any(t == types for t, _ in entries):
            raise ValueError(f"rule {family} -> {role} for {[t.__name__ for t in types]} "
                             "is registered twice")
        entries.append((types, fn))
        return fn

    return register


def _distance(cls: type, target: type) -> int | None:
    try:
        return cls.__mro__.index(target)
    except ValueError:
        return None


def lookup(family: str, role: str, msgs: tuple[Any, ...], where: str) -> Callable[..., Any]:
    """The most specific rule of ``family`` toward ``role`` for these incoming messages;
    ``ValueError`` naming ``where`` (the factor and edge) and the registered signatures."""
    entries = RULES.get((family, role), [])
    best, best_score = None, None
    for types, fn in entries:
        if len(types) != len(msgs):
            continue
        score = 0
        for m, t in zip(msgs, types):
            dist = _distance(type(m), t)
            if dist is None:
                score = None
                break
            score += dist
        if score is not None and (best_score is None or score < best_score):
            best, best_score = fn, score
    if best is None:
        got = [type(m).__name__ for m in msgs]
        known = [[t.__name__ for t in types] for types, _ in entries] or "none"
        raise ValueError(f"{where}: no {family} rule toward '{role}' takes incoming {got}; "
                         f"registered: {known}")
    return best


# register the built-in families' rules
from fgraph.core.rules import (  # noqa: E402,F401
    discrete,
    discrete_factor,
    gaussian,
    learned,
    nonlinear,
    switching,
    vmp,
)
