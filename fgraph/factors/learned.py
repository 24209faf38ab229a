"""Learned Gaussian observation ``p(y | x₁..xₙ) = N(y; μ(x̂), Σ(x̂))`` (runs on fgraph.core).

``callback(x1, …, xn) -> (mean (B, dy), cov (B, dy, dy))`` is *batched*: it takes one array
``(B, dᵢ)`` per input (batch-first) and answers for the whole batch at once. It is evaluated
at the means ``x̂`` of the incoming messages (a learned model's point prediction: the ISAC
agent's localisation network and channel-knowledge map are of this kind). ``kind`` says what
the callback is:

- ``"jax"``: traced into the compiled program; the mean's Jacobian comes from JAX autodiff;
- ``"numpy"``: any Python function of numpy arrays, run through ``jax.pure_callback``;
- ``"torch"``: a function of torch tensors (CPU), run through ``jax.pure_callback``; no
  autodiff passes through it.

Toward y the message is ``N(μ(x̂) + Σᵢ Jᵢ (mᵢ − x̂ᵢ), Σ(x̂) + Σᵢ Jᵢ Pᵢ Jᵢᵀ)`` with ``Jᵢ`` the mean's
Jacobian (zero when none is known: then ``N(μ(x̂), Σ(x̂))``). Toward an input the message is
the linear-Gaussian pull-back through ``y ≈ μ(x̂) + Σᵢ Jᵢ (xᵢ − x̂ᵢ)`` with noise ``Σ(x̂)``; a
numpy or torch callback needs ``jacobian`` (fixed matrices, one per input, e.g. the
selection of the position from a state) for those messages, otherwise the factor has no
rule toward its inputs. A callback answer with a NaN or a covariance that is not positive
definite makes the message non-finite, reported as :class:`fgraph.core.NonFiniteMessage`
naming this factor, the edge and the batch element.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.factors.base import Factor, Rule
from fgraph.validation import check_finite, check_shape
from fgraph.variables import GaussianVariable

__all__ = ["KINDS", "LearnedGaussianObservation"]

KINDS = ("jax", "numpy", "torch")


class LearnedGaussianObservation(Factor):
    """``y ~ N(μ(x̂), Σ(x̂))`` from a batched callback (see the module docstring)."""

    family = "LearnedGaussianObservation"

    def __init__(
        self,
        name: str,
        out: GaussianVariable,
        inputs: Sequence[GaussianVariable] | GaussianVariable,
        callback: Callable[..., tuple[Any, Any]],
        kind: str = "numpy",
        jacobian: Sequence[Any] | None = None,
        *,
        check: bool = True,
    ) -> None:
        if isinstance(inputs, GaussianVariable):
            inputs = (inputs,)
        inputs = tuple(inputs)
        where = f"factor '{name}'"
        for v in (out, *inputs):
            if not isinstance(v, GaussianVariable):
                raise ValueError(f"{where}: every edge must be a GaussianVariable, got {v!r}")
        if kind not in KINDS:
            raise ValueError(f"{where}: kind must be one of {KINDS}, got {kind!r}")
        if not callable(callback):
            raise ValueError(f"{where}: callback must be callable, got {callback!r}")
        self.callback, self.kind = callback, kind
        roles = {"y": out, **{f"x{i + 1}": v for i, v in enumerate(inputs)}}
        super().__init__(name, roles, check=check,
                         jacobian=None if jacobian is None else tuple(jacobian))

    @property
    def has_jacobian(self) -> bool:
        return self.kind == "jax" or self.params["jacobian"] is not None

    def rules(self) -> dict[str, Rule]:
        roles = list(self.roles)
        targets = roles if self.has_jacobian else ["y"]
        return {r: Rule(tuple(o for o in roles if o != r)) for r in targets}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        jac = params["jacobian"]
        if jac is None:
            return SimpleNamespace(jacobian=None)
        xs = [v for r, v in self.roles.items() if r != "y"]
        if len(jac) != len(xs):
            raise ValueError(f"factor '{self.name}': jacobian needs {len(xs)} matrices (one per "
                             f"input), got {len(jac)}")
        out = []
        for J, v in zip(jac, xs):
            J = check_finite(J, f"factor '{self.name}': jacobian for '{v.name}'") if check \
                else np.asarray(J, np.float64)
            if check:
                check_shape(J, (..., self.roles["y"].dim, v.dim),
                            f"factor '{self.name}': jacobian for '{v.name}'")
            out.append(J)
        return SimpleNamespace(jacobian=tuple(out))
