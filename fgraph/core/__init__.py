"""fgraph.core: every message rule written once, compiled by JAX for any declared model.

``compile(graph, schedule)`` turns a :class:`fgraph.FactorGraph` and a
:class:`fgraph.Schedule` into a :class:`Program` (typed steps: message, product, decide,
free, loop over tied slices, iterate); ``program.run(updates)`` runs it under ``jax.jit``
(``run_eager`` without), returning a :class:`Result`; ``program.function(params)`` is the
same program as a pure JAX function of chosen parameters (:class:`PureProgram`, composable
with ``jax.jit`` / ``jax.vmap`` and the caller's own code). Rules live in
:mod:`fgraph.core.rules`, dispatched by the types of the incoming messages; messages are
the pytrees of :mod:`fgraph.core.messages`; small-matrix algebra is :mod:`fgraph.core.linalg`.

Importing this package enables JAX's 64-bit mode for the whole process (see
:mod:`fgraph.core.backend`); :func:`enable_persistent_cache` keeps compiled programs on disk
(:mod:`fgraph.core.cache`); :func:`jit` is ``jax.jit`` with the XLA options fgraph's
programs are compiled with (:mod:`fgraph.core.xla`).
"""

from collections.abc import Mapping
from typing import Any

from fgraph.core.backend import NonFiniteMessage
from fgraph.core.cache import enable_persistent_cache
from fgraph.core.function import Outputs, PureProgram
from fgraph.core.program import Program, compile
from fgraph.core.result import Result
from fgraph.core.xla import jit
from fgraph.graph import FactorGraph
from fgraph.schedule import Schedule

__all__ = ["NonFiniteMessage", "Outputs", "Program", "PureProgram", "Result", "compile",
           "enable_persistent_cache", "jit", "run"]


def run(graph: FactorGraph, schedule: Schedule,
        updates: Mapping[str, Mapping[str, Any]] | None = None) -> Result:
    """Compile and run ``schedule`` once (jitted)."""
    return compile(graph, schedule).run(updates)
