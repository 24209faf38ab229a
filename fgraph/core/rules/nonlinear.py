"""Rules of the nonlinear Gaussian factor ``p(y | x₁..xₙ) = N(y; f(x₁, …, xₙ), R)``.

Each message is the linear-Gaussian message (:mod:`fgraph.core.rules.gaussian`) of a local
linear model ``y ≈ Σᵢ Aᵢ xᵢ + b`` with noise ``R + Ω``, formed at the inputs' *marginals*
``q(xᵢ) = (incoming message on xᵢ) · (this factor's latest message to xᵢ)`` (marginal
inputs, see :class:`fgraph.core.families.Adapter`):

- ``"linearize"``: first-order Taylor expansion at the marginals' means, ``Aᵢ = ∂f/∂xᵢ`` by
  JAX autodiff, ``b = f(x̂) − Σᵢ Aᵢ x̂ᵢ``, ``Ω = 0``. Before the factor has sent a message the
  marginal is the incoming message, so a forward pass is the extended Kalman filter; an
  iterated schedule re-linearises at the current smoothed marginals, Gauss–Newton on the MAP
  objective (the iterated extended smoother, whose fixed point is the MAP estimate).
- ``"unscented"`` / ``"cubature"``: the statistical linear regression of f on the sigma points
  of the joint marginal (:mod:`fgraph.core.sigma_points`); a forward pass is the unscented /
  cubature Kalman filter, an iterated schedule is posterior linearisation (its fixed point
  is not the MAP estimate).

Clamped inputs (point masses) enter f as constants. ``wrap`` marks angle components of y:
the observed value is replaced by its representative within π of the prediction, so the
residual lies in (−π, π].
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la
from fgraph.core.families import Adapter, register
from fgraph.core.messages import Gaussian, PointMass, as_moment
from fgraph.core.products import multiply
from fgraph.core.rules import gaussian
from fgraph.core.rules.table import rule
from fgraph.core.sigma_points import linear_regression, wrap_angle

__all__ = ["linearized", "to_input", "to_output"]

MAX_INPUTS = 4


def _marginal(incoming: Gaussian, own: Gaussian) -> Gaussian:
    if isinstance(incoming, PointMass):
        return incoming
    return as_moment(multiply([incoming, own]))


def _batched(fn: Any, n: int) -> Any:
    """``fn`` of n vectors, mapped over the last (batch) axis of each."""
    return jax.vmap(fn, in_axes=(-1,) * n, out_axes=-1)


def linearized(p: dict[str, Any], marginals: list[Gaussian], fn: Any, method: str,
               alpha: float, beta: float, kappa: float, wrap: Any) -> dict[str, Any]:
    """The linear-Gaussian parameters ``{matrices, offset, noise_cov}`` of the local model at
    the inputs' marginals."""
    n = len(marginals)
    free = [i for i, m in enumerate(marginals) if not isinstance(m, PointMass)]
    means = [m.value if isinstance(m, PointMass) else m.mean for m in marginals]
    B = max(jnp.shape(a)[-1] for a in means)
    means = [jnp.broadcast_to(a, (a.shape[0], B)) for a in means]
    dims = [a.shape[0] for a in means]
    noise = p["noise_cov"]
    if method == "linearize":
        y0 = _batched(fn, n)(*means)
        jac = _batched(jax.jacfwd(fn, argnums=tuple(range(n))), n)(*means)
        mats = [jac[i] if i in free else jnp.zeros((y0.shape[0], dims[i], 1)) for i in range(n)]
        offset = y0 - sum(la.matvec(mats[i], means[i]) for i in free)
        return {"matrices": tuple(mats), "offset": offset, "noise_cov": noise}
    # sigma points on the joint of the free inputs (block-diagonal covariance)
    fixed = {i: means[i] for i in range(n) if i not in free}
    sizes = [dims[i] for i in free]
    D = sum(sizes)
    mean = jnp.concatenate([means[i] for i in free], axis=0)
    cov = jnp.zeros((D, D, B))
    at = 0
    for i, d in zip(free, sizes):
        c = jnp.broadcast_to(marginals[i].cov, (d, d, B))
        cov = cov.at[at:at + d, at:at + d].set(c)
        at += d

    def joint(X: Any) -> Any:  # (D, K) -> (m, K); fixed inputs repeat per point
        K = X.shape[1]
        args, at = [], 0
        for i in range(n):
            if i in fixed:
                v = fixed[i]  # (d, B); the points are laid out point-major, (N·B)
                args.append(jnp.tile(v, (1, K // v.shape[1])))
            else:
                args.append(X[at:at + dims[i]])
                at += dims[i]
        return _batched(fn, n)(*args)

    A, b, omega = linear_regression(joint, mean, cov, method, alpha, beta, kappa, wrap)
    mats, at = [], 0
    for i in range(n):
        if i in fixed:
            mats.append(jnp.zeros((A.shape[0], dims[i], 1)))
        else:
            mats.append(A[:, at:at + dims[i]])
            at += dims[i]
    return {"matrices": tuple(mats), "offset": b, "noise_cov": noise + omega}


def _wrapped(y: Gaussian, lin: dict[str, Any], marginals: list[Gaussian], wrap: Any
             ) -> Gaussian:
    """The observation's representative within π of the prediction on the angle components."""
    if wrap is None or (not isinstance(y, PointMass) and not hasattr(y, "cov")):
        return y
    pred = lin["offset"] + sum(
        la.matvec(A, m.value if isinstance(m, PointMass) else m.mean)
        for A, m in zip(lin["matrices"], marginals))
    mask = jnp.asarray(wrap)[:, None]
    value = y.value if isinstance(y, PointMass) else y.mean
    new = jnp.where(mask, pred + wrap_angle(value - pred), value)
    if isinstance(y, PointMass):
        return PointMass(new)
    return type(y)(new, y.cov)


def _split(msgs: tuple[Any, ...]) -> tuple[Any, list[Any], Any, list[Any]]:
    """The marginal inputs: incoming then own messages on (y, x₁..xₙ), after the n
    incoming messages on the other edges (which they repeat)."""
    k = (len(msgs) + 1) // 3
    inc, own = msgs[k - 1:2 * k - 1], msgs[2 * k - 1:]
    return inc[0], list(inc[1:]), own[0], list(own[1:])


def to_output(p: dict[str, Any], *msgs: Gaussian, fn: Any, method: str, alpha: float,
              beta: float, kappa: float, wrap: Any, target: int) -> Gaussian:
    """The message to y: the inputs' incoming messages through the local model."""
    _, xs, _, own = _split(msgs)
    marg = [_marginal(x, o) for x, o in zip(xs, own)]
    lin = linearized(p, marg, fn, method, alpha, beta, kappa, wrap)
    return gaussian.to_output(lin, *xs)


def to_input(p: dict[str, Any], *msgs: Gaussian, fn: Any, method: str, alpha: float,
             beta: float, kappa: float, wrap: Any, target: int) -> Gaussian:
    """The message to input ``target`` (1-based): the message on y pulled back through the
    local model, the other inputs' incoming messages integrated out."""
    y, xs, _, own = _split(msgs)
    marg = [_marginal(x, o) for x, o in zip(xs, own)]
    lin = linearized(p, marg, fn, method, alpha, beta, kappa, wrap)
    y = _wrapped(y, lin, marg, wrap)
    i = target - 1
    return gaussian.to_input(lin, y, *(x for j, x in enumerate(xs) if j != i), i=i)


for _n in range(1, MAX_INPUTS + 1):
    rule("Nonlinear", "y", *(object,) * (3 * _n + 2))(to_output)
    rule("Nonlinear", "x", *(object,) * (3 * _n + 2))(to_input)


def _static(f: Any, role: str) -> dict[str, Any]:
    return {"fn": f.f, "method": f.method, "alpha": f.alpha, "beta": f.beta, "kappa": f.kappa,
            "wrap": f.wrap, "target": 0 if role == "y" else int(role[1:])}


register("Nonlinear", Adapter(
    lambda f, p: {"noise_cov": np.asarray(p["noise_cov"], np.float64)}, {"noise_cov": 2},
    role=lambda f, r: "y" if r == "y" else "x", static=_static, marginals=True))
