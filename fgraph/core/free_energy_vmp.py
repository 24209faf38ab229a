"""The variational free energy ``F = −ELBO = Σ_a E_q[−log f_a] − Σ_i H[q_i]`` of a mean-field
run (:mod:`fgraph.core.rules.vmp`), from a :class:`~fgraph.core.Result`'s beliefs.

Terms, with ``q`` the product of the variables' beliefs (clamped variables are point
masses and have no entropy):

- GaussianPrior ``N(x; m₀, P₀)``: ``½[d log 2π + log|P₀| + tr(P₀⁻¹(Σ + (μ − m₀)(μ − m₀)ᵀ))]``;
- GammaPrior: ``−[a₀ log b₀ − log Γ(a₀) + (a₀ − 1) E log τ − b₀ E τ]``;
- WishartPrior ``W(ν₀, V₀)``: ``−[(ν₀−d−1)/2 E log|Λ| − ½ tr(V₀⁻¹ E Λ) − ν₀d/2 log 2
  − ν₀/2 log|V₀| − log Γ_d(ν₀/2)]``;
- GaussianMeanPrecision: ``½[d log 2π − d log s − E log|Λ| + s tr(E Λ · E[(y−m)(y−m)ᵀ])]``;
- LinearGaussian with at most one unclamped edge (then q on it is exact mean-field):
  ``½[d log 2π + log|Σ| + tr(Σ⁻¹ E[(y − A x − b)(…)ᵀ])]``;
- Evidence: 0. Entropies: Gaussian ``½ log|2πe Σ|``, Gamma and Wishart as in
  :mod:`fgraph.core.messages_vmp`.

Factors joining two unclamped Gaussian variables make q structured (a Bethe free energy,
issue 16's part) and are refused by name, as is any other family.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import digamma, gammaln, multigammaln

from fgraph.core.messages_vmp import GammaBelief
from fgraph.variables import GaussianVariable, PrecisionVariable

__all__ = ["vmp_free_energy"]

LOG2PI = np.log(2 * np.pi)


def _gauss(result: Any, v: str) -> tuple[np.ndarray, np.ndarray]:
    b = result.belief(v)
    mean = np.asarray(b.mean)
    cov = np.broadcast_to(np.asarray(b.cov), (*mean.shape, mean.shape[-1]))
    return mean, cov


def _prec_expectations(b: Any, d: int) -> tuple[np.ndarray, np.ndarray]:
    """``(E[Λ] (..., d, d), E[log|Λ|])``."""
    if isinstance(b, GammaBelief):
        Et = b.shape / b.rate
        return Et[..., None, None] * np.eye(d), d * (digamma(b.shape) - np.log(b.rate))
    dd = b.scale.shape[-1]
    elog = sum(digamma(0.5 * (b.df - i)) for i in range(dd)) + dd * np.log(2.0) + \
        np.linalg.slogdet(b.scale)[1]
    return b.df[..., None, None] * b.scale, elog


def _entropy(b: Any) -> np.ndarray:
    if isinstance(b, GammaBelief):
        a, r = b.shape, b.rate
        return a - np.log(r) + gammaln(a) + (1 - a) * digamma(a)
    d = b.scale.shape[-1]
    nu = b.df
    ld = np.linalg.slogdet(b.scale)[1]
    psi = sum(digamma(0.5 * (nu - i)) for i in range(d))
    lg = np.vectorize(lambda x: multigammaln(x, d))(0.5 * nu)
    return 0.5 * (d + 1) * ld + 0.5 * d * (d + 1) * np.log(2.0) + lg - \
        0.5 * (nu - d - 1) * psi + 0.5 * nu * d


def _tr(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...ji->...", A, B)


def vmp_free_energy(result: Any) -> np.ndarray:
    """F of the run's beliefs (shape: the batch, or a scalar); ``ValueError`` naming a factor
    whose family has no mean-field energy here."""
    prog = result.program
    graph = prog.graph
    clamped = set(prog.clamp)
    F = 0.0
    for name, f in graph.factors.items():
        fam = f.family
        P = f.params
        if fam == "Evidence":
            continue
        if fam == "GaussianPrior":
            v = f.edges[0]
            mu, S = _gauss(result, v)
            d = mu.shape[-1]
            m0 = np.asarray(P["mean"], float)
            if P.get("cov") is not None:
                P0 = np.asarray(P["cov"], float)
                Pi = np.linalg.inv(P0)
                ld = np.linalg.slogdet(P0)[1]
            else:
                Pi = np.asarray(P["precision"], float)
                ld = -np.linalg.slogdet(Pi)[1]
            r = mu - m0
            F = F + 0.5 * (d * LOG2PI + ld + _tr(Pi, S) + np.einsum("...i,...ij,...j", r, Pi, r))
        elif fam == "GammaPrior":
            b = result.belief(f.edges[0])
            a0, b0 = float(np.asarray(P["shape"])), float(np.asarray(P["rate"]))
            Et, Elog = b.shape / b.rate, digamma(b.shape) - np.log(b.rate)
            F = F - (a0 * np.log(b0) - gammaln(a0) + (a0 - 1) * Elog - b0 * Et)
        elif fam == "WishartPrior":
            b = result.belief(f.edges[0])
            nu0, V0 = np.asarray(P["df"], float), np.asarray(P["scale"], float)
            d = V0.shape[-1]
            EL, Elog = _prec_expectations(b, d)
            F = F - (0.5 * (nu0 - d - 1) * Elog - 0.5 * _tr(np.linalg.inv(V0), EL)
                     - 0.5 * nu0 * d * np.log(2.0) - 0.5 * nu0 * np.linalg.slogdet(V0)[1]
                     - multigammaln(0.5 * float(nu0), d))
        elif fam == "GaussianMeanPrecision":
            y, m, lam = f.edges
            my, Sy = _gauss(result, y)
            mm, Sm = _gauss(result, m)
            d = my.shape[-1]
            s = np.asarray(P["scale"], float)
            EL, Elog = _prec_expectations(result.belief(lam), d)
            r = my - mm
            E = r[..., :, None] * r[..., None, :] + Sy + Sm
            F = F + 0.5 * (d * LOG2PI - d * np.log(s) - Elog + s * _tr(EL, E))
        elif fam == "LinearGaussian":
            free = [v for v in f.edges if v not in clamped]
            if len(free) > 1:
                raise ValueError(f"free energy: factor '{name}' (LinearGaussian) joins the "
                                 f"unclamped variables {free}: q is structured there (a Bethe "
                                 "free energy), not mean-field")
            y, *xs = f.edges
            my, Sy = _gauss(result, y)
            mean, cov = my.copy(), Sy.copy()
            for A, x in zip(P["matrices"], xs):
                A = np.asarray(A, float)
                mx, Sx = _gauss(result, x)
                mean = mean - np.einsum("...ij,...j->...i", A, mx)
                cov = cov + A @ Sx @ np.swapaxes(A, -1, -2)
            if P.get("offset") is not None:
                mean = mean - np.asarray(P["offset"], float)
            R = np.asarray(P["noise_cov"], float)
            Ri = np.linalg.inv(R)
            d = R.shape[-1]
            F = F + 0.5 * (d * LOG2PI + np.linalg.slogdet(R)[1] + _tr(Ri, cov)
                           + np.einsum("...i,...ij,...j", mean, Ri, mean))
        else:
            raise ValueError(f"free energy: factor '{name}' ({fam}) has no mean-field energy "
                             "term here (supported: GaussianPrior, GammaPrior, WishartPrior, "
                             "GaussianMeanPrecision, LinearGaussian with one unclamped edge, "
                             "Evidence)")
    for v, var in graph.variables.items():
        if v in clamped:
            continue
        if isinstance(var, GaussianVariable):
            _, S = _gauss(result, v)
            d = S.shape[-1]
            F = F - 0.5 * (d * (1 + LOG2PI) + np.linalg.slogdet(S)[1])
        elif isinstance(var, PrecisionVariable):
            F = F - _entropy(result.belief(v))
    return np.asarray(F)
