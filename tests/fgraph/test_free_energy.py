"""Result.free_energy(): −log Z against enumeration (discrete trees) and the closed-form
Gaussian evidence; the Bethe approximation on a loop; named errors where undefined."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from fgraph import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteTransition,
    DiscreteVariable,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    flooding_schedule,
    tree_schedule,
)
from fgraph.core import compile
from fgraph.core.free_energy import FreeEnergyUndefined


def log_z(g: FactorGraph) -> float:
    names = list(g.variables)
    sizes = [len(g.variables[v].support) for v in names]
    terms = []
    for x in itertools.product(*(range(s) for s in sizes)):
        vals = dict(zip(names, x))
        terms.append(sum(float(f.log_density({v: vals[v] for v in f.edges}))
                         for f in g.factors.values()))
    return float(logsumexp(terms))


def test_discrete_tree_free_energy_is_minus_log_z():
    rng = np.random.default_rng(2)
    a, b, c = (DiscreteVariable(n, range(s)) for n, s in (("a", 2), ("b", 3), ("c", 2)))
    g = FactorGraph("tree")
    g.add(CategoricalPrior("pa", a, rng.normal(size=2)))  # unnormalised on purpose
    T = rng.random((2, 3)) + 0.1
    g.add(DiscreteTransition("ab", b, a, np.log(T / T.sum(1, keepdims=True))))
    g.add(DiscreteFactor("bc", [b, c], rng.normal(size=(3, 2))))
    g.add(CategoricalPrior("lc", c, rng.normal(size=2)))
    res = compile(g, tree_schedule(g)).run_eager()
    np.testing.assert_allclose(res.free_energy(), -log_z(g), rtol=0, atol=1e-10)


def test_loop_gives_the_bethe_approximation():
    rng = np.random.default_rng(4)
    xs = [DiscreteVariable(f"x{i}", range(2)) for i in range(3)]
    g = FactorGraph("loop")
    for i, x in enumerate(xs):
        g.add(CategoricalPrior(f"h{i}", x, rng.normal(size=2)))
    for i in range(3):
        g.add(DiscreteFactor(f"J{i}", [xs[i], xs[(i + 1) % 3]], 0.3 * rng.normal(size=(2, 2))))
    res = compile(g, flooding_schedule(g, max_iter=500, tol=1e-13)).run_eager()
    assert res.converged
    # Bethe approximation: close to, not equal to, −log Z on a weakly coupled loop
    assert 1e-6 < abs(float(res.free_energy()) + log_z(g)) < 0.05


def test_gaussian_free_energy_is_minus_log_evidence():
    rng = np.random.default_rng(6)
    x0, x1 = GaussianVariable("x0", 2), GaussianVariable("x1", 2)
    y0, y1 = GaussianVariable("y0", 1), GaussianVariable("y1", 1)
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    C = np.array([[1.0, 0.5]])
    Q, R, P0 = 0.2 * np.eye(2), np.array([[0.3]]), np.eye(2)
    m0 = np.array([0.5, -0.2])
    obs = rng.normal(size=(2, 1))
    g = FactorGraph("lgssm2")
    g.add(GaussianPrior("p0", x0, m0, P0))
    g.add(LinearGaussian("a", x1, [x0], [A], Q))
    g.add(LinearGaussian("c0", y0, [x0], [C], R))
    g.add(LinearGaussian("c1", y1, [x1], [C], R))
    g.add(Evidence("y0=", y0, obs[0]))
    g.add(Evidence("y1=", y1, obs[1]))
    res = compile(g, tree_schedule(g)).run_eager()
    # closed form: (y0, y1) jointly Gaussian
    H = np.vstack([C, C @ A])
    S = H @ P0 @ H.T + np.block([[R, np.zeros((1, 1))], [np.zeros((1, 1)), C @ Q @ C.T + R]])
    expected = -multivariate_normal(H @ m0, S).logpdf(obs.ravel())
    np.testing.assert_allclose(res.free_energy(), expected, rtol=0, atol=1e-9)


def test_improper_prior_is_undefined():
    x, y = GaussianVariable("x", 1), GaussianVariable("y", 1)
    g = FactorGraph("improper")
    g.add(GaussianPrior("flat", x, np.zeros(1), precision=np.zeros((1, 1))))
    g.add(LinearGaussian("lg", y, [x], [np.eye(1)], np.eye(1)))
    g.add(Evidence("y=", y, np.ones(1)))
    res = compile(g, tree_schedule(g)).run_eager()
    with pytest.raises(FreeEnergyUndefined, match=r"factor 'flat' \(GaussianPrior\).*improper"):
        res.free_energy()
