"""The factor families of fgraph, one module each: edges, parameters (validated), density, and
which messages each rule reads; the rules themselves are in :mod:`fgraph.core.rules`."""

from fgraph.factors.base import Factor, Rule
from fgraph.factors.categorical_prior import CategoricalPrior
from fgraph.factors.discrete_factor import DiscreteFactor
from fgraph.factors.discrete_transition import DiscreteTransition
from fgraph.factors.evidence import Evidence
from fgraph.factors.gaussian_prior import GaussianPrior
from fgraph.factors.linear_gaussian import LinearGaussian
from fgraph.factors.switching_observation import SwitchingGaussianObservation

__all__ = [
    "CategoricalPrior",
    "DiscreteFactor",
    "DiscreteTransition",
    "Evidence",
    "Factor",
    "GaussianPrior",
    "LinearGaussian",
    "Rule",
    "SwitchingGaussianObservation",
]
