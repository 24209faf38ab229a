"""The rule table: one small pure function per (factor family, edge, incoming message forms).

A rule is registered with :func:`rule` and looked up by :func:`lookup` on the *types* of the
incoming messages (the ReactiveMP habit)::

    @rule("LinearGaussian", "y", Gaussian)
    def to_output(p, x): ...

``p`` is the factor's parameters as arrays in the compiled layout (static dimensions first,
batch last, see :mod:`fgraph.core.linalg`); the positional messages are the incoming
messages on the edges the factor declares for that rule, in order. A registered type matches
its subclasses; among several matching signatures the most specific one wins (the smallest
total distance in the classes' method resolution orders). A rule may take keyword arguments
that the family's adapter fixes at compile time (``static``, e.g. which input of a
linear-Gaussian factor the message goes to). Rules hold no state: anything worth
memoising is shared by the compiler (a product that several rules read is formed once) and
by XLA (common subexpressions of one compiled program).

Importing this package registers the rules of every built-in family.
"""

from fgraph.core.rules import (  # noqa: F401  (importing them registers their rules)
    discrete,
    discrete_factor,
    gaussian,
    learned,
    nonlinear,
    switching,
    vmp,
)
from fgraph.core.rules.table import RULES, lookup, rule

__all__ = ["RULES", "lookup", "rule"]
