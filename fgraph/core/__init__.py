"""fgraph.core: every message rule written once, compiled by JAX for any declared model.

``compile(graph, schedule)`` turns a :class:`fgraph.FactorGraph` and a
:class:`fgraph.Schedule` into a :class:`Program` (typed steps: message, product, decide,
free, loop over tied slices, iterate); ``program.run(updates)`` runs it under ``jax.jit``
(``run_eager`` without), returning a :class:`Result`. Rules live in
:mod:`fgraph.core.rules`, dispatched by the types of the incoming messages; messages are
the pytrees of :mod:`fgraph.core.messages`; small-matrix algebra is :mod:`fgraph.core.linalg`.

Importing this package enables JAX's 64-bit mode for the whole process (see
:mod:`fgraph.core.backend`).
"""

from fgraph.core.backend import NonFiniteMessage
from fgraph.core.program import Program, compile
from fgraph.core.result import Result

__all__ = ["NonFiniteMessage", "Program", "Result", "compile", "run"]


def run(graph, schedule, updates=None):
    """Compile and run ``schedule`` once (jitted)."""
    return compile(graph, schedule).run(updates)
