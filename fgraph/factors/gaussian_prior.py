"""Gaussian prior (also the goal prior): p(x) = N(x; m, Σ), or N(x; m, Λ⁻¹) given a precision.

The paper's goal priors (eqs. ``eq:prior_u`` and ``eq:prior_y``) are written with precisions
(``R_goal``, ``Q_goal``); ``precision=`` keeps them exact, including singular (⪰ 0) weights.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, logpdf, to_moment
from fgraph.validation import check_covariance, check_finite, check_precision, check_shape
from fgraph.variables import GaussianVariable

__all__ = ["GaussianPrior"]


def _from_precision(mean: np.ndarray, prec: np.ndarray) -> MomentGaussian | CanonicalGaussian:
    """N(x; m, Λ⁻¹): moment form when Λ is positive definite (converted once, here, so
    that rules need not), exact canonical form when Λ is singular."""
    canonical = CanonicalGaussian((prec @ mean[..., None])[..., 0], prec)
    try:
        np.linalg.cholesky(prec)
    except np.linalg.LinAlgError:
        return canonical
    return MomentGaussian(mean, to_moment(canonical).cov)


class GaussianPrior(Factor):
    """p(x) = N(x; mean, cov); pass ``precision`` instead of ``cov`` for N(x; mean, Λ⁻¹)."""

    family = "GaussianPrior"

    def __init__(
        self,
        name: str,
        x: GaussianVariable,
        mean: Any,
        cov: Any = None,
        *,
        precision: Any = None,
        check: bool = True,
    ) -> None:
        if not isinstance(x, GaussianVariable):
            raise ValueError(f"factor '{name}': x must be a GaussianVariable, got {x!r}")
        super().__init__(
            name, {"x": x}, check=check, mean=mean, cov=cov, precision=precision
        )

    def rules(self) -> dict[str, Rule]:
        return {"x": Rule()}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        d = self.roles["x"].dim
        where = f"factor '{self.name}'"
        cov, prec = params["cov"], params["precision"]
        if not check:  # the caller validated the parameters
            mean = np.asarray(params["mean"], np.float64)
            if cov is not None:
                return SimpleNamespace(message=MomentGaussian(mean, np.asarray(cov, np.float64)))
            return SimpleNamespace(message=_from_precision(mean, np.asarray(prec, np.float64)))
        mean = check_finite(params["mean"], f"{where}: mean")
        check_shape(mean, (..., d), f"{where}: mean (variable '{self.roles['x'].name}')")
        if (cov is None) == (prec is None):
            raise ValueError(f"{where}: give exactly one of cov and precision")
        if cov is not None:
            cov = check_covariance(cov, f"{where}: cov")
            check_shape(cov, (..., d, d), f"{where}: cov (variable '{self.roles['x'].name}')")
            return SimpleNamespace(message=MomentGaussian(mean, cov))
        prec = check_precision(prec, f"{where}: precision")
        check_shape(prec, (..., d, d), f"{where}: precision")
        return SimpleNamespace(message=_from_precision(mean, prec))

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        x = np.asarray(self._values(values)["x"], dtype=np.float64)
        msg = self.prepared.message
        if isinstance(msg, MomentGaussian):
            return logpdf(msg, x)
        return -0.5 * np.einsum("...i,...ij,...j->...", x, msg.prec, x) + (msg.eta * x).sum(-1)
