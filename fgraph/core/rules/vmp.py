"""Variational (mean-field) rules: Gamma and Wishart priors, and the Gaussian factor with an
unknown precision ``N(y; m, (s Λ)⁻¹)``.

The message toward an edge is ``exp E_q[log f]`` over the *marginals* q of the other edges
(RxInfer's ``q_`` inputs; the factor has marginal inputs, see
:class:`fgraph.core.families.Adapter`), with ``E[Λ] = E[τ] I`` for a Gamma precision:

- toward y: ``N(y; E[m], (s E[Λ])⁻¹)`` in canonical form, and symmetrically toward m;
- toward a Gamma τ: ``Gamma(1 + d/2, s/2 · E‖y − m‖²)``, toward a Wishart Λ:
  ``W(df = d + 2, V⁻¹ = s E[(y − m)(y − m)ᵀ])``, with
  ``E[(y − m)(y − m)ᵀ] = (E y − E m)(E y − E m)ᵀ + Cov y + Cov m``.

Repeated in an iterated schedule these are variational message passing (coordinate ascent
on the ELBO); the free energy is :mod:`fgraph.core.free_energy_vmp`.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la
from fgraph.core.families import Adapter, register
from fgraph.core.messages import Canonical, PointMass, as_moment
from fgraph.core.messages_vmp import Gamma, Wishart
from fgraph.core.products import multiply
from fgraph.core.rules.table import rule

__all__ = ["expected_precision", "gamma_prior", "to_gaussian", "to_precision", "wishart_prior"]


@rule("GammaPrior", "tau")
def gamma_prior(p: dict[str, Any]) -> Gamma:
    """The prior itself."""
    return Gamma(p["shape"], p["rate"])


@rule("WishartPrior", "precision")
def wishart_prior(p: dict[str, Any]) -> Wishart:
    """The prior itself, stored with ``V⁻¹``."""
    return Wishart(p["df"], la.spd_inverse(p["scale"]))


def _marginal(incoming: Any, own: Any) -> Any:
    if isinstance(incoming, PointMass):
        return incoming
    return multiply([incoming, own])


def _moments(q: Any) -> tuple[Any, Any]:
    if isinstance(q, PointMass):
        return q.value, jnp.zeros((q.dim, q.dim, 1))
    g = as_moment(q)
    return g.mean, g.cov


def expected_precision(q: Any, d: int) -> Any:
    """``E[Λ] (d, d, B)`` under a Gamma (``E[τ] I``) or Wishart marginal."""
    if isinstance(q, Gamma):
        return la.eye(d) * q.mean()[None, None]
    return q.mean()


def _split(msgs: tuple[Any, ...]) -> tuple[list[Any], list[Any]]:
    """Marginals on (y, mean, precision) from the marginal inputs (after the two incoming
    messages on the other edges)."""
    inc, own = msgs[2:5], msgs[5:8]
    return [_marginal(i, o) for i, o in zip(inc, own)], list(inc)


def to_gaussian(p: dict[str, Any], *msgs: Any, other: int) -> Canonical:
    """Toward y (``other = 1``: reads q(m)) or m (``other = 0``: reads q(y))."""
    q, _ = _split(msgs)
    mean, _ = _moments(q[other])
    d = mean.shape[0]
    prec = p["scale"][None, None] * expected_precision(q[2], d)
    return Canonical(la.matvec(prec, mean), la.sym(prec))


def to_precision(p: dict[str, Any], *msgs: Any) -> Gamma | Wishart:
    """Toward the precision: ``Gamma(1 + d/2, s/2 tr E[(y−m)(y−m)ᵀ])`` or
    ``W(d + 2, s E[(y−m)(y−m)ᵀ])``."""
    q, inc = _split(msgs)
    my, Py = _moments(q[0])
    mm, Pm = _moments(q[1])
    r = my - mm
    E = la.outer(r, r) + Py + Pm
    s = p["scale"]
    d = r.shape[0]
    if isinstance(inc[2], Gamma):
        tr = sum(E[i, i] for i in range(d))
        return Gamma(jnp.broadcast_to(1.0 + 0.5 * d, tr.shape), 0.5 * s * tr)
    return Wishart(jnp.broadcast_to(d + 2.0, E.shape[-1:]), la.sym(s[None, None] * E))


for _role, _fn in (("y", to_gaussian), ("mean", to_gaussian), ("precision", to_precision)):
    rule("GaussianMeanPrecision", _role, *(object,) * 8)(_fn)


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, np.float64)


register("GammaPrior", Adapter(lambda f, p: {"shape": _f64(p["shape"]), "rate": _f64(p["rate"])},
                               {"shape": 0, "rate": 0}))
register("WishartPrior", Adapter(lambda f, p: {"df": _f64(p["df"]), "scale": _f64(p["scale"])},
                                 {"df": 0, "scale": 2}))
register("GaussianMeanPrecision", Adapter(
    lambda f, p: {"scale": _f64(p["scale"])}, {"scale": 0},
    static=lambda f, r: {"other": {"y": 1, "mean": 0}[r]} if r != "precision" else {},
    marginals=True))
