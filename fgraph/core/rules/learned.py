"""Rules of the learned Gaussian observation (:mod:`fgraph.factors.learned`): the callback
evaluated at the incoming messages' means, then the linear-Gaussian rules of
:mod:`fgraph.core.rules.gaussian` on ``y ≈ μ(x̂) + Σᵢ Jᵢ (xᵢ − x̂ᵢ)`` with noise ``Σ(x̂)``.

A numpy or torch callback runs on the host through ``jax.pure_callback`` (batch-first arrays
in, batch-first arrays out, one call per rule evaluation for the whole batch). Where the
answer holds a NaN or its covariance is not positive definite (its Cholesky factor is not
finite) the outgoing message is set to NaN for that batch element, which the backend
reports by factor, edge and batch element.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core import linalg as la
from fgraph.core.families import Adapter, register
from fgraph.core.messages import Canonical, Gaussian, Moment, PointMass, as_moment
from fgraph.core.rules import gaussian
from fgraph.core.rules.table import rule

__all__ = ["evaluate", "to_input", "to_output"]


def _host(callback: Any, kind: str, dy: int, B: int) -> Any:
    shapes = (jax.ShapeDtypeStruct((B, dy), jnp.float64),
              jax.ShapeDtypeStruct((B, dy, dy), jnp.float64))

    def numpy_fn(*xs: Any) -> tuple[np.ndarray, np.ndarray]:
        if kind == "torch":
            import torch

            with torch.no_grad():
                m, c = callback(*(torch.from_numpy(np.array(x)) for x in xs))
            m, c = m.detach().cpu().numpy(), c.detach().cpu().numpy()
        else:
            m, c = callback(*(np.asarray(x) for x in xs))
        return (np.asarray(m, np.float64).reshape(B, dy),
                np.asarray(c, np.float64).reshape(B, dy, dy))

    return lambda *xs: jax.pure_callback(numpy_fn, shapes, *xs, vmap_method="sequential")


def evaluate(means: list[Any], callback: Any, kind: str, dy: int) -> tuple[Any, Any, Any]:
    """``(μ (dy, B), Σ (dy, dy, B), Jacobians or None)`` at the inputs' means ``(dᵢ, B)``."""
    B = max(m.shape[-1] for m in means)
    xs = [jnp.broadcast_to(m, (m.shape[0], B)).T for m in means]  # batch-first
    if kind == "jax":
        mean, cov = callback(*xs)

        def one(*x: Any) -> Any:
            return callback(*(v[None] for v in x))[0][0]

        jac = jax.vmap(jax.jacfwd(one, argnums=tuple(range(len(xs)))))(*xs)
        jac = [jnp.moveaxis(J, 0, -1) for J in jac]
    else:
        mean, cov = _host(callback, kind, dy, B)(*xs)
        jac = None
    mean = jnp.asarray(mean).reshape(B, dy).T
    cov = jnp.moveaxis(jnp.asarray(cov).reshape(B, dy, dy), 0, -1)
    return mean, cov, jac


def _guard(msg: Any, mean: Any, cov: Any) -> Any:
    """``msg`` with NaN where the callback's answer is not finite or Σ is not positive
    definite."""
    L = la.cholesky(la.sym(cov))
    bad = jnp.any(~jnp.isfinite(mean), axis=0) | jnp.any(~jnp.isfinite(L), axis=(0, 1)) | \
        jnp.any(jnp.abs(cov - la.transpose(cov)) > 1e-9 * (1 + jnp.abs(cov)), axis=(0, 1))
    return jax.tree_util.tree_map(lambda a: jnp.where(bad, jnp.nan, a), msg)


def _linear(p: dict[str, Any], xs: list[Gaussian], callback: Any, kind: str, dy: int
            ) -> tuple[dict[str, Any], Any, Any]:
    means = [m.value if isinstance(m, PointMass) else as_moment(m).mean for m in xs]
    mean, cov, jac = evaluate(means, callback, kind, dy)
    if jac is None:
        jac = p.get("jacobian")
    if jac is None:
        mats = tuple(jnp.zeros((dy, m.shape[0], 1)) for m in means)
    else:
        mats = tuple(jac)
    offset = mean - sum(la.matvec(J, m) for J, m in zip(mats, means))
    return {"matrices": mats, "offset": offset, "noise_cov": la.sym(cov)}, mean, cov


def _incoming(msgs: tuple[Any, ...]) -> tuple[Any, ...]:
    """The incoming messages on (y, x₁..xₙ), from the marginal inputs (after the messages on
    the rule's other edges)."""
    k = (len(msgs) + 1) // 3
    return msgs[k - 1:2 * k - 1]


def to_output(p: dict[str, Any], *msgs: Gaussian, callback: Any, kind: str, dy: int,
              target: int) -> Moment:
    """The message to y."""
    xs = list(_incoming(msgs)[1:])
    lin, mean, cov = _linear(p, xs, callback, kind, dy)
    return _guard(gaussian.to_output(lin, *xs), mean, cov)


def to_input(p: dict[str, Any], *msgs: Gaussian, callback: Any, kind: str, dy: int,
             target: int) -> Canonical:
    """The message to input ``target`` (1-based), the callback at the incoming means."""
    y, *xs = _incoming(msgs)
    i = target - 1
    lin, mean, cov = _linear(p, xs, callback, kind, dy)
    return _guard(gaussian.to_input(lin, y, *(x for j, x in enumerate(xs) if j != i), i=i),
                  mean, cov)


def _arrays(f: Any, p: dict[str, Any]) -> dict[str, Any]:
    jac = p.get("jacobian")
    return {} if jac is None else {"jacobian": tuple(np.asarray(J, np.float64) for J in jac)}


def _static(f: Any, role: str) -> dict[str, Any]:
    return {"callback": f.callback, "kind": f.kind, "dy": f.roles["y"].dim,
            "target": 0 if role == "y" else int(role[1:])}


for _n in range(1, 5):
    rule("LearnedGaussianObservation", "y", *(object,) * (3 * _n + 2))(to_output)
    rule("LearnedGaussianObservation", "x", *(object,) * (3 * _n + 2))(to_input)

register("LearnedGaussianObservation", Adapter(
    _arrays, {"jacobian": 2}, role=lambda f, r: "y" if r == "y" else "x", static=_static,
    marginals=True))
