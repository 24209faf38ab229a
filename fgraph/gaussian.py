"""Gaussian messages in moment form (mean, covariance) and canonical form (eta, precision):
the public, batch-first containers that programs return and rules are tested on.

Moment form ``N(x; m, P)`` is where covariances add (prediction through an affine map).
Canonical form ``exp(-1/2 x^T L x + eta^T x)``, ``eta = L m``, is where information adds
(fusion). A zero covariance is a point mass; a zero eigenvalue of the precision is an exactly
improper (diffuse) direction.

All arrays are float64 with leading batch dimensions that broadcast. Constructors
:func:`moment` and :func:`canonical` validate (``check=True``); the dataclasses do not. The
rules on these messages (products, affine maps, pull-backs) are written once, in
:mod:`fgraph.core.rules` and :mod:`fgraph.core.products`; this module holds the containers,
their conversions and :func:`logpdf` (the density the brute-force checks evaluate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgraph.validation import (
    as_float_array,
    check_covariance,
    check_finite,
    check_precision,
    check_shape,
)

__all__ = [
    "CanonicalGaussian",
    "Gaussian",
    "MomentGaussian",
    "as_canonical",
    "as_moment",
    "canonical",
    "diffuse",
    "logpdf",
    "moment",
    "point_mass",
    "to_canonical",
    "to_moment",
]

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False, slots=True)
class MomentGaussian:
    """``N(x; mean, cov)`` with ``mean`` (..., d) and ``cov`` (..., d, d).

    A zero covariance is a point mass (how clamped variables are represented).
    """

    mean: np.ndarray
    cov: np.ndarray

    @property
    def dim(self) -> int:
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(self.mean.shape[:-1], self.cov.shape[:-2])


@dataclass(frozen=True, eq=False, slots=True)
class CanonicalGaussian:
    """``exp(-1/2 x^T prec x + eta^T x)`` with ``eta`` (..., d) and ``prec`` (..., d, d).

    ``eta = prec @ mean`` for a proper message; zero-precision directions are improper.
    """

    eta: np.ndarray
    prec: np.ndarray

    @property
    def dim(self) -> int:
        return self.eta.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(self.eta.shape[:-1], self.prec.shape[:-2])


# --------------------------------------------------------------------------- constructors


def _check_pair(vec: np.ndarray, mat: np.ndarray, vec_name: str, mat_name: str) -> None:
    sizes = check_shape(vec, (..., "d"), vec_name)
    check_shape(mat, (..., "d", "d"), mat_name, sizes)
    try:
        np.broadcast_shapes(vec.shape[:-1], mat.shape[:-2])
    except ValueError:
        raise ValueError(
            f"{vec_name} and {mat_name}: batch shapes {vec.shape[:-1]} and {mat.shape[:-2]} "
            "do not broadcast"
        ) from None


def moment(
    mean: np.ndarray, cov: np.ndarray, *, name: str = "message", check: bool = True
) -> MomentGaussian:
    """Validated :class:`MomentGaussian`: finite mean, symmetric PSD covariance.

    ``check=False`` only converts to float64 arrays.
    """
    if not check:
        return MomentGaussian(np.asarray(mean, np.float64), np.asarray(cov, np.float64))
    mean = check_finite(mean, f"{name} (mean)")
    cov = as_float_array(cov, f"{name} (cov)")
    _check_pair(mean, cov, f"{name} (mean)", f"{name} (cov)")
    cov = check_covariance(cov, f"{name} (cov)")
    return MomentGaussian(mean, cov)


def canonical(
    eta: np.ndarray, prec: np.ndarray, *, name: str = "message", check: bool = True
) -> CanonicalGaussian:
    """Validated :class:`CanonicalGaussian`: finite eta, symmetric PSD precision.

    Zero eigenvalues of ``prec`` (improper directions) are allowed.
    """
    if not check:
        return CanonicalGaussian(np.asarray(eta, np.float64), np.asarray(prec, np.float64))
    eta = check_finite(eta, f"{name} (eta)")
    prec = as_float_array(prec, f"{name} (prec)")
    _check_pair(eta, prec, f"{name} (eta)", f"{name} (prec)")
    prec = check_precision(prec, f"{name} (prec)")
    return CanonicalGaussian(eta, prec)


def diffuse(dim: int, batch_shape: tuple[int, ...] = ()) -> CanonicalGaussian:
    """The exactly uninformative message: all-zero precision and eta (the ``sigma_0^2 ->
    infinity`` limit of the paper's terminal backward belief)."""
    batch_shape = tuple(batch_shape)
    return CanonicalGaussian(np.zeros((*batch_shape, dim)), np.zeros((*batch_shape, dim, dim)))


def point_mass(value: np.ndarray) -> MomentGaussian:
    """A point mass at ``value`` (..., d): zero covariance (a clamped variable)."""
    value = np.asarray(value, np.float64)
    if value.ndim == 0:
        raise ValueError(f"point_mass: value must have shape (..., d), got {value.shape}")
    return MomentGaussian(value, np.zeros((*value.shape, value.shape[-1])))


# --------------------------------------------------------------------------- conversions


def _inverse_solve(M: np.ndarray, v: np.ndarray, name: str, what: str,
                   hint: str) -> tuple[np.ndarray, np.ndarray]:
    """``(M⁻¹, M⁻¹ v)`` for symmetric positive-definite ``M`` (..., d, d), the inverse exactly
    symmetric; a ``ValueError`` names ``name`` and the first failing batch index otherwise."""
    M = np.asarray(M, np.float64)
    v = np.asarray(v, np.float64)
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        L = None
    if L is None or not np.isfinite(L).all():
        flat = M.reshape((-1, *M.shape[-2:]))
        for i, m in enumerate(flat):
            bad = not np.isfinite(m).all()
            if not bad:
                try:
                    np.linalg.cholesky(m)
                    continue
                except np.linalg.LinAlgError:
                    pass
            index = tuple(int(j) for j in np.unravel_index(i, M.shape[:-2]))
            at = f" at batch index {index}" if index else ""
            problem = "contains NaN or inf" if bad else "is not positive definite"
            raise ValueError(f"{name}: {what} {problem}{at} (Cholesky failed){hint}")
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    L_inv = np.linalg.solve(L, eye)
    inv = np.swapaxes(L_inv, -1, -2) @ L_inv
    return inv, (inv @ v[..., None])[..., 0]


def to_canonical(g: MomentGaussian, *, name: str = "message") -> CanonicalGaussian:
    """Moment to canonical form: ``prec = P^{-1}``, ``eta = P^{-1} m`` (Cholesky).

    Raises ``ValueError`` naming the message for a singular covariance (a point mass or
    a degenerate direction has infinite precision and no canonical form).
    """
    prec, eta = _inverse_solve(
        g.cov, g.mean, name, "covariance", hint="; a singular covariance has no canonical form"
    )
    return CanonicalGaussian(eta, prec)


def to_moment(c: CanonicalGaussian, *, name: str = "message") -> MomentGaussian:
    """Canonical to moment form: ``P = prec^{-1}``, ``m = P eta`` (Cholesky).

    Raises ``ValueError`` naming the message if any direction is improper (zero precision).
    """
    cov, mean = _inverse_solve(
        c.prec, c.eta, name, "precision",
        hint="; the message is improper (a zero-precision direction) and has no moment form",
    )
    return MomentGaussian(mean, cov)


Gaussian = MomentGaussian | CanonicalGaussian  # type alias (Python >= 3.10)


def as_canonical(g: Gaussian, *, name: str = "message") -> CanonicalGaussian:
    """``g`` in canonical form (converted if it is in moment form)."""
    return g if isinstance(g, CanonicalGaussian) else to_canonical(g, name=name)


def as_moment(g: Gaussian, *, name: str = "message") -> MomentGaussian:
    """``g`` in moment form (converted if it is in canonical form)."""
    return g if isinstance(g, MomentGaussian) else to_moment(g, name=name)


def logpdf(g: MomentGaussian, x: np.ndarray, *, name: str = "message") -> np.ndarray:
    """``log N(x; mean, cov)`` for ``x`` (..., d) broadcasting against the batch -> (...)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 0 or x.shape[-1] != g.dim:
        raise ValueError(f"logpdf of {name}: x has shape {x.shape}, expected (..., {g.dim})")
    r = x - g.mean
    _, z = _inverse_solve(g.cov, r, name, "covariance", "")
    logdet = np.linalg.slogdet(g.cov)[1]
    return -0.5 * (np.sum(r * z, axis=-1) + logdet + g.dim * _LOG_2PI)
