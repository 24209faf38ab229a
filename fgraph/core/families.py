"""How the compiler reads a declared factor: its rule's table key, fixed keyword arguments,
and its parameters as named arrays with the rank of their own (non-batch) axes.

The factor classes of :mod:`fgraph.factors` keep declaring and validating parameters
(named errors, before anything runs); this module maps each family onto the rule table of
:mod:`fgraph.core.rules`. A new family registers an :class:`Adapter` with :func:`register`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fgraph.factors.base import Factor
from fgraph.variables import DiscreteVariable

__all__ = ["Adapter", "adapter", "register"]


@dataclass(frozen=True)
class Adapter:
    """``arrays(factor, params) -> {name: array or tuple of arrays}`` (batch-first, each
    with ``cores[name]`` axes of its own); ``role(factor, role)`` the rule table's edge key;
    ``static(factor, role)`` keyword arguments fixed at compile time. ``marginals``: after
    the incoming messages its rule reads, a rule also receives the incoming messages on
    *every* edge (the target's too) and then the factor's own latest messages on every edge,
    both in role order (uniform before the first), so that it can form its neighbours'
    marginals q(u) = incoming(u) · own(u) (variational rules, re-linearisation)."""

    arrays: Callable[[Factor, Mapping[str, Any]], dict[str, Any]]
    cores: dict[str, int]
    role: Callable[[Factor, str], str] = field(default=lambda f, r: r)
    static: Callable[[Factor, str], dict[str, Any]] = field(default=lambda f, r: {})
    marginals: bool = False


ADAPTERS: dict[str, Adapter] = {}


def register(family: str, adapter: Adapter) -> None:
    """Make factors of ``family`` compilable."""
    ADAPTERS[family] = adapter


def adapter(factor: Factor) -> Adapter:
    """The adapter of ``factor``'s family; ``ValueError`` naming the factor otherwise."""
    try:
        return ADAPTERS[factor.family]
    except KeyError:
        raise ValueError(
            f"factor '{factor.name}' ({factor.family}): the fgraph.core compiler has no rules "
            f"for this family; known families: {sorted(ADAPTERS)}"
        ) from None


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _prior_arrays(f: Factor, p: Mapping[str, Any]) -> dict[str, Any]:
    if p.get("cov") is not None:
        return {"mean": _f64(p["mean"]), "cov": _f64(p["cov"])}
    return {"mean": _f64(p["mean"]), "precision": _f64(p["precision"])}


def _evidence_arrays(f: Factor, p: Mapping[str, Any]) -> dict[str, Any]:
    x = f.roles["x"]
    if isinstance(x, DiscreteVariable):
        return {"index": x.support.index_of(p["value"], f"factor '{f.name}': value of "
                                            f"'{x.name}'").astype(np.int32)}
    return {"value": _f64(p["value"])}


def _linear_arrays(f: Factor, p: Mapping[str, Any]) -> dict[str, Any]:
    out = {"matrices": tuple(_f64(A) for A in p["matrices"]), "noise_cov": _f64(p["noise_cov"])}
    if p.get("offset") is not None:
        out["offset"] = _f64(p["offset"])
    return out


def _evidence_role(f: Factor, role: str) -> str:
    return "x#discrete" if isinstance(f.roles["x"], DiscreteVariable) else "x"


def _evidence_static(f: Factor, role: str) -> dict[str, Any]:
    x = f.roles["x"]
    return {"size": len(x.support)} if isinstance(x, DiscreteVariable) else {}


def _switching_arrays(f: Factor, p: Mapping[str, Any]) -> dict[str, Any]:
    k = f.roles["k"]
    cov = p["covariance"]
    table = _f64(cov(np.asarray(k.support.labels)) if callable(cov) else cov)
    if p.get("diagonal"):
        dense = np.zeros((*table.shape, table.shape[-1]))
        idx = np.arange(table.shape[-1])
        dense[..., idx, idx] = table
        table = dense
    C = _f64(p["C"])
    out = {"C": C, "table": table}
    s2 = p.get("nullspace_variance")
    if s2 is not None:
        null = (np.eye(C.shape[-1]) - np.linalg.pinv(C) @ C) / float(s2)
        out["null_prec"] = 0.5 * (null + null.T)
    return out


register("SwitchingGaussianObservation", Adapter(
    _switching_arrays, {"C": 2, "table": 3, "null_prec": 2}))
register("GaussianPrior", Adapter(_prior_arrays, {"mean": 1, "cov": 2, "precision": 2}))
register("Evidence", Adapter(_evidence_arrays, {"value": 1, "index": 0}, _evidence_role,
                             _evidence_static))
register("LinearGaussian", Adapter(
    _linear_arrays, {"matrices": 2, "noise_cov": 2, "offset": 1},
    role=lambda f, r: "y" if r == "y" else "x",
    static=lambda f, r: {} if r == "y" else {"i": int(r[1:]) - 1}))
register("CategoricalPrior", Adapter(lambda f, p: {"log_p": _f64(p["log_p"])}, {"log_p": 1}))
register("DiscreteTransition", Adapter(lambda f, p: {"log_table": _f64(p["log_table"])},
                                       {"log_table": 2}))
