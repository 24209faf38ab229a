"""Switching Gaussian observation p(y | x, k) = N(y; C x, Σ(k)), Σ from a callback.

The covariance for every candidate k comes from one call of a callback (a learned or analytic
model, e.g. a channel-knowledge map) or from a table ``(..., K, dy, dy)``. The callback is
called once per parameter preparation with the whole support's labels, ``covariance(labels)``,
and must return ``(..., K, dy, dy)``; leading batch dimensions are the batch of the graph.

Rules (:mod:`fgraph.core.rules.switching`), with wₖ the normalised message on k:

- toward x: Σₖ wₖ ∫ N(y; Cx, Σₖ) μ_y(y) dy = Σₖ wₖ N(Cx; m_y, Λₖ), Λₖ = P_y + Σₖ. As a
  function of x each component depends on x only through z = Cx and every component has the
  mean m_y, so the mixture is moment-matched *in z-space* (N(m_y, Σₖ wₖ Λₖ)) and lifted back:
  precision Cᵀ Λ̄⁻¹ C, information Cᵀ Λ̄⁻¹ m_y, exactly zero on the nullspace of C. With
  ``nullspace_variance=σ²`` a diffuse prior of variance σ² (mean 0) is placed on that
  nullspace, which for C = [I 0] gives exactly N(s; [m_y; 0], diag(Λ̄, σ² I)).
- toward k: log N(C m_x; m_y, P_y + Σₖ + C P_x Cᵀ) for every k.
- toward y: Σₖ wₖ N(y; C m_x, Σₖ + C P_x Cᵀ), moment-matched.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.gaussian import MomentGaussian, logpdf
from fgraph.validation import check_covariance, check_finite, check_shape
from fgraph.variables import DiscreteVariable, GaussianVariable

__all__ = ["SwitchingGaussianObservation"]


def _dense(diagonals: np.ndarray) -> np.ndarray:
    """Diagonal covariances ``(..., K, dy)`` as dense matrices ``(..., K, dy, dy)``."""
    dense = np.zeros((*diagonals.shape, diagonals.shape[-1]))
    idx = np.arange(diagonals.shape[-1])
    dense[..., idx, idx] = diagonals
    return dense


class SwitchingGaussianObservation(Factor):
    """p(y | x, k) = N(y; C x, Σ(k)) with edges ``y``, ``x``, ``k``.

    ``covariance`` is a callable ``labels (K,) -> (..., K, dy, dy)`` or a table of that shape.
    ``nullspace_variance`` (σ² > 0) puts the paper's diffuse prior on the nullspace of C in
    the message to x; ``None`` keeps it exactly improper (zero precision). ``diagonal=True``
    declares diagonal Σₖ: ``covariance`` then holds (or returns) their diagonals
    ``(..., K, dy)`` (e.g. a CKM's (σ_x², σ_y²)), which the compiled rules read as they are
    (half the memory of the dense table).
    """

    family = "SwitchingGaussianObservation"

    def __init__(
        self,
        name: str,
        y: GaussianVariable,
        x: GaussianVariable,
        k: DiscreteVariable,
        C: Any,
        covariance: Callable[[np.ndarray], Any] | Any,
        nullspace_variance: float | None = None,
        *,
        diagonal: bool = False,
        check: bool = True,
    ) -> None:
        if not isinstance(y, GaussianVariable) or not isinstance(x, GaussianVariable):
            raise ValueError(f"factor '{name}': y and x must be GaussianVariables")
        if not isinstance(k, DiscreteVariable):
            raise ValueError(f"factor '{name}': k must be a DiscreteVariable, got {k!r}")
        super().__init__(
            name, {"y": y, "x": x, "k": k}, check=check,
            C=C, covariance=covariance, nullspace_variance=nullspace_variance,
            diagonal=bool(diagonal),
        )

    def rules(self) -> dict[str, Rule]:
        return {
            "x": Rule(("y", "k"), collapses=True),
            "k": Rule(("y", "x")),
            "y": Rule(("x", "k"), collapses=True),
        }

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        where = f"factor '{self.name}'"
        y, x, k = self.roles["y"], self.roles["x"], self.roles["k"]
        cov = params["covariance"]
        labels = np.asarray(k.support.labels)
        table = cov(labels) if callable(cov) else cov
        if not check:  # the caller validated C, the table and the variance
            table = np.asarray(table, np.float64)
            return SimpleNamespace(C=np.asarray(params["C"], dtype=np.float64),
                                   table=_dense(table) if params["diagonal"] else table)
        C = check_finite(params["C"], f"{where}: C")
        check_shape(C, (y.dim, x.dim), f"{where}: C mapping '{x.name}' to '{y.name}'")
        what = f"{where}: covariance callback output" if callable(cov) else f"{where}: covariance"
        if params["diagonal"]:
            table = check_finite(table, f"{what} (diagonals)")
            check_shape(table, (..., len(labels), y.dim),
                        f"{what} (diagonals; K={len(labels)} labels of '{k.name}', dy={y.dim})")
            if np.any(table < 0):
                raise ValueError(f"{what}: negative variances on the diagonal "
                                 f"(min {table.min():.3g})")
            table = _dense(table)
        else:
            table = check_covariance(table, what)
            check_shape(table, (..., len(labels), y.dim, y.dim),
                        f"{what} (K={len(labels)} labels of '{k.name}', dy={y.dim})")
        s2 = params["nullspace_variance"]
        if s2 is not None and not (np.isfinite(float(s2)) and float(s2) > 0):
            raise ValueError(f"{where}: nullspace_variance must be finite and > 0, got {s2}")
        return SimpleNamespace(C=C, table=table)

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        p = self.prepared
        x = np.asarray(v["x"], np.float64)
        k = np.asarray(v["k"], dtype=np.intp)
        cov = np.take(p.table, k, axis=-3)
        return logpdf(MomentGaussian((p.C @ x[..., None])[..., 0], cov), np.asarray(v["y"]))
