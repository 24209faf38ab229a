"""Nonlinear Gaussian factor ``p(y | x₁..xₙ) = N(y; f(x₁, …, xₙ), R)`` (runs on fgraph.core).

``f`` is a JAX-traceable function of one vector per input returning the mean of y
(``f(x1, x2) -> (dy,)``); its Jacobians come from JAX autodiff. ``method`` picks how the
rules of :mod:`fgraph.core.rules.nonlinear` approximate the factor locally:
``"linearize"`` (first order at the marginals' means: the extended Kalman filter, and with an
iterated schedule the iterated extended smoother, Gauss–Newton to the MAP estimate),
``"unscented"`` (sigma points with α, β, κ) or ``"cubature"``. ``wrap`` lists the components
of y that are angles: their residuals are taken in (−π, π].

Declared like every factor; only the compiled core (:mod:`fgraph.core`) runs it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_covariance, check_shape
from fgraph.variables import GaussianVariable

__all__ = ["METHODS", "Nonlinear"]

METHODS = ("linearize", "unscented", "cubature")


class Nonlinear(Factor):
    """``y = f(x₁, …, xₙ) + noise``, ``noise ~ N(0, noise_cov)`` (see the module docstring)."""

    family = "Nonlinear"

    def __init__(
        self,
        name: str,
        out: GaussianVariable,
        inputs: Sequence[GaussianVariable] | GaussianVariable,
        f: Callable[..., Any],
        noise_cov: Any,
        method: str = "linearize",
        *,
        alpha: float = 1e-3,
        beta: float = 2.0,
        kappa: float = 0.0,
        wrap: Sequence[int] | None = None,
        check: bool = True,
    ) -> None:
        if isinstance(inputs, GaussianVariable):
            inputs = (inputs,)
        inputs = tuple(inputs)
        where = f"factor '{name}'"
        for v in (out, *inputs):
            if not isinstance(v, GaussianVariable):
                raise ValueError(f"{where}: every edge must be a GaussianVariable, got {v!r}")
        if not 1 <= len(inputs) <= 4:
            raise ValueError(f"{where}: needs 1 to 4 inputs, got {len(inputs)}")
        if method not in METHODS:
            raise ValueError(f"{where}: method must be one of {METHODS}, got {method!r}")
        if not callable(f):
            raise ValueError(f"{where}: f must be callable, got {f!r}")
        if method == "unscented" and not (alpha > 0 and np.isfinite(alpha)):
            raise ValueError(f"{where}: alpha must be positive, got {alpha}")
        dy = out.dim
        mask = None
        if wrap is not None:
            idx = [int(i) for i in wrap]
            if any(not 0 <= i < dy for i in idx):
                raise ValueError(f"{where}: wrap indices {idx} outside 0..{dy - 1}")
            mask = tuple(i in idx for i in range(dy))
        self.f, self.method = f, method
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self.wrap = mask
        roles = {"y": out, **{f"x{i + 1}": v for i, v in enumerate(inputs)}}
        super().__init__(name, roles, check=check, noise_cov=noise_cov)
        _check_function(self)

    def rules(self) -> dict[str, Rule]:
        return {r: Rule(tuple(o for o in self.roles if o != r))
                for r in self.roles}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        if not check:
            return SimpleNamespace(noise_cov=np.asarray(params["noise_cov"], np.float64))
        dy = self.roles["y"].dim
        cov = check_covariance(params["noise_cov"], f"factor '{self.name}': noise_cov",
                               allow_singular=False)
        check_shape(cov, (..., dy, dy), f"factor '{self.name}': noise_cov")
        return SimpleNamespace(noise_cov=cov)

    def log_density(self, values: dict[str, Any]) -> np.ndarray:
        import jax
        import jax.numpy as jnp

        v = self._values(values)
        xs = [jnp.asarray(v[f"x{i}"], jnp.float64) for i in range(1, len(self.roles))]
        fn = self.f
        for _ in range(xs[0].ndim - 1):
            fn = jax.vmap(fn)
        r = np.asarray(v["y"], np.float64) - np.asarray(fn(*xs))
        if self.wrap is not None:
            mask = np.asarray(self.wrap)
            r = np.where(mask, np.pi - np.mod(np.pi - r, 2 * np.pi), r)
        S = np.asarray(self.prepared.noise_cov)
        sol = np.linalg.solve(S, r[..., None])[..., 0]
        return -0.5 * np.einsum("...i,...i->...", r, sol) - 0.5 * np.linalg.slogdet(
            2 * np.pi * S)[1]


def _check_function(factor: Nonlinear) -> None:
    """f traced once on zeros: its output shape, and for "linearize" its Jacobian (named
    errors before anything runs)."""
    import jax
    import jax.numpy as jnp

    where = f"factor '{factor.name}' (Nonlinear)"
    xs = [jax.ShapeDtypeStruct((v.dim,), jnp.float64) for r, v in factor.roles.items()
          if r != "y"]
    try:
        out = jax.eval_shape(factor.f, *xs)
    except Exception as e:
        raise ValueError(f"{where}: f cannot be traced by JAX on inputs of shapes "
                         f"{[x.shape for x in xs]}: {type(e).__name__}: {e}") from e
    dy = factor.roles["y"].dim
    if getattr(out, "shape", None) != (dy,):
        raise ValueError(f"{where}: f must return shape ({dy},) (variable "
                         f"'{factor.roles['y'].name}'), got {getattr(out, 'shape', out)}")
    if factor.method == "linearize":
        try:
            jax.eval_shape(jax.jacfwd(factor.f, argnums=tuple(range(len(xs)))), *xs)
        except Exception as e:
            raise ValueError(f"{where}: JAX cannot differentiate f, which method='linearize' "
                             f"needs (use jax.numpy, or method='unscented' / 'cubature'): "
                             f"{type(e).__name__}: {e}") from e
