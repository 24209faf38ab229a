"""Products of messages on one variable, and stacking messages along a batch axis.

The engine multiplies the messages arriving at a variable to form variable→factor messages
and beliefs (:func:`multiply`); :func:`stack` joins same-shaped messages of many variables
(a chain's time steps) so that their beliefs are computed in one batched call.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fgraph import kernels
from fgraph.categorical import Categorical
from fgraph.categorical import product as categorical_product
from fgraph.factors._fast import eye, inv_nonsingular, mm, mv, sym
from fgraph.factors._small import general_inverse2
from fgraph.factors.evidence import PointMass
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, to_canonical, to_moment
from fgraph.variables import Variable

__all__ = ["belief_of", "concat", "multiply", "multiply2", "stack", "take"]


def multiply(msgs: list[Any]) -> Any:
    """Product of messages on one variable (all Gaussian or all categorical).

    Canonical messages add. A single moment-form message among them is fused in Kalman
    form, ``P' = (I + P Λ)⁻¹ P`` and ``m' = (I + P Λ)⁻¹ (m + P η)`` (eqs. ``eq:kf_update_cov``,
    ``eq:kf_update_mean`` without forming P⁻¹; ``I + P Λ`` has eigenvalues ≥ 1), which returns
    moment form and is exact for a point mass (P = 0); further moment messages are converted
    to canonical form.
    """
    if len(msgs) == 1:
        return msgs[0]
    if len(msgs) == 2:
        return multiply2(msgs[0], msgs[1])
    if isinstance(msgs[0], Categorical):
        return categorical_product(*msgs)
    return _multiply(msgs)


def multiply2(a: Any, b: Any) -> Any:
    """:func:`multiply` of two messages (the chain case, without the general loop)."""
    if b.__class__ is CanonicalGaussian:
        if a.__class__ is CanonicalGaussian:
            return CanonicalGaussian(a.eta + b.eta, a.prec + b.prec)
        if a.__class__ is MomentGaussian:
            return _fuse(a, b.eta, b.prec)
    elif a.__class__ is CanonicalGaussian and b.__class__ is MomentGaussian:
        return _fuse(b, a.eta, a.prec)
    if isinstance(a, Categorical):
        return categorical_product(a, b)
    return _multiply([a, b])


def _multiply(msgs: list[Any]) -> Any:
    """The general product of Gaussian messages (see :func:`multiply`)."""
    mom = None
    eta = prec = None
    for m in msgs:
        if m.__class__ is CanonicalGaussian:
            if eta is None:
                eta, prec = m.eta, m.prec
            else:
                eta, prec = eta + m.eta, prec + m.prec
        elif mom is None and isinstance(m, MomentGaussian):
            mom = m
        elif not isinstance(m, (MomentGaussian, CanonicalGaussian)):
            raise ValueError(
                f"multiply: a {type(m).__name__} message has no closed-form product with "
                "the others; schedule the rule that sends it with collapse=True"
            )
        else:
            c = m if isinstance(m, CanonicalGaussian) else to_canonical(m)
            if eta is None:
                eta, prec = c.eta, c.prec
            else:
                eta, prec = eta + c.eta, prec + c.prec
    if mom is None:
        return CanonicalGaussian(eta, prec)
    if eta is None or isinstance(mom, PointMass):
        return mom
    return _fuse(mom, eta, prec)


def _fuse(mom: MomentGaussian, eta: np.ndarray, prec: np.ndarray) -> MomentGaussian:
    """N(m, P) · exp(−½ xᵀΛx + ηᵀx) in moment form, without inverting P."""
    P = mom.cov
    m = mom.mean
    if kernels.ENABLED and P.shape[-1] in kernels.FUSE_DIMS and (args := kernels.inputs(
            ((P, 2), (prec, 2)), ((m, 1), (eta, 1)))) is not None:
        # one compiled pass (covariance exactly symmetric)
        batch, (P_, prec_, m_, eta_) = args
        mean, cov = kernels.fuse(m_, P_, eta_, prec_)
        return MomentGaussian(kernels.unflat(mean, batch), kernels.unflat(cov, batch))
    if P.shape[-1] == 2 and P.ndim == 2 and prec.ndim == 2 and eta.ndim == 1 and (
            mom.mean.ndim == 1):
        return _fuse2(mom, eta, prec)
    M = eye(P.shape[-1]) + mm(P, prec)
    M_inv = general_inverse2(M) if M.shape[-1] == 2 else inv_nonsingular(M)
    cov = mm(M_inv, P)
    mean = mv(M_inv, mom.mean + mv(P, eta))  # M⁻¹ (m + P η)
    # M⁻¹ P is symmetric in exact arithmetic; rules symmetrise what they pass on and
    # beliefs are symmetrised in `_belief`, so rounding cannot accumulate.
    return MomentGaussian(mean, cov)


def _fuse2(mom: MomentGaussian, eta: np.ndarray, prec: np.ndarray) -> MomentGaussian:
    """:func:`_fuse` for one 2 × 2 pair on Python floats (e.g. q(u) of a control decision):
    M = I + P Λ, covariance M⁻¹ P and mean M⁻¹ (m + P η), M inverted in closed form
    (det M ≥ 1)."""
    (p00, p01), (p10, p11) = mom.cov.tolist()
    (l00, l01), (l10, l11) = prec.tolist()
    m0, m1 = mom.mean.tolist()
    e0, e1 = eta.tolist()
    a, b = 1.0 + p00 * l00 + p01 * l10, p00 * l01 + p01 * l11
    c, d = p10 * l00 + p11 * l10, 1.0 + p10 * l01 + p11 * l11
    r = 1.0 / (a * d - b * c)
    i00, i01, i10, i11 = d * r, -b * r, -c * r, a * r
    r0, r1 = m0 + p00 * e0 + p01 * e1, m1 + p10 * e0 + p11 * e1
    return MomentGaussian(
        np.array((i00 * r0 + i01 * r1, i10 * r0 + i11 * r1)),
        np.array(((i00 * p00 + i01 * p10, i00 * p01 + i01 * p11),
                  (i10 * p00 + i11 * p10, i10 * p01 + i11 * p11))))


def stack(msgs: list[Any]) -> Any:
    """Stack same-type messages along a new last batch axis (..., n, ...)."""
    first = msgs[0]
    if isinstance(first, Categorical):
        return Categorical(first.support, _stack_arrays([m.log_p for m in msgs], 1))
    if isinstance(first, CanonicalGaussian):
        return CanonicalGaussian(_stack_arrays([m.eta for m in msgs], 1),
                                 _stack_arrays([m.prec for m in msgs], 2))
    return first.__class__(_stack_arrays([m.mean for m in msgs], 1),
                           _stack_arrays([m.cov for m in msgs], 2))


def _stack_arrays(arrays: list[np.ndarray], core: int) -> np.ndarray:
    shape = arrays[0].shape
    if any(a.shape != shape for a in arrays):
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        arrays = [np.broadcast_to(a, shape) for a in arrays]
    out = np.array(arrays)  # (n, ..., core): one C-level copy
    return np.moveaxis(out, 0, out.ndim - 1 - core)



def belief_of(var: Variable, msgs: list[Any]) -> Any:
    """The normalised belief from the messages into ``var``: categoricals normalised,
    Gaussians in moment form when proper (symmetrised), canonical form otherwise."""
    out = multiply(msgs)
    if isinstance(out, Categorical):
        return out.normalized()
    if isinstance(out, CanonicalGaussian):
        try:
            return to_moment(out, name=f"belief of '{var.name}'")
        except ValueError:
            return out
    if isinstance(out, PointMass):
        return out
    return MomentGaussian(out.mean, sym(out.cov))


def shapes(m: Any) -> tuple[tuple[int, ...], ...]:
    """The array shapes of a message (for grouping messages that stack)."""
    if isinstance(m, Categorical):
        return (m.log_p.shape,)
    if isinstance(m, CanonicalGaussian):
        return (m.eta.shape, m.prec.shape)
    return (m.mean.shape, m.cov.shape)


def _fields(m: Any) -> tuple[tuple[np.ndarray, int], ...]:
    """A message's arrays with their number of core (non-batch) axes."""
    if isinstance(m, Categorical):
        return ((m.log_p, 1),)
    if isinstance(m, CanonicalGaussian):
        return ((m.eta, 1), (m.prec, 2))
    return ((m.mean, 1), (m.cov, 2))


def _rebuild(like: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(like, Categorical):
        return Categorical(like.support, arrays[0])
    return like.__class__(*arrays)


def concat(parts: list[Any]) -> Any:
    """Concatenate stacked messages along their stack axis (the last batch axis)."""
    arrays = []
    for j, (_, core) in enumerate(_fields(parts[0])):
        items = [_fields(p)[j][0] for p in parts]
        shape = np.broadcast_shapes(*(a.shape[:-1 - core] for a in items))
        items = [np.broadcast_to(a, (*shape, *a.shape[-1 - core:])) for a in items]
        arrays.append(np.concatenate(items, axis=-1 - core))
    return _rebuild(parts[0], arrays)


def take(m: Any, index: np.ndarray) -> Any:
    """Reorder a stacked message along its stack axis."""
    return _rebuild(m, [np.take(a, index, axis=-1 - core) for a, core in _fields(m)])
