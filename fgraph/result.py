"""What a run of a compiled schedule returns: messages, beliefs and decisions."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from fgraph.products import belief_of, concat, stack, take
from fgraph.variables import DiscreteVariable, Variable

if TYPE_CHECKING:
    from fgraph.engine import Program

__all__ = ["Result"]


def _decision_value(var: Variable, clamp: Any) -> Any:
    if isinstance(var, DiscreteVariable):
        return clamp.mode()
    return clamp.mean


#: the core ndim of each field of a message or clamp (see :meth:`Result.stacked`)
FIELD_CORE = {"mean": 1, "eta": 1, "log_p": 1, "cov": 2, "prec": 2, "index": 0}


def stack_fields(values: list[np.ndarray], field: str) -> np.ndarray:
    """Arrays of one field, broadcast to their common batch and stacked after it."""
    core = FIELD_CORE[field]
    lead = np.broadcast_shapes(*[v.shape[:v.ndim - core] for v in values])
    values = [np.broadcast_to(v, (*lead, *v.shape[v.ndim - core:])) for v in values]
    return np.stack(values, axis=len(lead))


class Result:
    """What a run produced: messages by (factor, variable), beliefs, decisions."""

    def __init__(self, program: Program, msgs: list[Any], iterations: int,
                 converged: bool | None) -> None:
        self._program = program
        self._msgs = msgs
        self.iterations = iterations
        self.converged = converged
        self._beliefs: dict[str, Any] = {}

    @property
    def messages(self) -> dict[tuple[str, str], Any]:
        """Every factor→variable message computed (and the Evidence clamps)."""
        return {
            key: self._msgs[s]
            for key, s in self._program.slot_of.items()
            if not str(key[0]).startswith("#") and self._msgs[s] is not None
        }

    def message(self, factor: str, variable: str) -> Any:
        """The message from ``factor`` to ``variable`` (ValueError if never computed)."""
        s = self._program.slot_of.get((factor, variable))
        if s is None or self._msgs[s] is None:
            raise ValueError(f"no message {factor} -> {variable} was computed by this schedule")
        return self._msgs[s]

    @property
    def decisions(self) -> dict[str, Any]:
        """Decided values by variable: the mode vector (Gaussian) or label (discrete)."""
        graph = self._program.graph
        return {
            v: _decision_value(graph.variable(v), self._msgs[s])
            for v, s in self._program.decisions
        }

    def clamp(self, variable: str) -> Any:
        """The clamp on a decided or observed ``variable`` at the end of the run: a point
        mass (Gaussian; its ``mean`` is the value) or a one-hot categorical (its ``index``
        is the support index). ``ValueError`` if the variable was never clamped."""
        s = self._program.final_clamp.get(variable)
        if s is None or self._msgs[s] is None:
            self._program.graph.variable(variable)  # raises for an unknown name
            raise ValueError(f"variable '{variable}' is neither observed nor decided")
        return self._msgs[s]

    def stacked(self, items: list[tuple[str, str] | str], field: str) -> np.ndarray:
        """Field ``field`` (``mean``, ``cov``, ``eta``, ``prec``, ``log_p`` or ``index``) of
        the messages ``(factor, variable)`` or clamps (a variable's name) in ``items``,
        broadcast to one batch and stacked along a new axis after it:
        ``(..., len(items), *core)`` (e.g. a horizon's controls ``(..., T, 2)``)."""
        return stack_fields([getattr(self.message(*it) if isinstance(it, tuple)
                                     else self.clamp(it), field) for it in items], field)

    def _incoming(self, variable: str) -> tuple[bool, list[Any]]:
        prog = self._program
        s = prog.final_clamp.get(variable)
        if s is not None:
            return True, [self._msgs[s]]
        slots = prog.incoming_slots.get(variable)
        if slots is None:
            prog.graph.variable(variable)  # raises for an unknown name
            slots = ()
        msgs = self._msgs
        incoming = [msgs[i] for i in slots if msgs[i] is not None]
        if not incoming:
            raise ValueError(f"no message reached variable '{variable}' in this schedule")
        return False, incoming

    def belief(self, variable: str) -> Any:
        """Product of all messages into ``variable`` (its clamp if observed or decided).

        Categorical beliefs are normalised; Gaussian beliefs are in moment form when proper.
        """
        if variable in self._beliefs:
            return self._beliefs[variable]
        var = self._program.graph.variable(variable)
        clamped, incoming = self._incoming(variable)
        out = incoming[0] if clamped else belief_of(var, incoming)
        self._beliefs[variable] = out
        return out

    def stacked_beliefs(self, variables: list[str]) -> Any:
        """The beliefs of ``variables`` stacked along a new last batch axis: a Gaussian with
        mean (..., n, d) and covariance (..., n, d, d), or a categorical (..., n, S).

        When the variables' incoming messages have the same types and shapes (a chain's
        time steps), all products are computed in one stacked call.
        """
        if not variables:
            raise ValueError("stacked_beliefs: needs at least one variable")
        graph = self._program.graph
        by_pattern: dict[tuple[Any, ...], list[int]] = {}
        groups = [self._incoming(v) for v in variables]
        for i, (clamped, msgs) in enumerate(groups):
            key = (clamped, *[m.__class__ for m in msgs])  # shapes may differ: broadcast
            by_pattern.setdefault(key, []).append(i)
        parts, order = [], []
        for (clamped, *_), idx in by_pattern.items():
            n_msgs = len(groups[idx[0]][1])
            stacked = [stack([groups[i][1][j] for i in idx]) for j in range(n_msgs)]
            var = graph.variable(variables[idx[0]])
            parts.append(stacked[0] if clamped else belief_of(var, stacked))
            order.extend(idx)
        if len({p.__class__ for p in parts}) != 1:
            raise ValueError(
                f"stacked_beliefs: the beliefs of {variables} are of different kinds "
                f"{sorted({type(p).__name__ for p in parts})}"
            )
        if len(parts) == 1:
            return parts[0]
        inverse = np.argsort(np.asarray(order))
        return take(concat(parts), inverse)
