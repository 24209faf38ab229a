"""fgraph: factor-graph message passing with closed-form Gaussian, discrete and mixture rules.

Declare a :class:`FactorGraph` of variables and factors, write (or build) a
:class:`Schedule` of message updates and decisions, and :func:`run` it, or
:func:`compile` it once and re-run it on new parameters; a :class:`FusedProgram` runs a
compiled schedule as one compiled pass over the batch.
"""

from fgraph.engine import Program, Result, compile, multiply, run
from fgraph.factors import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteTransition,
    Evidence,
    Factor,
    GaussianPrior,
    LinearGaussian,
    PulledBackMixture,
    Rule,
    SwitchingGaussianObservation,
)
from fgraph.fusion import FusedProgram, FusionError
from fgraph.graph import FactorGraph
from fgraph.schedule import (
    Decide,
    Message,
    Schedule,
    backward_schedule,
    flooding_schedule,
    forward_backward_schedule,
    forward_schedule,
    tree_schedule,
)
from fgraph.variables import DiscreteVariable, GaussianVariable

__version__ = "0.1.0"

__all__ = [
    "CategoricalPrior",
    "Decide",
    "DiscreteFactor",
    "DiscreteTransition",
    "DiscreteVariable",
    "Evidence",
    "Factor",
    "FactorGraph",
    "FusedProgram",
    "FusionError",
    "GaussianPrior",
    "GaussianVariable",
    "LinearGaussian",
    "Message",
    "Program",
    "PulledBackMixture",
    "Result",
    "Rule",
    "Schedule",
    "SwitchingGaussianObservation",
    "__version__",
    "backward_schedule",
    "compile",
    "flooding_schedule",
    "forward_backward_schedule",
    "forward_schedule",
    "multiply",
    "run",
    "tree_schedule",
]
