"""Linear-Gaussian conditional p(y | x1..xn) = N(y; Σᵢ Aᵢ xᵢ + b, Σ).

With inputs (s, u) and matrices (A, B) this is a state transition; with one input and matrix
C, an observation at a fixed covariance.

Rules (:mod:`fgraph.core.rules.gaussian`; incoming messages on the *other* edges are
Gaussians, the inputs' proper):

- toward an input xᵢ: the other inputs' messages N(mⱼ, Pⱼ) are integrated into the offset and
  the noise, b' = b + Σⱼ Aⱼ mⱼ and Σ' = Σ + Σⱼ Aⱼ Pⱼ Aⱼᵀ, then the message on y is pulled back
  through N(y; Aᵢ xᵢ + b', Σ') (canonical form, exact for zero-precision directions of the
  message on y);
- toward the output y: N(Σᵢ Aᵢ mᵢ + b, Σ + Σᵢ Aᵢ Pᵢ Aᵢᵀ) (canonical, and exact, when the
  first input's message is improper).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.gaussian import MomentGaussian, logpdf
from fgraph.validation import check_covariance, check_finite, check_shape
from fgraph.variables import GaussianVariable

__all__ = ["LinearGaussian"]


class LinearGaussian(Factor):
    """p(y | x1..xn) = N(y; Σᵢ Aᵢ xᵢ + b, Σ) with edges ``y``, ``x1`` … ``xn``."""

    family = "LinearGaussian"

    def __init__(
        self,
        name: str,
        y: GaussianVariable,
        inputs: Sequence[GaussianVariable],
        matrices: Sequence[Any],
        noise_cov: Any,
        offset: Any = None,
        *,
        check: bool = True,
    ) -> None:
        inputs = list(inputs)
        if not inputs:
            raise ValueError(f"factor '{name}': needs at least one input variable")
        for v in (y, *inputs):
            if not isinstance(v, GaussianVariable):
                raise ValueError(f"factor '{name}': {v!r} is not a GaussianVariable")
        roles = {"y": y, **{f"x{i + 1}": v for i, v in enumerate(inputs)}}
        super().__init__(
            name, roles, check=check, matrices=tuple(matrices), noise_cov=noise_cov,
            offset=offset,
        )

    @property
    def inputs(self) -> tuple[GaussianVariable, ...]:
        return tuple(v for r, v in self.roles.items() if r != "y")

    def rules(self) -> dict[str, Rule]:
        n = len(self.roles) - 1
        xs = tuple(f"x{i + 1}" for i in range(n))
        rules = {"y": Rule(xs)}
        for i in range(n):
            rules[xs[i]] = Rule(("y", *xs[:i], *xs[i + 1:]))
        return rules

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        where = f"factor '{self.name}'"
        y = self.roles["y"]
        inputs = self.inputs
        matrices = params["matrices"]
        if not check:
            offset = params["offset"]
            return SimpleNamespace(
                matrices=tuple(np.asarray(A, dtype=np.float64) for A in matrices),
                noise_cov=np.asarray(params["noise_cov"], dtype=np.float64),
                offset=np.zeros(y.dim) if offset is None else np.asarray(offset, np.float64),
            )
        if len(matrices) != len(inputs):
            raise ValueError(
                f"{where}: {len(matrices)} matrices for {len(inputs)} inputs "
                f"{[v.name for v in inputs]}"
            )
        mats = []
        for i, (A, x) in enumerate(zip(matrices, inputs)):
            A = check_finite(A, f"{where}: matrix A{i + 1}")
            check_shape(
                A, (..., y.dim, x.dim),
                f"{where}: matrix A{i + 1} mapping '{x.name}' (dim {x.dim}) "
                f"to '{y.name}' (dim {y.dim})",
            )
            mats.append(A)
        noise = check_covariance(params["noise_cov"], f"{where}: noise_cov")
        check_shape(noise, (..., y.dim, y.dim), f"{where}: noise_cov (variable '{y.name}')")
        offset = params["offset"]
        offset = np.zeros(y.dim) if offset is None else check_finite(offset, f"{where}: offset")
        check_shape(offset, (..., y.dim), f"{where}: offset (variable '{y.name}')")
        return SimpleNamespace(matrices=tuple(mats), noise_cov=noise, offset=offset)

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        v = self._values(values)
        p = self.prepared
        mean = p.offset
        for i, A in enumerate(p.matrices):
            mean = mean + (A @ np.asarray(v[f"x{i + 1}"], np.float64)[..., None])[..., 0]
        return logpdf(MomentGaussian(mean, p.noise_cov), np.asarray(v["y"], np.float64))
