"""Missing observations: ``Evidence(name, x, value, missing="skip")`` on a Gaussian variable.

NaN entries of the value are missing. The clamp becomes a :class:`PartialPointMass`
(``value`` with the missing entries set to 0, ``observed`` 1/0 per entry); the
linear-Gaussian rule toward an input then conditions on the observed components only, the
observation model marginalised over the missing ones: with ``y = A x + b' + v``,
``v ~ N(0, V)`` (``V`` the noise with the other inputs absorbed) and the observed rows
``o``, the message is ``exp(−½ xᵀ A_oᵀ V_oo⁻¹ A_o x + xᵀ A_oᵀ V_oo⁻¹ (y_o − b'_o))``, computed
without selecting rows (no shape depends on the data) as ``W = D (D V D + I − D)⁻¹ D`` with
``D = diag(observed)``, which is ``V_oo⁻¹`` on the observed block and 0 elsewhere. A fully
missing value sends the uniform message (zero precision): "no message".

A variable with a partly observed value may feed only one other factor (a leaf observation,
as in a state-space model); :func:`check_missing` refuses other graphs before anything runs.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from fgraph.core import linalg as la
from fgraph.core.families import ADAPTERS, Adapter, register
from fgraph.core.messages import Canonical, Gaussian
from fgraph.core.rules.gaussian import absorb
from fgraph.core.rules.table import rule

__all__ = ["PartialPointMass", "check_missing", "evidence_skip", "pull_back_partial"]


@jax.tree_util.register_pytree_node_class
class PartialPointMass:
    """A point mass on the observed entries: ``value (d, *batch)`` (0 where missing),
    ``observed (d, *batch)`` (1.0 observed, 0.0 missing)."""

    __slots__ = ("observed", "value")

    def __init__(self, value: Any, observed: Any) -> None:
        self.value, self.observed = value, observed

    @property
    def dim(self) -> int:
        return self.value.shape[0]

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
        return (self.value, self.observed), None

    @classmethod
    def tree_unflatten(cls, aux: None, leaves: tuple[Any, ...]) -> PartialPointMass:
        return cls(*leaves)


@rule("Evidence", "x#missing")
def evidence_skip(p: dict[str, Any]) -> PartialPointMass:
    """The clamp of a value with missing entries."""
    return PartialPointMass(p["value"], p["observed"])


def pull_back_partial(p: dict[str, Any], y: PartialPointMass, *others: Gaussian,
                      i: int) -> Canonical:
    """The message to input ``i`` from the observed entries of ``y`` (module docstring)."""
    rest = [j for j in range(len(p["matrices"])) if j != i]
    offset, noise = absorb(p, dict(zip(rest, others)))
    A = p["matrices"][i]
    D = y.observed
    dy = D.shape[0]
    DVD = noise * D[:, None] * D[None, :]
    eye = la.eye(dy)
    W = la.spd_inverse(DVD + eye * (1.0 - D)[:, None]) * D[:, None] * D[None, :]
    resid = y.value if offset is None else (y.value - offset) * D
    WA = la.matmul(W, A)
    At = la.transpose(A)
    return Canonical(la.matvec(At, la.matvec(W, resid)), la.sym(la.matmul(At, WA)))


for _n in range(3):
    rule("LinearGaussian", "x", PartialPointMass, *(Gaussian,) * _n)(pull_back_partial)

_base = ADAPTERS["Evidence"]


def _arrays(f: Any, p: Any) -> dict[str, Any]:
    if getattr(f, "missing", "refuse") != "skip":
        return _base.arrays(f, p)
    v = np.asarray(p["value"], dtype=np.float64)
    seen = ~np.isnan(v)
    return {"value": np.where(seen, v, 0.0), "observed": seen.astype(np.float64)}


register("Evidence", Adapter(
    _arrays, {**_base.cores, "observed": 1},
    role=lambda f, r: "x#missing" if getattr(f, "missing", "refuse") == "skip"
    else _base.role(f, r),
    static=lambda f, r: {} if getattr(f, "missing", "refuse") == "skip" else _base.static(f, r)))


def check_missing(graph: Any) -> None:
    """Refuse a ``missing="skip"`` Evidence on a variable that feeds more than one factor."""
    for f in graph.factors.values():
        if getattr(f, "missing", "refuse") == "skip":
            v = f.edges[0]
            others = [g for g in graph.neighbors(v) if g != f.name]
            if len(others) > 1:
                raise ValueError(f"factor '{f.name}': missing='skip' needs '{v}' to feed one "
                                 f"factor (a leaf observation); it feeds {others}")
