"""Compile-time checks that a schedule cannot be silently wrong.

:func:`check_schedule` refuses, with a :class:`ScheduleError` listing the missing messages,

- a step that consumes a variable→factor product lacking a message that a neighbouring
  factor of that variable never sent before the step (the product would silently treat
  that factor as uniform: a prior left out of a schedule). In an iterated schedule every
  message of the sweep is a declared initial message (uniform before the first sweep), so
  only messages that the sweep never computes count as missing;
- a :class:`~fgraph.schedule.Decide` on a variable whose belief lacks such a message,
  unless the schedule declares that variable's belief partial (``Schedule.partial``: the
  forward/filter builders and the planning schedules do);
- a max-product schedule over a factor family without max-product rules.

It returns the beliefs that stay incomplete after the schedule (variable → the factors that
never sent to it); :meth:`fgraph.core.Result.belief` refuses to read those unless declared
partial.
"""

from __future__ import annotations

from typing import Any

from fgraph.core.families import adapter
from fgraph.core.rules import RULES
from fgraph.core.rules.discrete_factor import MAX_SUFFIX
from fgraph.factors.evidence import Evidence
from fgraph.graph import FactorGraph
from fgraph.schedule import Decide, Schedule

__all__ = ["ScheduleError", "check_schedule", "incomplete_belief"]


class ScheduleError(ValueError):
    """A schedule consumes or reads a message that nothing computes."""


def _senders(graph: FactorGraph, variable: str, exclude: str | None = None) -> list[str]:
    return [f for f in graph.neighbors(variable)
            if f != exclude and not isinstance(graph.factors[f], Evidence)]


def check_schedule(graph: FactorGraph, schedule: Schedule) -> dict[str, list[str]]:
    """Check ``schedule`` on ``graph`` (see the module docstring); returns the incomplete
    beliefs, variable → the factors that never sent to it."""
    clamped = set(graph.clamped)
    if schedule.max_product:
        for st in schedule.messages():
            f = graph.factor(st.factor)
            key = adapter(f).role(f, f.role_of(st.variable)) + MAX_SUFFIX
            if (f.family, key) not in RULES:
                raise ScheduleError(f"schedule: factor '{f.name}' ({f.family}) has no "
                                    "max-product rule; max-product schedules take discrete "
                                    "factors only")
    sent: set[tuple[str, str]] = set()
    if schedule.iterative:
        sent = {(st.factor, st.variable) for st in schedule.messages()}
    for i, st in enumerate(schedule.steps):
        if isinstance(st, Decide):
            clamped.add(st.variable)
            if st.variable in schedule.partial:
                continue
            missing = [(f, st.variable) for f in _senders(graph, st.variable)
                       if (f, st.variable) not in sent]
            if missing:
                raise ScheduleError(
                    f"schedule step {i} ({st}): the belief of '{st.variable}' lacks the "
                    f"messages {_show(missing)} (no earlier step computes them); add them "
                    "or declare the belief partial (Schedule.with_partial)")
            continue
        f = graph.factor(st.factor)
        missing = []
        for u in f.inputs_for(st.variable):
            if u in clamped:
                continue
            missing += [(g, u) for g in _senders(graph, u, exclude=f.name) if (g, u) not in sent]
        if missing:
            when = "the sweep never computes them" if schedule.iterative else \
                "no earlier step computes them"
            raise ScheduleError(
                f"schedule step {i} ({st}): its input messages lack {_show(missing)} ({when}; "
                "the step would treat those factors as uniform)")
        if not schedule.iterative:
            sent.add((st.factor, st.variable))
    return {v: [f for f in _senders(graph, v) if (f, v) not in sent]
            for v in graph.variables if v not in clamped
            and any((f, v) not in sent for f in _senders(graph, v))}


def incomplete_belief(program: Any, variable: str) -> None:
    """Raise :class:`ScheduleError` if ``variable``'s belief lacks a factor's message and the
    schedule does not declare it partial."""
    missing = program.incomplete.get(variable)
    if missing and variable not in program.schedule.partial:
        raise ScheduleError(
            f"belief of '{variable}': the schedule never computes the messages "
            f"{_show([(f, variable) for f in missing])}, so this belief would treat those "
            "factors as uniform; add them or declare the belief partial "
            "(Schedule.with_partial)")


def _show(pairs: list[tuple[str, str]]) -> str:
    return ", ".join(f"{f} -> {v}" for f, v in pairs)
