"""Gaussian mixtures with log-weights, and their moment-matched collapse to one Gaussian.

The switching observation factor's message to the state is a mixture over the candidate
``k`` weighted by the message on ``k`` (eq. ``obs_msg_sum``); the paper approximates it by
moment matching, ``Sigma* = sum_k w_k Lambda_k`` when the components share their mean
(sec. ``subsubsec:backwd_msg``). :func:`collapse` is that approximation in general form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgraph.categorical import logsumexp
from fgraph.gaussian import MomentGaussian
from fgraph.linalg import spd_solve, symmetrize
from fgraph.validation import check_covariance, check_finite, check_shape

__all__ = ["GaussianMixture", "collapse", "logpdf", "mixture"]

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False, slots=True)
class GaussianMixture:
    """``sum_m w_m N(x; mean_m, cov_m)`` with ``w ∝ exp(log_w)``.

    ``log_w`` (..., M), ``mean`` (..., M, d), ``cov`` (..., M, d, d); batch dims broadcast
    (e.g. one ``cov`` (M, d, d) shared by a batch of means).
    """

    log_w: np.ndarray
    mean: np.ndarray
    cov: np.ndarray

    @property
    def dim(self) -> int:
        return self.mean.shape[-1]

    @property
    def n_components(self) -> int:
        return self.log_w.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(
            self.log_w.shape[:-1], self.mean.shape[:-2], self.cov.shape[:-3]
        )

    def weights(self) -> np.ndarray:
        """Normalised weights (..., M), computed stably from ``log_w``."""
        return np.exp(self.log_w - logsumexp(self.log_w, axis=-1, keepdims=True))


def mixture(log_w, mean, cov, *, name: str = "mixture", check: bool = True) -> GaussianMixture:
    """Validated :class:`GaussianMixture` (shapes, finiteness, symmetric PSD covariances,
    log-weights without NaN or ``+inf`` and not all ``-inf``)."""
    log_w = np.asarray(log_w, np.float64)
    mean = np.asarray(mean, np.float64)
    cov = np.asarray(cov, np.float64)
    if not check:
        return GaussianMixture(log_w, mean, cov)
    sizes = check_shape(log_w, (..., "M"), f"{name} (log_w)")
    sizes = check_shape(mean, (..., "M", "d"), f"{name} (mean)", sizes)
    check_shape(cov, (..., "M", "d", "d"), f"{name} (cov)", sizes)
    check_finite(mean, f"{name} (mean)")
    check_covariance(cov, f"{name} (cov)")
    if np.isnan(log_w).any() or np.isposinf(log_w).any():
        raise ValueError(f"{name} (log_w): contains NaN or +inf")
    if np.any(np.all(np.isneginf(log_w), axis=-1)):
        raise ValueError(f"{name} (log_w): every component has zero weight (all -inf)")
    try:
        np.broadcast_shapes(log_w.shape[:-1], mean.shape[:-2], cov.shape[:-3])
    except ValueError:
        raise ValueError(
            f"{name}: batch shapes of log_w {log_w.shape}, mean {mean.shape} and cov "
            f"{cov.shape} do not broadcast"
        ) from None
    return GaussianMixture(log_w, mean, cov)


def collapse(mix: GaussianMixture) -> MomentGaussian:
    """Moment-matched single Gaussian: ``m = sum_m w_m m_m`` and
    ``P = sum_m w_m (P_m + (m_m - m)(m_m - m)^T)`` (the mixture's exact first two moments).
    """
    w = mix.weights()
    mean = np.einsum("...m,...md->...d", w, mix.mean)
    dev = mix.mean - mean[..., None, :]
    spread = np.einsum("...m,...md,...me->...de", w, dev, dev)
    within = np.einsum("...m,...mde->...de", w, mix.cov)
    return MomentGaussian(mean, symmetrize(within + spread))


def logpdf(mix: GaussianMixture, x, *, name: str = "mixture") -> np.ndarray:
    """``log sum_m w_m N(x; mean_m, cov_m)`` for ``x`` (..., d) -> (...)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 0 or x.shape[-1] != mix.dim:
        raise ValueError(f"logpdf of {name}: x has shape {x.shape}, expected (..., {mix.dim})")
    r = x[..., None, :] - mix.mean
    z, logdet = spd_solve(mix.cov, r[..., None], name, "component covariance", logdet=True)
    log_n = -0.5 * (np.sum(r * z[..., 0], axis=-1) + logdet + mix.dim * _LOG_2PI)
    log_w = mix.log_w - logsumexp(mix.log_w, axis=-1, keepdims=True)
    return logsumexp(log_w + log_n, axis=-1)
