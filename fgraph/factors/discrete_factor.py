"""A discrete factor over any number of discrete variables with an arbitrary table.

``DiscreteFactor(name, variables, log_table)``: ``f(x_1, …, x_n) = exp(log_table[x_1, …, x_n])``,
``log_table`` of shape ``(..., |x_1|, …, |x_n|)`` (leading batch dimensions allowed), not
necessarily normalised (an Ising coupling, a potential of a Markov random field); −inf marks
an impossible configuration. :meth:`DiscreteFactor.conditional` declares a conditional table
with several parents, ``p(child | parent_1, …, parent_k)`` (e.g. ``p(s' | s, u)`` with ``u`` an
action), whose rows over the child must be normalised.

Its rules (sum-product and max-product toward every edge) are the ones of :mod:`fgraph.core`
(:mod:`fgraph.core.rules.discrete_factor`); it runs on programs compiled by
:func:`fgraph.core.compile`.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
from scipy.special import logsumexp

from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_shape
from fgraph.variables import DiscreteVariable

__all__ = ["DiscreteFactor"]


class DiscreteFactor(Factor):
    """``f(x_1, …, x_n) = exp(log_table[x_1, …, x_n])`` over the discrete ``variables``
    (edges ``v0``, ``v1``, … in that order); see the module docstring."""

    family = "DiscreteFactor"

    def __init__(self, name: str, variables: Sequence[DiscreteVariable], log_table: Any, *,
                 check: bool = True, normalised_axis: int | None = None) -> None:
        variables = tuple(variables)
        if not variables:
            raise ValueError(f"factor '{name}': a DiscreteFactor needs at least one variable")
        for v in variables:
            if not isinstance(v, DiscreteVariable):
                raise ValueError(f"factor '{name}': {v!r} is not a DiscreteVariable")
        self._normalised_axis = normalised_axis
        super().__init__(name, {f"v{i}": v for i, v in enumerate(variables)}, check=check,
                         log_table=log_table)

    @classmethod
    def conditional(cls, name: str, child: DiscreteVariable,
                    parents: Sequence[DiscreteVariable], log_cpt: Any, *,
                    check: bool = True) -> DiscreteFactor:
        """``p(child | parents)`` from ``log_cpt (..., |p_1|, …, |p_k|, |child|)``, each row over
        the child normalised (within 1e-8); the factor's variables are ``(*parents, child)``."""
        return cls(name, (*parents, child), log_cpt, check=check,
                   normalised_axis=len(tuple(parents)))

    @property
    def shape(self) -> tuple[int, ...]:
        """The table's own shape ``(|x_1|, …, |x_n|)``."""
        return tuple(len(v.support) for v in self.variables)

    def rules(self) -> dict[str, Rule]:
        roles = tuple(self.roles)
        return {r: Rule(tuple(o for o in roles if o != r)) for r in roles}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        T = np.asarray(params["log_table"], dtype=np.float64)
        if not check:
            return SimpleNamespace(log_table=T)
        names = ", ".join(f"'{v.name}'" for v in self.variables)
        where = f"factor '{self.name}': log_table over ({names})"
        if np.isnan(T).any() or np.isposinf(T).any():
            raise ValueError(f"{where}: contains NaN or +inf")
        n = len(self.shape)
        check_shape(T, (..., *self.shape), where)
        own = tuple(range(T.ndim - n, T.ndim))
        if np.isneginf(T).all(axis=own).any():
            raise ValueError(f"{where}: every configuration has zero weight (all -inf)")
        if self._normalised_axis is not None:
            sums = np.exp(logsumexp(T, axis=T.ndim - n + self._normalised_axis))
            if not np.allclose(sums, 1.0, rtol=0.0, atol=1e-8):
                worst = float(np.max(np.abs(sums - 1.0)))
                raise ValueError(f"{where}: each row over '{self.variables[-1].name}' must sum "
                                 f"to 1 in probability (off by {worst:.3g})")
        return SimpleNamespace(log_table=T)

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        idx = tuple(np.asarray(v[r], dtype=np.intp) for r in self.roles)
        return self.prepared.log_table[(Ellipsis, *idx)]
