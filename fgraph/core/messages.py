"""Messages as plain array containers that JAX traces (registered pytrees).

Every container stores its arrays in the compiled programs' layout: static dimensions first,
then one batch axis of size B or 1 (``mean (d, B)``, ``cov (d, d, B)``, ``log_p (S, B)``);
see :mod:`fgraph.core.linalg`. Static metadata (a dimension, a support size) is pytree *aux
data*, never a leaf, so rules dispatch on the container's type and read its sizes while
tracing. The public boundary (:class:`fgraph.core.Result`, the parameters users pass) is
batch-first, as everywhere else in fgraph; :func:`to_public` converts.

- :class:`Moment` ``N(x; mean, cov)``: where covariances add (prediction).
- :class:`Canonical` ``exp(−½ xᵀ prec x + etaᵀ x)``: where information adds (fusion); a zero
  precision direction is exactly improper and stays exact.
- :class:`PointMass` ``δ(x − value)``: an observed or decided Gaussian variable.
- :class:`Categorical` ``log_p`` normalised by log-sum-exp when computed (−inf is an exact
  zero); a message's normaliser is not kept (rules that need evidence compute it).
- :class:`OneHot` a decided or observed discrete variable (its support index).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la

__all__ = [
    "Canonical",
    "Categorical",
    "Gaussian",
    "Moment",
    "OneHot",
    "PointMass",
    "as_canonical",
    "as_moment",
    "categorical_from_log",
    "core_ndim",
    "log_probs",
    "series_to_compiled",
    "to_canonical",
    "to_compiled",
    "to_moment",
    "to_public",
]


class Gaussian:
    """Base of the Gaussian containers (for rule dispatch on "any Gaussian form")."""

    __slots__ = ()


class Discrete:
    """Base of the discrete containers."""

    __slots__ = ()


@jax.tree_util.register_pytree_node_class
class Moment(Gaussian):
    """``N(x; mean, cov)``: ``mean (d, *batch)``, ``cov (d, d, *batch)``."""

    __slots__ = ("cov", "mean")

    def __init__(self, mean: Any, cov: Any) -> None:
        self.mean, self.cov = mean, cov

    @property
    def dim(self) -> int:
        return self.mean.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.mean, self.cov), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> Moment:
        return cls(*leaves)

    def __repr__(self) -> str:
        return f"Moment(dim={self.dim}, batch={jnp.shape(self.cov)[2:]})"


@jax.tree_util.register_pytree_node_class
class Canonical(Gaussian):
    """``exp(−½ xᵀ prec x + etaᵀ x)``: ``eta (d, *batch)``, ``prec (d, d, *batch)``."""

    __slots__ = ("eta", "prec")

    def __init__(self, eta: Any, prec: Any) -> None:
        self.eta, self.prec = eta, prec

    @property
    def dim(self) -> int:
        return self.eta.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.eta, self.prec), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> Canonical:
        return cls(*leaves)

    def __repr__(self) -> str:
        return f"Canonical(dim={self.dim}, batch={jnp.shape(self.prec)[2:]})"


@jax.tree_util.register_pytree_node_class
class PointMass(Gaussian):
    """``δ(x − value)``: ``value (d, *batch)`` (an observed or decided Gaussian variable)."""

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    @property
    def dim(self) -> int:
        return self.value.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.value,), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> PointMass:
        return cls(*leaves)

    def __repr__(self) -> str:
        return f"PointMass(dim={self.dim})"


@jax.tree_util.register_pytree_node_class
class Categorical(Discrete):
    """Normalised log-probabilities ``log_p (S, *batch)``."""

    __slots__ = ("log_p",)

    def __init__(self, log_p: Any) -> None:
        self.log_p = log_p

    @property
    def size(self) -> int:
        return self.log_p.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.log_p,), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> Categorical:
        return cls(*leaves)

    def __repr__(self) -> str:
        return f"Categorical(size={self.size})"


@jax.tree_util.register_pytree_node_class
class OneHot(Discrete):
    """A point mass on support index ``index (*batch)`` of a support of ``size`` states."""

    __slots__ = ("index", "size")

    def __init__(self, index: Any, size: int) -> None:
        self.index, self.size = index, size

    def tree_flatten(self) -> tuple[tuple[Any, ...], int]:
        return (self.index,), self.size

    @classmethod
    def tree_unflatten(cls, aux: int, leaves: tuple[Any, ...]) -> OneHot:
        return cls(leaves[0], aux)

    def __repr__(self) -> str:
        return f"OneHot(size={self.size})"


# --------------------------------------------------------------------------- conversions


def as_moment(g: Gaussian) -> Moment:
    """``g`` in moment form: a point mass has zero covariance; a canonical message is inverted
    (NaN where it is improper)."""
    if isinstance(g, Moment):
        return g
    if isinstance(g, PointMass):
        d = g.dim
        return Moment(g.value, jnp.zeros((d, d, 1)))
    return to_moment(g)


def to_moment(c: Canonical) -> Moment:
    """Canonical to moment form, ``cov = prec⁻¹``, ``mean = cov eta`` (Cholesky; NaN where
    the message is improper)."""
    cov = la.spd_inverse(c.prec)
    return Moment(la.matvec(cov, c.eta), cov)


def to_canonical(g: Moment) -> Canonical:
    """Moment to canonical form, ``prec = cov⁻¹``, ``eta = prec mean`` (NaN for a singular
    covariance)."""
    prec = la.spd_inverse(g.cov)
    return Canonical(la.matvec(prec, g.mean), prec)


def as_canonical(g: Gaussian) -> Canonical:
    """``g`` in canonical form (a point mass has none: NaN)."""
    if isinstance(g, Canonical):
        return g
    return to_canonical(as_moment(g))


def categorical_from_log(log_w: Any) -> Categorical:
    """A :class:`Categorical` from unnormalised log-weights ``(S, *batch)``, normalised by
    log-sum-exp (an all −inf column stays −inf, which the backend reports)."""
    top = jnp.max(log_w, axis=0)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    lse = jnp.log(jnp.sum(jnp.exp(log_w - top), axis=0)) + top
    return Categorical(log_w - lse)


def log_probs(m: Discrete) -> Any:
    """The log-probabilities ``(S, *batch)`` of a discrete message."""
    if isinstance(m, Categorical):
        return m.log_p
    states = jnp.arange(m.size).reshape((m.size,) + (1,) * jnp.ndim(m.index))
    return jnp.where(states == m.index, 0.0, -jnp.inf)


# --------------------------------------------------------------------------- layouts


def core_ndim(field: str) -> int:
    """The static (non-batch) rank of a message field."""
    return {"mean": 1, "eta": 1, "value": 1, "log_p": 1, "cov": 2, "prec": 2, "index": 0}[field]


def to_compiled(a: Any, core: int, batch: tuple[int, ...]) -> Any:
    """A public batch-first array ``(*b, *core)`` in the compiled layout ``(*core, B)``: with no
    batch dimensions (``b = ()``) the batch axis has size 1 (shared), otherwise ``b`` is
    broadcast to ``batch`` and flattened to ``B = prod(batch)``."""
    a = jnp.asarray(a)
    n = jnp.ndim(a)
    if n == core:
        return a[..., None]
    cshape = a.shape[n - core:]
    a = jnp.broadcast_to(a, (*batch, *cshape)).reshape((-1, *cshape))
    return jnp.moveaxis(a, 0, -1)


def series_to_compiled(a: Any, core: int, batch: tuple[int, ...]) -> Any:
    """A parameter series ``(*b, N, *core)`` (element t of the series at index t of the axis
    before the parameter's own axes) in the layout ``(N, *core, B)`` a loop slices."""
    a = jnp.asarray(a)
    n = jnp.ndim(a)
    a = jnp.moveaxis(a, n - core - 1, 0)
    if n == core + 1:
        return a[..., None]
    N, cshape = a.shape[0], a.shape[n - core:]
    a = jnp.broadcast_to(a, (N, *batch, *cshape)).reshape((N, -1, *cshape))
    return jnp.moveaxis(a, 1, -1)


def to_public(a: Any, core: int, batch: tuple[int, ...]) -> Any:
    """The inverse of :func:`to_compiled`: ``(*core, 1)`` gives ``(*core)`` (shared),
    ``(*core, B)`` gives ``(*batch, *core)``."""
    if a.shape[-1] == 1 and (len(batch) == 0 or int(np.prod(batch)) != 1):
        return a[..., 0]
    a = jnp.moveaxis(a, -1, 0)
    return a.reshape((*batch, *a.shape[1:]))
