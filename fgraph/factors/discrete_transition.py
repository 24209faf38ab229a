"""Discrete transition (conditional probability table) p(y = j | x = i) = T[i, j].

Rules (:mod:`fgraph.core.rules.discrete`), in log space (log-sum-exp over the summed-out
variable):

- toward y: log μ_y(j) = logsumexp_i (log μ_x(i) + log T[i, j]);
- toward x: log μ_x(i) = logsumexp_j (log T[i, j] + log μ_y(j)).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
from scipy.special import logsumexp

from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_shape
from fgraph.variables import DiscreteVariable

__all__ = ["DiscreteTransition"]


class DiscreteTransition(Factor):
    """p(y | x) given as ``log_table`` (..., |x|, |y|) whose rows are normalised
    (each row sums to one in probability, within 1e-8)."""

    family = "DiscreteTransition"

    def __init__(
        self, name: str, y: DiscreteVariable, x: DiscreteVariable, log_table: Any,
        *, check: bool = True,
    ) -> None:
        for v in (y, x):
            if not isinstance(v, DiscreteVariable):
                raise ValueError(f"factor '{name}': {v!r} is not a DiscreteVariable")
        super().__init__(name, {"y": y, "x": x}, check=check, log_table=log_table)

    def rules(self) -> dict[str, Rule]:
        return {"y": Rule(("x",)), "x": Rule(("y",))}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        x, y = self.roles["x"], self.roles["y"]
        where = f"factor '{self.name}': log_table p('{y.name}' | '{x.name}')"
        T = np.asarray(params["log_table"], dtype=np.float64)
        if not check:  # the caller validated the table
            return SimpleNamespace(log_table=T, support_x=x.support, support_y=y.support)
        if np.isnan(T).any() or np.isposinf(T).any():
            raise ValueError(f"{where}: contains NaN or +inf")
        check_shape(T, (..., len(x.support), len(y.support)), where)
        row_sums = np.exp(logsumexp(T, axis=-1))
        if not np.allclose(row_sums, 1.0, rtol=0.0, atol=1e-8):
            worst = float(np.max(np.abs(row_sums - 1.0)))
            raise ValueError(f"{where}: rows must sum to 1 in probability (off by {worst:.3g})")
        return SimpleNamespace(log_table=T, support_x=x.support, support_y=y.support)

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        x = np.asarray(v["x"], dtype=np.intp)
        y = np.asarray(v["y"], dtype=np.intp)
        return self.prepared.log_table[..., x, y]
