"""FactorGraph: declare variables and factors, validate them, view them, unroll a time slice.

A graph is bipartite: variables (:mod:`fgraph.variables`) and factors (:mod:`fgraph.factors`),
each known by a unique name. Factors check their own parameters against their variables'
dimensions when they are built; :meth:`FactorGraph.validate` checks what only the whole graph
knows (every variable connected, every factor's variables declared and identical to the
declared ones, names unique).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import networkx as nx

from fgraph.factors.base import Factor
from fgraph.factors.evidence import Evidence
from fgraph.variables import (
    DiscreteVariable,
    GaussianVariable,
    PrecisionVariable,
    Variable,
    check_name,
)

__all__ = ["FactorGraph"]


class FactorGraph:
    """A factor graph: variables and factors by name, in declaration order."""

    def __init__(self, name: str = "model") -> None:
        self.name = check_name(name, "FactorGraph")
        self.variables: dict[str, Variable] = {}
        self.factors: dict[str, Factor] = {}
        self._neighbors: dict[str, list[str]] = {}
        #: name -> (t, position in slice t) for what :meth:`unroll` added in slice t; the
        #: compiler (:mod:`fgraph.core.program`) turns repeated slices into one loop
        self.slice_of: dict[str, tuple[int, int]] = {}
        #: per unrolled slice, the variables carried into it and out of it (for drawings)
        self.slice_carries: list[tuple[tuple[str, ...], tuple[str, ...]]] = []

    # ----- declaration ---------------------------------------------------------------------
    def add(self, *items: Variable | Factor) -> FactorGraph:
        """Add variables and factors (a factor's variables are added if not yet declared)."""
        for item in items:
            if isinstance(item, Factor):
                self.add_factor(item)
            else:
                self.add_variable(item)
        return self

    def add_variable(self, variable: Variable) -> Variable:
        """Declare ``variable``; re-declaring the identical variable is a no-op."""
        if not isinstance(variable, (GaussianVariable, DiscreteVariable, PrecisionVariable)):
            raise ValueError(
                f"graph '{self.name}': expected a GaussianVariable, DiscreteVariable or "
                f"PrecisionVariable, "
                f"got {variable!r}"
            )
        known = self.variables.get(variable.name)
        if known is not None:
            if known != variable:
                raise ValueError(
                    f"graph '{self.name}': variable '{variable.name}' is already declared as "
                    f"{known!r}, cannot redeclare it as {variable!r}"
                )
            return known
        if variable.name in self.factors:
            raise ValueError(
                f"graph '{self.name}': name '{variable.name}' is already used by a factor"
            )
        self.variables[variable.name] = variable
        self._neighbors[variable.name] = []
        return variable

    def add_factor(self, factor: Factor) -> Factor:
        """Add ``factor`` and (if needed) its variables."""
        if not isinstance(factor, Factor):
            raise ValueError(f"graph '{self.name}': expected a Factor, got {factor!r}")
        if factor.name in self.factors or factor.name in self.variables:
            raise ValueError(f"graph '{self.name}': name '{factor.name}' is already used")
        for var in factor.variables:
            self.add_variable(var)
        self.factors[factor.name] = factor
        for var in factor.edges:
            self._neighbors[var].append(factor.name)
        return factor

    def unroll(
        self,
        slice_builder: Callable[[FactorGraph, int, Any], Any],
        T: int,
        carry: Any = None,
    ) -> Any:
        """Repeat a declared time slice ``T`` times; returns the last slice's carry.

        ``slice_builder(graph, t, carry) -> carry`` adds slice ``t``'s variables and factors
        to ``graph``; ``carry`` is what slice ``t − 1`` returned (``carry`` for t = 0), e.g.
        the state variable shared between consecutive slices.
        """
        if isinstance(T, bool) or not isinstance(T, int) or T < 0:
            raise ValueError(f"graph '{self.name}': unroll needs an int T >= 0, got {T!r}")
        start = 1 + max((t for t, _ in self.slice_of.values()), default=-1)
        for t in range(T):
            before = set(self.variables) | set(self.factors)
            carry_in = _carried(carry)
            carry = slice_builder(self, t, carry)
            added = [n for n in (*self.variables, *self.factors) if n not in before]
            for i, name in enumerate(added):
                self.slice_of[name] = (start + t, i)
            self.slice_carries.append((carry_in, _carried(carry)))
        return carry

    # ----- queries -------------------------------------------------------------------------
    def variable(self, name: str) -> Variable:
        """The variable called ``name`` (ValueError listing a few known names otherwise)."""
        try:
            return self.variables[name]
        except KeyError:
            raise ValueError(
                f"graph '{self.name}': no variable '{name}'{_known(self.variables)}"
            ) from None

    def factor(self, name: str) -> Factor:
        """The factor called ``name`` (ValueError listing a few known names otherwise)."""
        try:
            return self.factors[name]
        except KeyError:
            raise ValueError(
                f"graph '{self.name}': no factor '{name}'{_known(self.factors)}"
            ) from None

    def neighbors(self, variable: str) -> tuple[str, ...]:
        """Names of the factors attached to ``variable``, in declaration order."""
        self.variable(variable)
        return tuple(self._neighbors[variable])

    @property
    def clamped(self) -> frozenset[str]:
        """Variables clamped by an :class:`~fgraph.factors.Evidence` factor."""
        return frozenset(
            f.edges[0] for f in self.factors.values() if isinstance(f, Evidence)
        )

    def evidence_of(self, variable: str) -> Evidence | None:
        """The Evidence factor clamping ``variable`` (None if it is free)."""
        for name in self._neighbors[variable]:
            if isinstance(self.factors[name], Evidence):
                return self.factors[name]
        return None

    # ----- validation and views -------------------------------------------------------------
    def validate(self) -> FactorGraph:
        """Check connectivity and consistency; raises ``ValueError`` naming the culprit."""
        if not self.factors:
            raise ValueError(f"graph '{self.name}': has no factors")
        for name, neigh in self._neighbors.items():
            if not neigh:
                raise ValueError(
                    f"graph '{self.name}': variable '{name}' is connected to no factor"
                )
            ev = [f for f in neigh if isinstance(self.factors[f], Evidence)]
            if len(ev) > 1:
                raise ValueError(
                    f"graph '{self.name}': variable '{name}' is clamped by several Evidence "
                    f"factors {ev}"
                )
        for f in self.factors.values():
            for var in f.variables:
                if self.variables.get(var.name) != var:
                    raise ValueError(
                        f"graph '{self.name}': factor '{f.name}' uses {var!r}, which differs "
                        f"from the declared {self.variables.get(var.name)!r}"
                    )
        return self

    def to_networkx(self) -> nx.Graph:
        """Bipartite networkx view: nodes carry ``kind`` ("gaussian", "discrete" or "factor"),
        ``bipartite`` (0 variables, 1 factors), ``dim`` (variables), ``clamped`` (variables),
        ``family`` (factors); edges carry ``role`` (the factor's name for that edge)."""
        G = nx.Graph(name=self.name)
        clamped = self.clamped
        for v in self.variables.values():
            G.add_node(v.name, kind=v.kind, bipartite=0, dim=v.dim, clamped=v.name in clamped)
        for f in self.factors.values():
            G.add_node(f.name, kind="factor", bipartite=1, family=f.family)
            for role, var in f.roles.items():
                G.add_edge(f.name, var.name, role=role)
        return G

    def is_tree(self) -> bool:
        """True if the graph is a forest (sum-product on a chain schedule is then exact)."""
        return nx.is_forest(self.to_networkx())

    def __repr__(self) -> str:
        return (
            f"FactorGraph({self.name!r}, {len(self.variables)} variables, "
            f"{len(self.factors)} factors)"
        )


def _carried(carry: Any) -> tuple[str, ...]:
    """Names of the variables in an unroll carry (a variable, or a tuple/list of them)."""
    items = carry if isinstance(carry, (tuple, list)) else (carry,)
    return tuple(v.name for v in items if isinstance(v, (GaussianVariable, DiscreteVariable)))


def _known(names: Iterable[str]) -> str:
    names = list(names)
    if not names:
        return " (none declared)"
    shown = ", ".join(repr(n) for n in names[:8])
    return f"; known: {shown}{', ...' if len(names) > 8 else ''}"
