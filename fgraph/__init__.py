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
from fgraph.render import repr_svg
from fgraph.schedule import (
    Decide,
    Message,
    Schedule,
    backward_schedule,
    flooding_schedule,
    forward_backward_schedule,
    forward_schedule,
    residual_schedule,
    tree_schedule,
)
from fgraph.variables import DiscreteVariable, GaussianVariable

# Jupyter's rich display of a graph (needs Graphviz's dot). Attached here, where the package is
# put together, because the drawing code depends on the graph, not the other way round.
FactorGraph._repr_svg_ = repr_svg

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
    "residual_schedule",
    "run",
    "tree_schedule",
]
