"""Numbering a drawing's schedule: the steps of each named pass, with their numbers and colour.

A drawing shows one schedule, split into named passes (the planner's backward pass, forward
pass for u, forward pass for k). Numbers run continuously over the whole schedule: given only
the passes, in the order the passes are listed; given the schedule as well, in the schedule's
order, each pass then being a subsequence of it and every step belonging to exactly one pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from fgraph.graph import FactorGraph
from fgraph.schedule import Decide, Message, Schedule

__all__ = ["PALETTE", "NumberedPass", "PassesLike", "number_passes"]

# Okabe–Ito colours (distinguishable under the common colour-vision deficiencies)
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")

PassesLike = Mapping[str, Schedule] | Sequence[tuple[str, Schedule]]


@dataclass(frozen=True)
class NumberedPass:
    """One pass of a drawing: its name, colour and ``(number, step)`` pairs in order."""

    name: str
    colour: str
    steps: tuple[tuple[int, Message | Decide], ...]


def _check_step(graph: FactorGraph, where: str, step: object) -> Message | Decide:
    if isinstance(step, Message):
        try:
            graph.factor(step.factor).role_of(step.variable)
        except ValueError as err:
            raise ValueError(f"render: {where} ({step}): {err}") from None
    elif isinstance(step, Decide):
        try:
            graph.variable(step.variable)
        except ValueError as err:
            raise ValueError(f"render: {where} ({step}): {err}") from None
    else:
        raise ValueError(f"render: {where}: expected a Message or Decide, got {step!r}")
    return step


def _parts(passes: PassesLike) -> list[tuple[str, tuple[Message | Decide, ...]]]:
    items = list(passes.items()) if isinstance(passes, Mapping) else list(passes)
    if not items:
        raise ValueError("render: passes is empty")
    out, seen = [], set()
    for i, item in enumerate(items):
        if not (isinstance(item, tuple) and len(item) == 2):
            raise ValueError(f"render: passes[{i}] must be a (name, Schedule) pair, got {item!r}")
        name, sched = item
        if not isinstance(name, str) or not name:
            raise ValueError(f"render: passes[{i}]: the name must be a non-empty string")
        if name in seen:
            raise ValueError(f"render: pass name {name!r} is used twice")
        seen.add(name)
        steps = tuple(sched.steps if isinstance(sched, Schedule) else sched)
        out.append((name, steps))
    return out


def number_passes(
    graph: FactorGraph, schedule: Schedule | None = None, passes: PassesLike | None = None
) -> tuple[NumberedPass, ...]:
    """The numbered passes of a drawing (empty without a schedule); ``ValueError`` naming the
    pass, step and culprit when a step is not in the graph or the passes do not split the
    schedule."""
    if passes is None:
        if schedule is None:
            return ()
        parts = [("schedule", tuple(schedule.steps))]
    else:
        parts = _parts(passes)
    for name, steps in parts:
        for i, step in enumerate(steps):
            _check_step(graph, f"pass {name!r} step {i}", step)
    if len(parts) > len(PALETTE):
        raise ValueError(f"render: at most {len(PALETTE)} passes can be coloured, got {len(parts)}")
    if schedule is None or passes is None:
        numbered, n = [], 0
        for p, (name, steps) in enumerate(parts):
            numbered.append(NumberedPass(name, PALETTE[p], tuple(
                (n + i + 1, s) for i, s in enumerate(steps))))
            n += len(steps)
        return tuple(numbered)
    full = tuple(schedule.steps)
    claimed = [False] * len(full)
    numbered = []
    for p, (name, steps) in enumerate(parts):
        out, pos = [], -1
        for i, step in enumerate(steps):
            pos = next((j for j in range(pos + 1, len(full))
                        if not claimed[j] and full[j] == step), None)
            if pos is None:
                raise ValueError(f"render: pass {name!r} step {i} ({step}) is not in the "
                                 "schedule after the pass's previous step")
            claimed[pos] = True
            out.append((pos + 1, step))
        numbered.append(NumberedPass(name, PALETTE[p], tuple(out)))
    left = [j for j, c in enumerate(claimed) if not c]
    if left:
        shown = ", ".join(f"{j + 1} ({full[j]})" for j in left[:4])
        raise ValueError(f"render: schedule steps {shown}{', ...' if len(left) > 4 else ''} "
                         "belong to no pass")
    return tuple(numbered)
