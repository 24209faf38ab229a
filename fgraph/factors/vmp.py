"""Factors for learning noise precisions by variational message passing (fgraph.core only).

- :class:`GammaPrior` ``p(τ) = Gamma(τ; shape, rate)`` on a scalar :class:`PrecisionVariable`;
- :class:`WishartPrior` ``p(Λ) = W(Λ; df, scale)`` (``E[Λ] = df · scale``) on a matrix one;
- :class:`GaussianMeanPrecision` ``p(y | m, Λ) = N(y; m, (s Λ)⁻¹)`` with Λ = τ I for a scalar
  precision (a Gamma variable) or a Wishart matrix, and a fixed scale ``s`` (PRML's
  ``N(μ | μ₀, (λ₀ τ)⁻¹)`` is ``s = λ₀``). Its rules are the mean-field (VMP) rules of
  :mod:`fgraph.core.rules.vmp`, which read the neighbours' marginals.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_covariance, check_finite, check_shape
from fgraph.variables import GaussianVariable, PrecisionVariable

__all__ = ["GammaPrior", "GaussianMeanPrecision", "WishartPrior"]


def _positive(x: Any, name: str) -> np.ndarray:
    a = check_finite(x, name)
    if np.any(a <= 0):
        idx = tuple(int(i) for i in np.argwhere(a <= 0)[0]) if a.ndim else ()
        raise ValueError(f"{name}: must be positive, got {a[idx] if a.ndim else a}"
                         + (f" at batch element {idx}" if idx else ""))
    return a


class GammaPrior(Factor):
    """``p(τ) = Gamma(τ; shape, rate) ∝ τ^(shape−1) exp(−rate τ)``."""

    family = "GammaPrior"

    def __init__(self, name: str, tau: PrecisionVariable, shape: Any, rate: Any, *,
                 check: bool = True) -> None:
        if not isinstance(tau, PrecisionVariable) or tau.dim != 1:
            raise ValueError(f"factor '{name}': tau must be a PrecisionVariable of dim 1, "
                             f"got {tau!r}")
        super().__init__(name, {"tau": tau}, check=check, shape=shape, rate=rate)

    def rules(self) -> dict[str, Rule]:
        return {"tau": Rule()}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        if not check:
            return SimpleNamespace(**params)
        w = f"factor '{self.name}'"
        return SimpleNamespace(shape=_positive(params["shape"], f"{w}: shape"),
                               rate=_positive(params["rate"], f"{w}: rate"))


class WishartPrior(Factor):
    """``p(Λ) = W(Λ; df, scale)``, ``df > dim − 1``, ``E[Λ] = df · scale``."""

    family = "WishartPrior"

    def __init__(self, name: str, precision: PrecisionVariable, df: Any, scale: Any, *,
                 check: bool = True) -> None:
        if not isinstance(precision, PrecisionVariable) or precision.dim < 2:
            raise ValueError(f"factor '{name}': precision must be a PrecisionVariable of "
                             f"dim >= 2, got {precision!r}")
        super().__init__(name, {"precision": precision}, check=check, df=df, scale=scale)

    def rules(self) -> dict[str, Rule]:
        return {"precision": Rule()}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        if not check:
            return SimpleNamespace(**params)
        w = f"factor '{self.name}'"
        d = self.roles["precision"].dim
        df = check_finite(params["df"], f"{w}: df")
        if np.any(df <= d - 1):
            raise ValueError(f"{w}: df must exceed dim - 1 = {d - 1}, got {df}")
        scale = check_covariance(params["scale"], f"{w}: scale", allow_singular=False)
        check_shape(scale, (..., d, d), f"{w}: scale")
        return SimpleNamespace(df=df, scale=scale)


class GaussianMeanPrecision(Factor):
    """``p(y | m, Λ) = N(y; m, (scale · Λ)⁻¹)`` (see the module docstring)."""

    family = "GaussianMeanPrecision"

    def __init__(self, name: str, y: GaussianVariable, mean: GaussianVariable,
                 precision: PrecisionVariable, scale: Any = 1.0, *, check: bool = True) -> None:
        w = f"factor '{name}'"
        if not isinstance(y, GaussianVariable) or not isinstance(mean, GaussianVariable):
            raise ValueError(f"{w}: y and mean must be GaussianVariables")
        if y.dim != mean.dim:
            raise ValueError(f"{w}: y ('{y.name}', dim {y.dim}) and mean ('{mean.name}', "
                             f"dim {mean.dim}) differ in dimension")
        if not isinstance(precision, PrecisionVariable) or precision.dim not in (1, y.dim):
            raise ValueError(f"{w}: precision must be a PrecisionVariable of dim 1 (Gamma) "
                             f"or {y.dim} (Wishart), got {precision!r}")
        super().__init__(name, {"y": y, "mean": mean, "precision": precision}, check=check,
                         scale=scale)

    def rules(self) -> dict[str, Rule]:
        return {r: Rule(tuple(o for o in self.roles if o != r))
                for r in self.roles}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        if not check:
            return SimpleNamespace(**params)
        return SimpleNamespace(scale=_positive(params["scale"], f"factor '{self.name}': scale"))
