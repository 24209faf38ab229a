"""Variables of a factor graph: Gaussian vectors, discrete labels, precisions.

A variable is a name plus what its messages live on: a ``dim``-dimensional real vector for a
:class:`GaussianVariable`, a labelled finite :class:`~fgraph.categorical.Support` for a
:class:`DiscreteVariable`. Variables are immutable values; a graph refers to them by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fgraph.categorical import Support

__all__ = ["DiscreteVariable", "GaussianVariable", "PrecisionVariable", "Variable", "check_name"]


def check_name(name: Any, what: str) -> str:
    """Return ``name`` if it is a non-empty string, else raise a ``ValueError`` naming ``what``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what}: a name must be a non-empty string, got {name!r}")
    return name


@dataclass(frozen=True)
class GaussianVariable:
    """A real vector variable of dimension ``dim``; its messages are Gaussians."""

    name: str
    dim: int
    kind = "gaussian"

    def __post_init__(self) -> None:
        check_name(self.name, "GaussianVariable")
        if isinstance(self.dim, bool) or not isinstance(self.dim, (int, np.integer)):
            raise ValueError(f"variable '{self.name}': dim must be an int, got {self.dim!r}")
        if self.dim < 1:
            raise ValueError(f"variable '{self.name}': dim must be >= 1, got {self.dim}")
        object.__setattr__(self, "dim", int(self.dim))


@dataclass(frozen=True)
class DiscreteVariable:
    """A variable over a labelled finite support; its messages are categoricals."""

    name: str
    support: Support
    kind = "discrete"

    def __post_init__(self) -> None:
        check_name(self.name, "DiscreteVariable")
        if not isinstance(self.support, Support):
            object.__setattr__(self, "support", Support(self.support))

    @property
    def dim(self) -> int:
        """The number of states |support|."""
        return len(self.support)


@dataclass(frozen=True)
class PrecisionVariable:
    """The precision of Gaussian noise, learned by variational message passing
    (:mod:`fgraph.core.rules.vmp`): a positive scalar τ (``dim=1``, Gamma messages) or a
    ``dim × dim`` positive definite matrix Λ (``dim > 1``, Wishart messages)."""

    name: str
    dim: int = 1
    kind = "precision"

    def __post_init__(self) -> None:
        check_name(self.name, "PrecisionVariable")
        if isinstance(self.dim, bool) or not isinstance(self.dim, (int, np.integer)) \
                or self.dim < 1:
            raise ValueError(f"variable '{self.name}': dim must be an int >= 1, got {self.dim!r}")
        object.__setattr__(self, "dim", int(self.dim))


Variable = GaussianVariable | DiscreteVariable | PrecisionVariable
