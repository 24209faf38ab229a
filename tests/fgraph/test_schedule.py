"""Schedules: chain builders, tree collection, cycles, flooding, validation."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import (
    Decide,
    DiscreteTransition,
    DiscreteVariable,
    FactorGraph,
    Message,
    Schedule,
    backward_schedule,
    flooding_schedule,
    forward_backward_schedule,
    forward_schedule,
    tree_schedule,
)
from tests.fgraph.test_graph import _chain_slice


def _chain(T=3):
    g = FactorGraph("chain")
    g.unroll(_chain_slice, T)
    return g, [f"x{t}" for t in range(T)]


def test_forward_schedule_is_the_filter_order():
    g, chain = _chain()
    assert [str(s) for s in forward_schedule(g, chain)] == [
        "prior -> x0", "obs0 -> x0", "trans0 -> x1", "obs1 -> x1", "trans1 -> x2", "obs2 -> x2",
    ]


def test_backward_and_forward_backward_schedules():
    g, chain = _chain()
    assert [str(s) for s in backward_schedule(g, chain)] == [
        "obs2 -> x2", "obs1 -> x1", "trans1 -> x1", "prior -> x0", "obs0 -> x0", "trans0 -> x0",
    ]
    fb = forward_backward_schedule(g, chain)
    assert [str(s) for s in fb.steps[6:]] == ["trans1 -> x1", "trans0 -> x0"]


def test_tree_schedule_computes_every_message_once():
    g, _ = _chain()
    sched = tree_schedule(g)
    pairs = [(s.factor, s.variable) for s in sched]
    assert len(pairs) == len(set(pairs))
    expected = {(f.name, v) for f in g.factors.values() if not f.name.endswith("=")
                for v in f.edges}
    assert set(pairs) == expected


def test_cycles_are_refused_by_tree_builders_and_flooded_instead():
    g = FactorGraph("loop")
    a, b, c = (DiscreteVariable(n, [0, 1]) for n in "abc")
    T = np.log([[0.9, 0.1], [0.2, 0.8]])
    g.add(DiscreteTransition("ab", b, a, T), DiscreteTransition("bc", c, b, T),
          DiscreteTransition("ca", a, c, T))
    with pytest.raises(ValueError, match=r"depends on itself.*flooding_schedule"):
        tree_schedule(g)
    flood = flooding_schedule(g, max_iter=20, tol=1e-9)
    assert flood.iterative and len(flood) == 6


def test_schedule_validation():
    with pytest.raises(ValueError, match=r"schedule step 1: expected Message or Decide"):
        Schedule((Message("f", "x"), "oops"))
    with pytest.raises(ValueError, match=r"max_iter must be >= 1"):
        Schedule((), max_iter=0)
    with pytest.raises(ValueError, match=r"Decide steps are not allowed in an iterated"):
        Schedule((Decide("u"),), max_iter=3)
    s = [*Schedule((Message("f", "x"),)), Decide("x")]
    assert [str(t) for t in s] == ["f -> x", "decide x"]
    g, _ = _chain()
    with pytest.raises(ValueError, match=r"chain variables 'x0' and 'x2' share no factor"):
        forward_schedule(g, ["x0", "x2"])
