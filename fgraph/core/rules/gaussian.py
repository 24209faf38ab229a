"""Rules of the Gaussian families: GaussianPrior, Evidence on a Gaussian variable,
LinearGaussian ``p(y | x1..xn) = N(y; Σᵢ Aᵢ xᵢ + b, Σ)``.

LinearGaussian, toward the output y: the inputs' messages ``N(mᵢ, Pᵢ)`` pushed through the
map, ``N(Σᵢ Aᵢ mᵢ + b, Σ + Σᵢ Aᵢ Pᵢ Aᵢᵀ)`` (an improper first input: the canonical
push-forward, see :func:`to_output_improper`).

Toward input i: the other inputs are absorbed into the offset and noise,
``b' = b + Σⱼ Aⱼ mⱼ``, ``Σ' = Σ + Σⱼ Aⱼ Pⱼ Aⱼᵀ``, then the message on y is pulled back
through ``N(y; Aᵢ xᵢ + b', Σ')``:

- a moment message ``N(m_y, P_y)`` (a point mass: ``P_y = 0``): ``V = P_y + Σ'``, precision
  ``Aᵀ V⁻¹ A``, information ``Aᵀ V⁻¹ (m_y − b')``;
- a canonical message ``(η, Λ)``: with ``M = I + Λ Σ'`` (eigenvalues ≥ 1, exact for
  zero-precision directions and a singular Σ'), ``W = M⁻¹ Λ`` and ``e = M⁻¹ (η − Λ b')``:
  precision ``Aᵀ W A``, information ``Aᵀ e``.
"""

from __future__ import annotations

from typing import Any

from fgraph.core import linalg as la
from fgraph.core.messages import Canonical, Gaussian, Moment, PointMass, as_moment
from fgraph.core.rules.table import rule

__all__ = ["absorb", "evidence", "prior", "to_input", "to_output", "to_output_improper"]


@rule("GaussianPrior", "x")
def prior(p: dict[str, Any]) -> Gaussian:
    """The prior itself: ``N(mean, cov)``, or ``N(mean, precision⁻¹)`` kept canonical (exact
    for a singular precision)."""
    if "cov" in p:
        return Moment(p["mean"], p["cov"])
    prec = p["precision"]
    return Canonical(la.matvec(prec, p["mean"]), prec)


@rule("Evidence", "x")
def evidence(p: dict[str, Any]) -> PointMass:
    """The clamp: a point mass at the observed value."""
    return PointMass(p["value"])


def _absorb(p: dict[str, Any], others: dict[int, Gaussian]) -> tuple[Any, Any]:
    """``(b', Σ')``: offset and noise with the inputs in ``others`` integrated out."""
    offset = p.get("offset")
    noise = p["noise_cov"]
    for j, msg in others.items():
        A = p["matrices"][j]
        if isinstance(msg, PointMass):
            shift = la.matvec(A, msg.value)
        else:
            g = as_moment(msg)
            shift = la.matvec(A, g.mean)
            noise = noise + la.sandwich(A, g.cov)
        offset = shift if offset is None else offset + shift
    return offset, noise


#: public name of the absorption (the missing-observation rule uses it)
absorb = _absorb


@rule("LinearGaussian", "y", Gaussian)
@rule("LinearGaussian", "y", Gaussian, Gaussian)
@rule("LinearGaussian", "y", Gaussian, Gaussian, Gaussian)
def to_output(p: dict[str, Any], *inputs: Gaussian) -> Moment:
    """``N(Σᵢ Aᵢ mᵢ + b, Σ + Σᵢ Aᵢ Pᵢ Aᵢᵀ)``."""
    offset, noise = _absorb(p, dict(enumerate(inputs)))
    return Moment(offset, noise)


@rule("LinearGaussian", "y", Canonical)
def to_output_improper(p: dict[str, Any], x: Canonical) -> Canonical:
    """∫ N(y; A x + b, Σ) exp(−½ xᵀΛx + ηᵀx) dx for a canonical (possibly improper) input,
    in canonical form: with ``J = Λ + Aᵀ Σ⁻¹ A`` (positive definite), precision
    ``Σ⁻¹ − Σ⁻¹ A J⁻¹ Aᵀ Σ⁻¹`` and information ``Σ⁻¹ b + Σ⁻¹ A J⁻¹ (η − Aᵀ Σ⁻¹ b)``."""
    A = p["matrices"][0]
    S_inv = la.spd_inverse(p["noise_cov"])
    At_S = la.matmul(la.transpose(A), S_inv)
    J_inv = la.spd_inverse(x.prec + la.matmul(At_S, A))
    K = la.matmul(la.transpose(At_S), J_inv)  # Σ⁻¹ A J⁻¹
    prec = la.sym(S_inv - la.matmul(K, At_S))
    offset = p.get("offset")
    if offset is None:
        return Canonical(la.matvec(K, x.eta), prec)
    S_b = la.matvec(S_inv, offset)
    return Canonical(S_b + la.matvec(K, x.eta - la.matvec(la.transpose(A), S_b)), prec)


@rule("LinearGaussian", "x", Gaussian)
@rule("LinearGaussian", "x", Gaussian, Gaussian)
@rule("LinearGaussian", "x", Gaussian, Gaussian, Gaussian)
def to_input(p: dict[str, Any], y: Gaussian, *others: Gaussian, i: int) -> Canonical:
    """The message to input ``i`` (``others``: the other inputs' messages, in input order)."""
    rest = [j for j in range(len(p["matrices"])) if j != i]
    offset, noise = _absorb(p, dict(zip(rest, others)))
    A = p["matrices"][i]
    At = la.transpose(A)
    if isinstance(y, Canonical):
        lam = y.prec
        M = la.eye(lam.shape[0]) + la.matmul(lam, noise)
        eta = y.eta if offset is None else y.eta - la.matvec(lam, offset)
        W, e = la.solve_pair(M, lam, eta)
        return Canonical(la.matvec(At, e), la.sandwich(At, W))
    if isinstance(y, PointMass):
        V, mean = noise, y.value
    else:
        g = as_moment(y)
        V, mean = g.cov + noise, g.mean
    resid = mean if offset is None else mean - offset
    L = la.cholesky(V)
    G = la.forward_solve(L, A)  # L⁻¹ A
    w = la.forward_solve(L, resid[:, None])[:, 0]  # L⁻¹ r
    Gt = la.transpose(G)
    return Canonical(la.matvec(Gt, w), la.sym(la.matmul(Gt, G)))
