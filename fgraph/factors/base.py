"""The factor base class: named edges, parameters, and which messages each edge's rule reads.

A factor family subclasses :class:`Factor`: it names its edges (the variables it touches, each
under a *role* such as ``"x"`` or ``"y"``), validates its parameters (:meth:`Factor.prepare`,
named errors before anything runs), gives its density for the brute-force checks of
:mod:`fgraph.testing` (:meth:`Factor.log_density`) and declares one :class:`Rule` per edge:
the roles whose incoming messages the rule toward that edge reads, in argument order.

The rules themselves live once, in :mod:`fgraph.core.rules`, as pure functions over message
values dispatched on the incoming message types; :meth:`Factor.message` runs one of them
eagerly on public messages (it is :func:`fgraph.core.single.message`, attached where the
package is put together, :mod:`fgraph`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, ClassVar

from fgraph.variables import (
    DiscreteVariable,
    GaussianVariable,
    PrecisionVariable,
    Variable,
    check_name,
)

__all__ = ["Factor", "Rule"]


@dataclass(frozen=True)
class Rule:
    """The declaration of the rule toward one edge (its closed form is in
    :mod:`fgraph.core.rules`).

    ``inputs`` lists the roles whose incoming messages the rule reads, in argument order.
    ``collapses``: the exact message is a mixture that the rule moment-matches (the
    switching observation toward x and y); :mod:`fgraph.render` marks such factors.
    """

    inputs: tuple[str, ...] = ()
    collapses: bool = False


class Factor:
    """Base class of all factors.

    Subclasses set ``family`` and implement :meth:`rules` and, if they have parameters,
    :meth:`prepare` (validate a parameter dict); the compiler reads the family's parameters
    through its adapter (:mod:`fgraph.core.families`).
    """

    family: ClassVar[str] = "factor"

    def __init__(
        self, name: str, roles: Mapping[str, Variable], check: bool = True, **params: Any
    ) -> None:
        self.name = check_name(name, f"{type(self).__name__}")
        for role, var in roles.items():
            if not isinstance(var, (GaussianVariable, DiscreteVariable, PrecisionVariable)):
                raise ValueError(
                    f"factor '{self.name}': edge '{role}' must be a GaussianVariable, "
                    f"DiscreteVariable or PrecisionVariable, got {type(var).__name__}"
                )
        names = [v.name for v in roles.values()]
        if len(set(names)) != len(names):
            raise ValueError(f"factor '{self.name}': a variable appears on two edges: {names}")
        self.roles: dict[str, Variable] = dict(roles)
        self._role_of = {v.name: r for r, v in self.roles.items()}
        self.params: dict[str, Any] = dict(params)
        # check=False: the declaring code vouches for the parameters (e.g. placeholders of a
        # model that every run replaces); they are prepared without validation.
        self.prepared = self.prepare(self.params, check=check)
        self.tie: str | None = None
        self.series: tuple[str, int] | None = None

    # ----- declaration ---------------------------------------------------------------------
    @property
    def edges(self) -> tuple[str, ...]:
        """Names of the variables this factor touches, in role order."""
        return tuple(v.name for v in self.roles.values())

    @property
    def variables(self) -> tuple[Variable, ...]:
        """The variables this factor touches, in role order."""
        return tuple(self.roles.values())

    def role_of(self, variable: str) -> str:
        """The role under which ``variable`` is attached; ``ValueError`` if it is not."""
        try:
            return self._role_of[variable]
        except KeyError:
            raise ValueError(
                f"factor '{self.name}' ({self.family}) has no edge to variable '{variable}'; "
                f"its edges are {list(self.edges)}"
            ) from None

    def rules(self) -> dict[str, Rule]:
        """One rule declaration per role that has a rule (override)."""
        raise NotImplementedError

    def rule(self, variable: str) -> Rule:
        """The rule toward ``variable``; the error lists the rules that are defined."""
        role = self.role_of(variable)
        rules = self.rules()
        if role not in rules:
            defined = [self.roles[r].name for r in rules]
            raise ValueError(
                f"factor '{self.name}' ({self.family}) defines no rule toward '{variable}'; "
                f"rules are defined toward {defined}"
            )
        return rules[role]

    def inputs_for(self, variable: str) -> tuple[str, ...]:
        """Variable names whose incoming messages the rule toward ``variable`` reads."""
        return tuple(self.roles[r].name for r in self.rule(variable).inputs)

    # ----- parameters ----------------------------------------------------------------------
    def prepare(self, params: Mapping[str, Any], check: bool = True) -> Any:
        """Validate ``params`` (unless ``check=False``, for callers that validated them
        already) and return them as a namespace (override)."""
        return SimpleNamespace(**params)

    def with_params(self, check: bool = True, **updates: Any) -> Any:
        """Prepared parameters with ``updates`` applied; ``self`` is unchanged."""
        if not check:
            return self.prepare({**self.params, **updates}, check=False)
        unknown = sorted(set(updates) - set(self.params))
        if unknown:
            raise ValueError(
                f"factor '{self.name}' ({self.family}) has no parameter(s) {unknown}; "
                f"its parameters are {sorted(self.params)}"
            )
        return self.prepare({**self.params, **updates}, check=check)

    def set_params(self, **updates: Any) -> None:
        """Replace parameters in place (validated)."""
        self.prepared = self.with_params(**updates)
        self.params.update(updates)

    def tied(self, tie: str) -> Factor:
        """Declare that this factor shares its parameters with every factor of the same
        ``tie`` (parameter tying, e.g. the N observation factors of an LGSSM). A compiled
        program then accepts ``updates={tie: {...}}``, validates them once and shares them
        across the tie."""
        self.tie = check_name(tie, f"factor '{self.name}': tie")
        return self

    def in_series(self, series: str, index: int) -> Factor:
        """Declare this factor element ``index`` of the parameter series ``series`` (e.g. the
        N evidence factors of a chain's observations). A program of :mod:`fgraph.core` then
        accepts ``updates={series: {param: array}}`` with the series axis just before each
        parameter's own axes (``(..., N, dy)`` for N observed values), validates it once and
        hands each slice its element without building N separate updates."""
        self.series = (check_name(series, f"factor '{self.name}': series"), int(index))
        return self

    # ----- evaluation ----------------------------------------------------------------------
    def log_density(self, values: Mapping[str, Any]) -> Any:
        """log f(values) up to a constant, for brute-force checks (:mod:`fgraph.testing`).

        ``values`` maps each edge's variable name to samples: (..., d) floats for a Gaussian
        variable, (...) support *indices* for a discrete one.
        """
        raise ValueError(f"factor '{self.name}' ({self.family}) has no pointwise density")

    def _values(self, values: Mapping[str, Any]) -> dict[str, Any]:
        missing = [v for v in self.edges if v not in values]
        if missing:
            raise ValueError(f"factor '{self.name}': log_density needs values for {missing}")
        return {r: values[v.name] for r, v in self.roles.items()}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, edges={list(self.edges)})"
