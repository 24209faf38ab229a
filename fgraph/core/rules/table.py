"""The rule table itself: registration by :func:`rule`, dispatch by :func:`lookup` (see
:mod:`fgraph.core.rules`)."""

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
