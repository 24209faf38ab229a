"""Messages on precisions, for variational message passing: Gamma and Wishart (pytrees).

Same layout as :mod:`fgraph.core.messages` (static axes first, one batch axis last):

- :class:`Gamma` ``Gamma(τ; shape a, rate b) ∝ τ^(a−1) exp(−b τ)``: ``shape (B,)``,
  ``rate (B,)``; the uniform (flat) message is ``a = 1, b = 0``. Messages multiply by adding
  natural parameters ``(a − 1, −b)``.
- :class:`Wishart` ``W(Λ; df ν, scale V) ∝ |Λ|^((ν−d−1)/2) exp(−½ tr(V⁻¹ Λ))``, stored as
  ``df (B,)`` and ``inv_scale = V⁻¹ (d, d, B)`` so that products add: natural parameters
  ``((ν − d − 1)/2, −½ V⁻¹)``; the uniform message is ``ν = d + 1, V⁻¹ = 0``.

The expectations the mean-field rules read (``E[τ]``, ``E[log τ]``, ``E[Λ] = ν V``,
``E[log|Λ|]``) and the entropies the free energy needs live here, once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import digamma, gammaln

from fgraph.core import linalg as la

__all__ = [
    "Gamma",
    "GammaBelief",
    "PrecisionMessage",
    "Wishart",
    "WishartBelief",
    "uniform_precision",
]


class PrecisionMessage:
    """Base of the precision messages (rule dispatch on "any precision message")."""

    __slots__ = ()


@jax.tree_util.register_pytree_node_class
class Gamma(PrecisionMessage):
    """``Gamma(τ; shape, rate)``: ``shape (B,)``, ``rate (B,)``."""

    __slots__ = ("rate", "shape")

    def __init__(self, shape: Any, rate: Any) -> None:
        self.shape, self.rate = shape, rate

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.shape, self.rate), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> Gamma:
        return cls(*leaves)

    def natural(self) -> tuple[Any, ...]:
        return (self.shape - 1.0, -self.rate)

    @classmethod
    def from_natural(cls, nat: tuple[Any, ...]) -> Gamma:
        return cls(nat[0] + 1.0, -nat[1])

    def mean(self) -> Any:
        """``E[τ] = a / b``."""
        return self.shape / self.rate

    def mean_log(self) -> Any:
        """``E[log τ] = ψ(a) − log b``."""
        return digamma(self.shape) - jnp.log(self.rate)

    def entropy(self) -> Any:
        """``a − log b + log Γ(a) + (1 − a) ψ(a)``."""
        a, b = self.shape, self.rate
        return a - jnp.log(b) + gammaln(a) + (1.0 - a) * digamma(a)

    def __repr__(self) -> str:
        return f"Gamma(batch={jnp.shape(self.shape)})"


def _mvdigamma(x: Any, d: int) -> Any:
    return sum(digamma(0.5 * (x - i)) for i in range(d))


def _mvgammaln(x: Any, d: int) -> Any:
    return 0.25 * d * (d - 1) * np.log(np.pi) + sum(gammaln(0.5 * (x - i)) for i in range(d))


@jax.tree_util.register_pytree_node_class
class Wishart(PrecisionMessage):
    """``W(Λ; df, V)`` stored as ``df (B,)`` and ``inv_scale = V⁻¹ (d, d, B)``."""

    __slots__ = ("df", "inv_scale")

    def __init__(self, df: Any, inv_scale: Any) -> None:
        self.df, self.inv_scale = df, inv_scale

    @property
    def dim(self) -> int:
        return self.inv_scale.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.df, self.inv_scale), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> Wishart:
        return cls(*leaves)

    def natural(self) -> tuple[Any, ...]:
        return (0.5 * (self.df - self.dim - 1.0), -0.5 * self.inv_scale)

    @classmethod
    def from_natural(cls, nat: tuple[Any, ...]) -> Wishart:
        d = nat[1].shape[0]
        return cls(2.0 * nat[0] + d + 1.0, -2.0 * nat[1])

    def mean(self) -> Any:
        """``E[Λ] = ν V``."""
        return self.df[None, None] * la.spd_inverse(self.inv_scale)

    def mean_logdet(self) -> Any:
        """``E[log|Λ|] = Σᵢ ψ((ν − i)/2) + d log 2 − log|V⁻¹|``."""
        d = self.dim
        return _mvdigamma(self.df, d) + d * np.log(2.0) - \
            la.logdet_cholesky(la.cholesky(self.inv_scale))

    def entropy(self) -> Any:
        """``(d+1)/2 log|V| + d(d+1)/2 log 2 + log Γ_d(ν/2) − (ν−d−1)/2 ψ_d(ν/2) + ν d/2``."""
        d, nu = self.dim, self.df
        logdet_V = -la.logdet_cholesky(la.cholesky(self.inv_scale))
        return (0.5 * (d + 1) * logdet_V + 0.5 * d * (d + 1) * np.log(2.0)
                + _mvgammaln(nu, d) - 0.5 * (nu - d - 1.0) * _mvdigamma(nu, d) + 0.5 * nu * d)

    def __repr__(self) -> str:
        return f"Wishart(dim={self.dim}, batch={jnp.shape(self.df)})"


def uniform_precision(dim: int) -> PrecisionMessage:
    """The flat message on a precision of ``dim`` (Gamma for 1, Wishart otherwise)."""
    if dim == 1:
        return Gamma(jnp.ones((1,)), jnp.zeros((1,)))
    return Wishart(jnp.full((1,), dim + 1.0), jnp.zeros((dim, dim, 1)))


def multiply_precision(msgs: list[Any]) -> PrecisionMessage:
    """The product of precision messages of one type: natural parameters add."""
    cls = type(msgs[0])
    if any(type(m) is not cls for m in msgs):
        raise ValueError(f"cannot multiply precision messages of types "
                         f"{sorted({type(m).__name__ for m in msgs})}")
    nats = [m.natural() for m in msgs]
    return cls.from_natural(tuple(sum(col) for col in zip(*nats)))


@dataclass(frozen=True)
class GammaBelief:
    """A Gamma belief or message, batch-first numpy arrays (``mean = shape / rate``)."""

    shape: np.ndarray
    rate: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        return self.shape / self.rate

    def take(self, i: Any) -> GammaBelief:
        """Element(s) ``i`` of a stack (the stack axis is the last)."""
        return GammaBelief(self.shape[..., i], self.rate[..., i])


@dataclass(frozen=True)
class WishartBelief:
    """A Wishart belief or message: ``df (...)``, ``scale (..., d, d)`` (``mean = df · scale``)."""

    df: np.ndarray
    scale: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        return self.df[..., None, None] * self.scale

    def take(self, i: Any) -> WishartBelief:
        """Element(s) ``i`` of a stack (the stack axis precedes the matrix axes)."""
        return WishartBelief(self.df[..., i], self.scale[..., i, :, :])


def to_public_precision(m: PrecisionMessage, arr: Any) -> GammaBelief | WishartBelief:
    """A compiled precision message as a public belief (``arr(a, core)`` converts layout)."""
    if isinstance(m, Gamma):
        return GammaBelief(arr(m.shape, 0), arr(m.rate, 0))
    inv = arr(m.inv_scale, 2)
    return WishartBelief(arr(m.df, 0), np.linalg.inv(inv))
