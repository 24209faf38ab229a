"""Gaussian messages in moment form (mean, covariance) and canonical form (eta, precision).

Moment form ``N(x; m, P)`` is where covariances add (prediction through an affine map,
eq. ``kf_update_cov``'s ``A P A^T + Q``). Canonical form ``exp(-1/2 x^T L x + eta^T x)``,
``eta = L m``, is where information adds (fusion, eq. ``kf_update_cov``/``kf_update_mean``
and ``P_fuse``/``m_fuse``). A zero eigenvalue of the precision is an exactly improper
(diffuse) direction: the paper's ``sigma^2 >> 1`` priors (sec. ``subsubsec:backwd_msg``)
are the finite approximation of it, and every operation here converges to the exact
zero-precision result as ``sigma^2 -> infinity``.

All arrays are float64 with leading batch dimensions that broadcast. Constructors
:func:`moment` and :func:`canonical` validate (``check=True``); the dataclasses and the
operations do not, beyond cheap dimension checks, so they stay fast in inner loops.
The types, constructors and conversions live in :mod:`fgraph.gaussian_forms` and are
re-exported here: ``import fgraph.gaussian as G`` is the whole API.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fgraph.gaussian_forms import (
    CanonicalGaussian,
    Gaussian,
    MomentGaussian,
    as_canonical,
    as_moment,
    canonical,
    diffuse,
    moment,
    point_mass,
    to_canonical,
    to_moment,
)
from fgraph.linalg import (
    cho_solve_batched,
    matmul,
    matvec,
    sandwich,
    solve,
    solve_augmented,
    spd_solve,
    symmetrize,
    try_spd_solve,
    whitened_gain,
)
from fgraph.soa import use_soa
from fgraph.validation import PSD_RTOL

__all__ = [
    "CanonicalGaussian",
    "Gaussian",
    "MomentGaussian",
    "affine",
    "affine_backward",
    "as_canonical",
    "as_moment",
    "canonical",
    "cho_solve_batched",
    "condition",
    "diffuse",
    "log_evidence",
    "log_normalizer",
    "logpdf",
    "marginal",
    "moment",
    "point_mass",
    "product",
    "symmetrize",
    "to_canonical",
    "to_moment",
]

_LOG_2PI = math.log(2.0 * math.pi)
# An eigenvalue of an integrated-out precision block below this fraction of the largest one
# is treated as exactly zero (an improper direction) by `marginal`.
_NULL_RTOL = 1e-13


# --------------------------------------------------------------------------- operations


def product(*msgs: CanonicalGaussian) -> CanonicalGaussian:
    """Product of canonical messages: natural parameters add (eq. ``P_fuse``, ``m_fuse``).

    Batch shapes broadcast. Zero-precision directions stay exact.
    """
    if len(msgs) == 2:  # the common case, kept lean
        a, b = msgs
        if type(a) is CanonicalGaussian and type(b) is CanonicalGaussian and (
            a.eta.shape[-1] == b.eta.shape[-1]
        ):
            return CanonicalGaussian(a.eta + b.eta, a.prec + b.prec)
    if not msgs:
        raise ValueError("product: needs at least one message")
    eta, prec = None, None
    for i, m in enumerate(msgs):
        if not isinstance(m, CanonicalGaussian):
            raise ValueError(
                f"product: message {i} is a {type(m).__name__}; convert with to_canonical"
            )
        if m.dim != msgs[0].dim:
            raise ValueError(f"product: message {i} has dimension {m.dim}, message 0 {msgs[0].dim}")
        eta = m.eta if eta is None else eta + m.eta
        prec = m.prec if prec is None else prec + m.prec
    return CanonicalGaussian(eta, prec)


def _split_dims(dims: Sequence[int], d: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    idx = np.asarray(dims, dtype=np.intp).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= d):
        raise ValueError(f"{what}: dims {idx.tolist()} out of range for dimension {d}")
    if len(set(idx.tolist())) != idx.size:
        raise ValueError(f"{what}: dims {idx.tolist()} contain duplicates")
    rest = np.setdiff1d(np.arange(d), idx)
    return idx, rest


def _block(M: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return M[..., rows[:, None], cols]


def marginal(g: Gaussian, dims: Sequence[int], *, name: str = "message") -> Gaussian:
    """Marginal onto ``dims`` (in that order), for either form.

    Moment form selects the sub-vector and sub-matrix. Canonical form takes the Schur
    complement ``prec_aa - prec_ab prec_bb^{-1} prec_ba`` over the integrated-out dims ``b``.
    Improper (zero-precision) directions among ``b`` integrate to a constant factor: the
    result is the exact ``sigma^2 -> infinity`` limit (pseudo-inverse of ``prec_bb``). For
    a PSD precision such a direction cannot be coupled to the kept dims; if it is (an
    indefinite precision) the integral is ill-posed and a ``ValueError`` names the message.
    An ``eta`` component along such a direction only scales the (infinite) constant.
    """
    idx, rest = _split_dims(dims, g.dim, f"marginal of {name}")
    if isinstance(g, MomentGaussian):
        return MomentGaussian(g.mean[..., idx], _block(g.cov, idx, idx))
    if not isinstance(g, CanonicalGaussian):
        raise ValueError(f"marginal: {name} is a {type(g).__name__}, not a Gaussian message")
    eta_a, eta_b = g.eta[..., idx], g.eta[..., rest]
    prec_aa = _block(g.prec, idx, idx)
    if rest.size == 0:
        return CanonicalGaussian(eta_a, prec_aa)
    prec_ab = _block(g.prec, idx, rest)
    prec_bb = _block(g.prec, rest, rest)
    prec_ba = np.swapaxes(prec_ab, -1, -2)
    sol = solve_augmented(try_spd_solve, prec_bb, prec_ba, eta_b)
    if sol is None:  # improper directions among the integrated-out dims
        pinv = _pinv_decoupled(prec_bb, prec_ab, g.prec, idx, rest, name)
        sol = pinv @ prec_ba, matvec(pinv, eta_b)
    prec = symmetrize(prec_aa - prec_ab @ sol[0])
    return CanonicalGaussian(eta_a - matvec(prec_ab, sol[1]), prec)


def _pinv_decoupled(
    prec_bb: np.ndarray, prec_ab: np.ndarray, prec: np.ndarray, idx: np.ndarray,
    rest: np.ndarray, name: str,
) -> np.ndarray:
    """``pinv(prec_bb)`` for a singular ``prec_bb`` (improper directions among the
    integrated-out dims).

    For a PSD precision, a null vector ``v`` of ``prec_bb`` is decoupled from the kept dims:
    ``[u; t v]^T prec [u; t v] >= 0`` for all ``t`` forces ``(u^T prec_ab v)^2 <= (v^T prec_bb
    v)(u^T prec_aa u) = 0``. So the pseudo-inverse gives the exact ``sigma^2 -> infinity``
    limit of the regularised Schur complement. A negative eigenvalue, or a coupled null
    direction, beyond the PSD tolerance of :func:`fgraph.validation.check_precision` means
    the precision is indefinite: the integral is ill-posed and we raise.
    """
    w, V = np.linalg.eigh(prec_bb)
    top = np.maximum(np.abs(prec).max(axis=(-2, -1)), np.finfo(np.float64).tiny)[..., None]
    null = w <= _NULL_RTOL * top
    coupling = np.linalg.norm(prec_ab @ V, axis=-2)  # (..., n_b), one per eigenvector
    allowed = (np.maximum(w, 0.0) + PSD_RTOL * top) * top * prec.shape[-1]
    bad = (w < -PSD_RTOL * top) | (null & (coupling**2 > allowed))
    if np.any(bad):
        where = np.argwhere(bad)[0]
        batch = tuple(int(i) for i in where[:-1])
        at = f" at batch index {batch}" if batch else ""
        raise ValueError(
            f"marginal of {name}: integrating out dims {rest.tolist()} is ill-posed{at}: the "
            "precision is indefinite (a negative or a zero-precision direction among them "
            f"coupled to the kept dims {idx.tolist()}), so the integral diverges"
        )
    inv_w = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    return (V * inv_w[..., None, :]) @ np.swapaxes(V, -1, -2)


def affine(
    g: MomentGaussian,
    A: np.ndarray,
    b: np.ndarray | None = None,
    noise_cov: np.ndarray | None = None,
) -> MomentGaussian:
    """Forward message through ``y = A x + b + noise``, ``noise ~ N(0, noise_cov)``:
    ``N(y; A m + b, A P A^T + noise_cov)`` (the prediction step before eq.
    ``kf_update_cov``). ``A`` is (..., m, d), ``b`` (..., m), ``noise_cov`` (..., m, m)."""
    A = np.asarray(A, np.float64)
    if A.ndim < 2 or A.shape[-1] != g.dim:
        raise ValueError(f"affine: A has shape {A.shape}, expected (..., m, {g.dim})")
    mean = matvec(A, g.mean)
    cov = sandwich(A, g.cov)
    if b is not None:
        mean = mean + b
    if noise_cov is not None:
        cov = cov + noise_cov
    return MomentGaussian(mean, cov)


def affine_backward(
    msg_y: CanonicalGaussian,
    A: np.ndarray,
    b: np.ndarray | None = None,
    noise_cov: np.ndarray | None = None,
) -> CanonicalGaussian:
    """Backward message to ``x``: ``int N(y; A x + b, S) msg_y(y) dy`` as a function of x.

    With ``L = prec_y``, ``W = (I + L S)^{-1} L`` and ``eta_z = (I + L S)^{-1} eta_y``:
    ``prec_x = A^T W A``, ``eta_x = A^T (eta_z - W b)``. ``I + L S`` has eigenvalues >= 1, so
    this is exact for zero-precision directions of ``msg_y`` and for a zero or singular
    ``S`` (the backward recursion of sec. ``subsubsec:backwd_msg``, ``A^T S_tau^{-1} A``).
    """
    A = np.asarray(A, np.float64)
    if A.ndim < 2 or A.shape[-2] != msg_y.dim:
        raise ValueError(f"affine_backward: A has shape {A.shape}, expected (..., {msg_y.dim}, d)")
    L, eta = msg_y.prec, msg_y.eta
    if noise_cov is None:
        W, eta_z = L, eta
    else:
        noise_cov = np.asarray(noise_cov, np.float64)
        gain = whitened_gain(L, eta, noise_cov) if noise_cov.ndim == 2 and use_soa(L) else None
        if gain is not None:  # large batch, one PD noise: symmetric SoA system
            W, eta_z = gain
        else:
            M = matmul(L, noise_cov)
            M += np.eye(msg_y.dim)
            W, eta_z = solve_augmented(solve, M, L, eta)
    At = A.swapaxes(-1, -2)
    if b is not None:
        eta_z = eta_z - matvec(W, np.asarray(b, np.float64))
    return CanonicalGaussian(matvec(At, eta_z), sandwich(At, W))


def condition(
    g: MomentGaussian, observed_dims: Sequence[int], value: np.ndarray, *, name: str = "message"
) -> MomentGaussian:
    """Condition on ``x[observed_dims] = value``; returns the Gaussian over the other dims
    (in increasing order): ``m_a + P_ab P_bb^{-1} (v - m_b)``, ``P_aa - P_ab P_bb^{-1} P_ba``.

    Raises ``ValueError`` naming the message if the observed block is singular.
    """
    obs, keep = _split_dims(observed_dims, g.dim, f"condition of {name}")
    value = np.asarray(value, np.float64)
    if value.ndim == 0 or value.shape[-1] != obs.size:
        raise ValueError(
            f"condition of {name}: value has shape {value.shape}, expected (..., {obs.size})"
        )
    P_ab = _block(g.cov, keep, obs)
    resid = value - g.mean[..., obs]
    X_ba, x = solve_augmented(
        lambda M, B: spd_solve(M, B, f"condition of {name}", "covariance of the observed dims"),
        _block(g.cov, obs, obs), np.swapaxes(P_ab, -1, -2), resid,
    )
    mean = g.mean[..., keep] + matvec(P_ab, x)
    return MomentGaussian(mean, symmetrize(_block(g.cov, keep, keep) - P_ab @ X_ba))


# --------------------------------------------------------------------------- normalisers


def log_normalizer(c: CanonicalGaussian, *, name: str = "message") -> np.ndarray:
    """``log int exp(-1/2 x^T L x + eta^T x) dx
    = 1/2 eta^T L^{-1} eta + d/2 log(2 pi) - 1/2 log det L`` -> (...).

    Raises ``ValueError`` naming the message if it is improper (the integral diverges).
    """
    m, logdet = spd_solve(
        c.prec, c.eta[..., None], name, "precision",
        hint="; an improper message has no normaliser", logdet=True,
    )
    return 0.5 * (np.sum(c.eta * m[..., 0], axis=-1) + c.dim * _LOG_2PI - logdet)


def logpdf(g: MomentGaussian, x: np.ndarray, *, name: str = "message") -> np.ndarray:
    """``log N(x; mean, cov)`` for ``x`` (..., d) broadcasting against the batch -> (...)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 0 or x.shape[-1] != g.dim:
        raise ValueError(f"logpdf of {name}: x has shape {x.shape}, expected (..., {g.dim})")
    r = x - g.mean
    z, logdet = spd_solve(g.cov, r[..., None], name, "covariance", logdet=True)
    return -0.5 * (np.sum(r * z[..., 0], axis=-1) + logdet + g.dim * _LOG_2PI)


def log_evidence(a: MomentGaussian, b: MomentGaussian, *, name: str = "messages") -> np.ndarray:
    """``log int N(x; m_a, P_a) N(x; m_b, P_b) dx = log N(m_a; m_b, P_a + P_b)`` -> (...).

    The evidence carried by the product of two normalised messages (e.g. the per-k
    evidence of eq. ``obs_msg_sum``, ``N(y_des; C s, Lambda_k)``).
    """
    if a.dim != b.dim:
        raise ValueError(f"log_evidence of {name}: dimensions {a.dim} and {b.dim} differ")
    return logpdf(MomentGaussian(b.mean, a.cov + b.cov), a.mean, name=name)
