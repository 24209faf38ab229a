"""The steps of a compiled program (the typed intermediate form of :mod:`fgraph.core.program`).

Plain frozen records over integer message slots; :mod:`fgraph.core.program` builds them and
:mod:`fgraph.core.backend` runs them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["DecideOp", "FreeOp", "IterateOp", "LoopOp", "MessageOp", "ProductOp"]


@dataclass(frozen=True)
class MessageOp:
    """``out = rule(params(factor), *inputs)``, the rule of ``factor`` toward ``variable``."""

    factor: str
    variable: str
    inputs: tuple[int, ...]
    out: int


@dataclass(frozen=True)
class ProductOp:
    """``out = product(inputs)``: a variable→factor message on ``variable``."""

    variable: str
    inputs: tuple[int, ...]
    out: int


@dataclass(frozen=True)
class DecideOp:
    """``out = clamp at the mode of belief(input)`` on ``variable``."""

    variable: str
    input: int
    out: int


@dataclass(frozen=True)
class FreeOp:
    """Release ``slots`` (no later step reads them)."""

    slots: tuple[int, ...]


@dataclass(frozen=True)
class LoopOp:
    """``body`` (the steps of the first slice) run for ``n`` consecutive slices.

    ``wiring[k][p]`` says where input ``p`` of body step ``k`` comes from: ``("local", k')``
    (step k' of the same slice), ``("carry", k')`` (step k' of the previous slice; in the
    first slice the slot ``carry_init[k']``) or ``("xs", i)`` (slot ``xs[i][j]`` written before
    the loop, in slice j). ``outs[k]`` are the n slots step k writes, ``factors[k]`` the n
    factors whose parameters it uses (``None`` for products and decisions).
    """

    n: int
    body: tuple[Any, ...]
    wiring: tuple[tuple[tuple[str, int], ...], ...]
    carry_init: tuple[tuple[int, int], ...]
    xs: tuple[tuple[int, ...], ...]
    outs: tuple[tuple[int, ...], ...]
    factors: tuple[tuple[str, ...] | None, ...]


@dataclass(frozen=True)
class IterateOp:
    """``body`` repeated until the largest change of its normalised messages is at most
    ``tol`` (or ``max_iter`` sweeps), each new message damped as ``(1 − damping) new +
    damping old``; the slots ``init`` start as the uniform message of their variable.
    ``residual`` k > 0 (with ``parallel``): each sweep computes every message from the current
    ones but commits, per batch element, only the k with the largest change (residual belief
    propagation)."""

    body: tuple[Any, ...]
    init: tuple[tuple[int, str], ...]
    tol: float
    max_iter: int
    damping: float
    parallel: bool = False
    once: tuple[int, ...] = ()  # body steps that read nothing: computed before the sweeps
    residual: int = 0  # messages committed per sweep and batch element (0: all)


def _walk(ops: tuple[Any, ...]):
    for op in ops:
        if isinstance(op, LoopOp | IterateOp):
            yield op
            yield from _walk(op.body)
        else:
            yield op
