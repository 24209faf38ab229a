"""Evidence: clamp a variable to an observed value, δ(x − value).

For a Gaussian variable the message is a point mass (a moment Gaussian with zero covariance);
for a discrete variable it is a one-hot categorical (log 0 = −inf off the observed label).
A variable with an Evidence factor is *clamped*: a compiled program sends this message out of
it on every other edge, whatever else arrives (see :mod:`fgraph.core.program`).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from fgraph.categorical import Categorical
from fgraph.factors.base import Factor, Rule
from fgraph.gaussian import MomentGaussian
from fgraph.validation import check_finite, check_shape
from fgraph.variables import DiscreteVariable, Variable

__all__ = ["Evidence", "OneHot", "PointMass", "one_hot", "point_mass_of"]


@dataclass(frozen=True, eq=False, slots=True)
class PointMass(MomentGaussian):
    """A Gaussian point mass: a :class:`~fgraph.gaussian.MomentGaussian` whose covariance is
    exactly zero. Rules may use the type to skip work (e.g. a cached pull-back kernel)."""


_ZEROS: dict[int, np.ndarray] = {}


def point_mass_of(value: np.ndarray) -> PointMass:
    """Point mass at ``value`` (..., d); its zero covariance (d, d) has no batch dimensions,
    so a batch of observed values keeps the covariance recursions downstream shared."""
    d = value.shape[-1]
    zeros = _ZEROS.get(d)
    if zeros is None:
        zeros = np.zeros((d, d))
        zeros.flags.writeable = False
        _ZEROS[d] = zeros
    return PointMass(value, zeros)


@dataclass(frozen=True, eq=False, slots=True)
class OneHot(Categorical):
    """A categorical point mass: log weight 0 at support index ``index`` (int array (...)),
    −inf elsewhere. Rules may use ``index`` to pick a component instead of weighting all
    (the switching observation under a decided k*)."""

    index: np.ndarray = None  # type: ignore[assignment]


_ONE_HOT_ROWS: dict[int, np.ndarray] = {}


def one_hot(variable: DiscreteVariable, index: Any) -> OneHot:
    """A point mass on support index ``index`` (int array (...)) as a categorical."""
    index = np.asarray(index, dtype=np.intp)
    S = len(variable.support)
    rows = _ONE_HOT_ROWS.get(S)
    if rows is None:  # row i is log δ_i; indexing it by ``index`` builds every batch element
        rows = _ONE_HOT_ROWS[S] = np.where(np.eye(S, dtype=bool), 0.0, -np.inf)
        rows.flags.writeable = False
    return OneHot(variable.support, rows[index], index)


class Evidence(Factor):
    """Clamp ``x`` to ``value``: a vector (..., d) for a Gaussian variable, a label (or an
    array of labels, one per batch element) for a discrete one."""

    family = "Evidence"

    def __init__(self, name: str, x: Variable, value: Any, *, check: bool = True,
                 missing: str = "refuse") -> None:
        if missing not in ("refuse", "skip"):
            raise ValueError(f"factor '{name}': missing must be 'refuse' or 'skip', got "
                             f"{missing!r}")
        if missing == "skip" and isinstance(x, DiscreteVariable):
            raise ValueError(f"factor '{name}': missing='skip' applies to Gaussian variables")
        #: "skip": NaN entries of the value are missing (fgraph.core.missing)
        self.missing = missing
        super().__init__(name, {"x": x}, check=check, value=value)

    def rules(self) -> dict[str, Rule]:
        return {"x": Rule()}

    def prepare(self, params: dict[str, Any], check: bool = True) -> SimpleNamespace:
        x = self.roles["x"]
        where = f"factor '{self.name}'"
        if isinstance(x, DiscreteVariable):
            index = x.support.index_of(params["value"], f"{where}: value of '{x.name}'")
            return SimpleNamespace(message=one_hot(x, index))
        if not check:
            value = np.asarray(params["value"], dtype=np.float64)
        elif self.missing == "skip":  # NaN marks a missing entry; ±inf is still refused
            value = np.asarray(params["value"], dtype=np.float64)
            if np.isinf(value).any():
                raise ValueError(f"{where}: value of '{x.name}' contains inf")
            check_shape(value, (..., x.dim), f"{where}: value of '{x.name}'")
        else:
            value = check_finite(params["value"], f"{where}: value of '{x.name}'")
            check_shape(value, (..., x.dim), f"{where}: value of '{x.name}'")
        return SimpleNamespace(message=point_mass_of(value))
