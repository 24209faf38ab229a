"""fgraph: factor-graph message passing: Gaussian, discrete, nonlinear and variational rules.

Declare a :class:`FactorGraph` of variables and factors, write (or build) a
:class:`Schedule` of message updates and decisions, and :func:`run` it, or :func:`compile` it
once and re-run it on new parameters. Programs are compiled by JAX (:mod:`fgraph.core`); every
rule is written once, in :mod:`fgraph.core.rules`. Importing fgraph turns on JAX's 64-bit mode
for the whole process.
"""

from fgraph.core import NonFiniteMessage, Program, Result, compile, run, single
from fgraph.factors import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteTransition,
    Evidence,
    Factor,
    GaussianPrior,
    LinearGaussian,
    Rule,
    SwitchingGaussianObservation,
)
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
# ``factor.message(to, incoming)``: the core's rule toward ``to``, run eagerly on public
# messages. Attached here for the same reason: the core's rules depend on the factors.
Factor.message = single.message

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
    "GaussianPrior",
    "GaussianVariable",
    "LinearGaussian",
    "Message",
    "NonFiniteMessage",
    "Program",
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
    "residual_schedule",
    "run",
    "tree_schedule",
]
