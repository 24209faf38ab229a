"""FactorGraph: declaration, validation errors that name the culprit, networkx view, unroll."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import Evidence, FactorGraph, GaussianPrior, GaussianVariable, LinearGaussian


def _chain_slice(g, t, x_prev):
    x = GaussianVariable(f"x{t}", 2)
    if x_prev is None:
        g.add(GaussianPrior("prior", x, np.zeros(2), np.eye(2)))
    else:
        g.add(LinearGaussian(f"trans{t - 1}", x, [x_prev], [np.eye(2)], np.eye(2)))
    y = GaussianVariable(f"y{t}", 1)
    g.add(LinearGaussian(f"obs{t}", y, [x], [np.ones((1, 2))], np.eye(1)),
          Evidence(f"y{t}=", y, [0.0]))
    return x


def test_unroll_shares_the_state_between_slices():
    g = FactorGraph("chain")
    last = g.unroll(_chain_slice, 3)
    assert last.name == "x2"
    assert g.neighbors("x1") == ("trans0", "obs1", "trans1")
    assert g.clamped == frozenset({"y0", "y1", "y2"})
    assert g.is_tree()
    g.validate()


def test_networkx_view_is_bipartite_with_attributes():
    g = FactorGraph("chain")
    g.unroll(_chain_slice, 2)
    G = g.to_networkx()
    assert G.nodes["x0"] == {"kind": "gaussian", "bipartite": 0, "dim": 2, "clamped": False}
    assert G.nodes["y1"]["clamped"] is True
    assert G.nodes["trans0"] == {"kind": "factor", "bipartite": 1, "family": "LinearGaussian"}
    assert G.edges["trans0", "x0"]["role"] == "x1"
    assert G.number_of_edges() == sum(len(f.edges) for f in g.factors.values())


def test_unconnected_variable_is_named():
    g = FactorGraph("g")
    g.add(GaussianVariable("lonely", 3))
    g.add(GaussianPrior("p", GaussianVariable("x", 1), [0.0], [[1.0]]))
    with pytest.raises(ValueError, match=r"variable 'lonely' is connected to no factor"):
        g.validate()


def test_conflicting_declarations_are_named():
    g = FactorGraph("g")
    g.add(GaussianPrior("p", GaussianVariable("x", 1), [0.0], [[1.0]]))
    with pytest.raises(ValueError, match=r"variable 'x' is already declared"):
        g.add(GaussianPrior("q", GaussianVariable("x", 2), np.zeros(2), np.eye(2)))
    with pytest.raises(ValueError, match=r"name 'p' is already used"):
        g.add(GaussianPrior("p", GaussianVariable("z", 1), [0.0], [[1.0]]))
    with pytest.raises(ValueError, match=r"no factor 'nope'; known: 'p'"):
        g.factor("nope")
    with pytest.raises(ValueError, match=r"no variable 'nope'"):
        g.variable("nope")
    x = g.variable("x")
    g.add(Evidence("x=", x, [1.0]))
    g.add(Evidence("x==", x, [2.0]))
    with pytest.raises(ValueError, match=r"variable 'x' is clamped by several Evidence"):
        g.validate()


def test_unroll_rejects_bad_T_and_cycles_are_detected():
    g = FactorGraph("g")
    with pytest.raises(ValueError, match=r"unroll needs an int T"):
        g.unroll(_chain_slice, -1)
    a, b = GaussianVariable("a", 1), GaussianVariable("b", 1)
    g.add(LinearGaussian("f1", a, [b], [np.eye(1)], np.eye(1)),
          LinearGaussian("f2", b, [a], [np.eye(1)], np.eye(1)))
    assert not g.is_tree()
