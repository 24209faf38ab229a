"""Categorical prior p(k) ∝ exp(log_p[k]) on a labelled support.

:meth:`CategoricalPrior.gaussian` builds the paper's sensing-cost prior ``eq:prior_k``,
p(k) ∝ N(k; 0, α⁻¹) evaluated on the finite support (log p(k) = −½ α k² + const). A
categorical prior with unnormalised weights also serves as a unary likelihood factor
(e.g. the per-step emission likelihood of an HMM).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.categorical import Categorical, gaussian_on_support
from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_shape
from fgraph.variables import DiscreteVariable

__all__ = ["CategoricalPrior"]


class CategoricalPrior(Factor):
    """p(k) ∝ exp(log_p[k]), ``log_p`` of shape (..., |support|); −inf marks impossible states."""

    family = "CategoricalPrior"

    def __init__(
        self, name: str, k: DiscreteVariable, log_p: Any, *, check: bool = True
    ) -> None:
        if not isinstance(k, DiscreteVariable):
            raise ValueError(f"factor '{name}': k must be a DiscreteVariable, got {k!r}")
        super().__init__(name, {"k": k}, check=check, log_p=log_p)

    @classmethod
    def gaussian(
        cls, name: str, k: DiscreteVariable, mean: float = 0.0, precision: float = 1.0
    ) -> CategoricalPrior:
        """p(k) ∝ N(k; mean, precision⁻¹) on the support of ``k`` (``eq:prior_k``)."""
        if not isinstance(k, DiscreteVariable):
            raise ValueError(f"factor '{name}': k must be a DiscreteVariable, got {k!r}")
        return cls(name, k, gaussian_on_support(k.support, mean, precision).log_p)

    def rules(self) -> dict[str, Rule]:
        return {"k": Rule()}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        k = self.roles["k"]
        where = f"factor '{self.name}': log_p of '{k.name}'"
        log_p = np.asarray(params["log_p"], dtype=np.float64)
        if not check:  # the caller validated log_p
            return SimpleNamespace(message=Categorical(k.support, log_p))
        if np.isnan(log_p).any() or np.isposinf(log_p).any():
            raise ValueError(f"{where}: contains NaN or +inf")
        check_shape(log_p, (..., len(k.support)), where)
        if np.isneginf(log_p).all(axis=-1).any():
            raise ValueError(f"{where}: every state has zero probability (all -inf)")
        return SimpleNamespace(message=Categorical(k.support, log_p))

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        k = np.asarray(self._values(values)["k"], dtype=np.intp)
        return np.take(self.prepared.message.log_p, k, axis=-1)
