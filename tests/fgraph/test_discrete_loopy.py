"""Discrete inference on fgraph.core: general factors, max-product, loopy BP, schedule checks.

Oracles: brute-force enumeration, an independent normalised damped loopy BP written here
(a per-edge Python loop, not the library's vectorised sweep), pgmpy's exact inference as a
peer, and the definition of damping.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from scipy.special import logsumexp

from fgraph import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteVariable,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    flooding_schedule,
    tree_schedule,
)
from fgraph.core import compile
from fgraph.core.checks import ScheduleError
from fgraph.core.result import NotConverged

# --------------------------------------------------------------------------- helpers


def enumerate_graph(g: FactorGraph, maximum: bool = False) -> dict[str, np.ndarray]:
    """Marginals (or max-marginals) of every variable by summing (maxing) the joint over
    all configurations, from the factors' own ``log_density``."""
    names = list(g.variables)
    sizes = [len(g.variables[v].support) for v in names]
    joint = np.zeros(sizes)
    for x in itertools.product(*(range(s) for s in sizes)):
        vals = dict(zip(names, x))
        joint[x] = sum(float(f.log_density({v: vals[v] for v in f.edges}))
                       for f in g.factors.values())
    out = {}
    for i, v in enumerate(names):
        axes = tuple(j for j in range(len(names)) if j != i)
        m = joint.max(axis=axes) if maximum else logsumexp(joint, axis=axes)
        out[v] = np.exp(m - logsumexp(m))
    return out


def grid(n: int, rng: np.random.Generator, tied: bool = True) -> FactorGraph:
    """n×n binary grid; fields ``h{i}`` (series ``h``), couplings (tie ``J``)."""
    g = FactorGraph(f"grid{n}")
    xs = [DiscreteVariable(f"x{i}", (0, 1)) for i in range(n * n)]
    for i, x in enumerate(xs):
        g.add(CategoricalPrior(f"h{i}", x, np.zeros(2), check=False).in_series("h", i))
    for r in range(n):
        for c in range(n):
            i = r * n + c
            for j in ([i + 1] if c + 1 < n else []) + ([i + n] if r + 1 < n else []):
                f = DiscreteFactor(f"J{i}_{j}", [xs[i], xs[j]], np.zeros((2, 2)))
                g.add(f.tied("J") if tied else f)
    return g


def reference_bp(n: int, h: np.ndarray, J: float, damping: float, sweeps: int = 5000,
                 tol: float = 1e-13) -> tuple[np.ndarray, bool]:
    """Parallel loopy BP on the n×n Ising grid, one directed edge at a time: messages
    normalised in probabilities, damped as ``(1 − d) new + d old``; ``h (V, 2)`` log fields.
    Returns the beliefs (V, 2) and whether the largest change fell below ``tol``."""
    V = n * n
    nbrs: dict[int, list[int]] = {i: [] for i in range(V)}
    for r in range(n):
        for c in range(n):
            i = r * n + c
            for j in ([i + 1] if c + 1 < n else []) + ([i + n] if r + 1 < n else []):
                nbrs[i].append(j)
                nbrs[j].append(i)
    psi = np.exp(np.array([[J, -J], [-J, J]]))
    phi = np.exp(h)
    msg = {(i, j): np.full(2, 0.5) for i in range(V) for j in nbrs[i]}
    converged = False
    for _ in range(sweeps):
        new = {}
        for (i, j), old in msg.items():
            cav = phi[i].copy()
            for k in nbrs[i]:
                if k != j:
                    cav = cav * msg[(k, i)]
            m = psi.T @ cav
            m = m / m.sum()
            new[(i, j)] = (1 - damping) * m + damping * old
        change = max(np.abs(new[e] - msg[e]).max() for e in msg)
        msg = new
        if change < tol:
            converged = True
            break
    b = phi.copy()
    for (_, j), m in msg.items():
        b[j] = b[j] * m
    return b / b.sum(1, keepdims=True), converged


# --------------------------------------------------------------------------- general factors


def _tree_with_general_factors(rng: np.random.Generator) -> FactorGraph:
    a = DiscreteVariable("a", range(2))
    b = DiscreteVariable("b", range(3))
    c = DiscreteVariable("c", range(2))
    u = DiscreteVariable("u", ("left", "right"))
    d = DiscreteVariable("d", range(3))
    g = FactorGraph("star")
    for v in (a, b, c, u):
        g.add(CategoricalPrior(f"p_{v.name}", v, rng.normal(size=len(v.support))))
    g.add(DiscreteFactor("abc", [a, b, c], rng.normal(size=(2, 3, 2))))  # unnormalised
    cpt = rng.random((2, 2, 3)) + 0.1
    g.add(DiscreteFactor.conditional("d|a,u", d, [a, u], np.log(cpt / cpt.sum(-1, keepdims=True))))
    g.add(CategoricalPrior("lik_d", d, rng.normal(size=3)))
    return g


def test_general_factors_sum_and_max_product_match_enumeration():
    g = _tree_with_general_factors(np.random.default_rng(3))
    sched = tree_schedule(g)
    for maximum, s in ((False, sched), (True, sched.as_max_product())):
        res = compile(g, s).run_eager()
        exact = enumerate_graph(g, maximum)
        for v in g.variables:
            np.testing.assert_allclose(res.belief(v).probs(), exact[v], rtol=0, atol=1e-12)
    # MAP on a tree: the argmax of each max-marginal is the joint argmax (unique here)
    names = list(g.variables)
    best = max(itertools.product(*(range(len(g.variables[v].support)) for v in names)),
               key=lambda x: sum(float(f.log_density({v: x[names.index(v)] for v in f.edges}))
                                 for f in g.factors.values()))
    res = compile(g, sched.as_max_product()).run_eager()
    assert tuple(int(np.argmax(res.belief(v).probs())) for v in names) == best


def test_pgmpy_exact_inference_as_peer():
    pgmpy_models = pytest.importorskip("pgmpy.models")
    from pgmpy.factors.discrete import DiscreteFactor as PgFactor
    from pgmpy.inference import VariableElimination

    rng = np.random.default_rng(11)
    # a 4-cycle a-b-c-d-a: pgmpy eliminates variables on the loopy Markov network; here the
    # loop's couplings are one four-variable factor (a tree, so sum-product is exact)
    vs = {k: DiscreteVariable(k, range(2)) for k in "abcd"}
    tabs = {e: rng.normal(size=(2, 2)) for e in ("ab", "bc", "cd", "da")}
    fields = {k: rng.normal(size=2) for k in "abcd"}
    g = FactorGraph("cycle_as_tree")
    for k, v in vs.items():
        g.add(CategoricalPrior(f"h{k}", v, fields[k]))
    loop = (tabs["ab"][:, :, None, None] + tabs["bc"][None, :, :, None]
            + tabs["cd"][None, None, :, :] + tabs["da"].T[:, None, None, :])  # (a, b, c, d)
    g.add(DiscreteFactor("loop", [vs["a"], vs["b"], vs["c"], vs["d"]], loop))
    res = compile(g, tree_schedule(g)).run_eager()
    mn = pgmpy_models.DiscreteMarkovNetwork([("a", "b"), ("b", "c"), ("c", "d"), ("d", "a")])
    facs = [PgFactor([e[0], e[1]], [2, 2], np.exp(t).ravel()) for e, t in tabs.items()]
    facs += [PgFactor([k], [2], np.exp(f)) for k, f in fields.items()]
    mn.add_factors(*facs)
    ve = VariableElimination(mn)
    for k in "abcd":
        q = ve.query([k], show_progress=False)
        np.testing.assert_allclose(res.belief(k).probs(), q.values / q.values.sum(), rtol=0,
                                   atol=1e-10)


def test_bad_general_factor_input():
    a, b = DiscreteVariable("a", range(2)), DiscreteVariable("b", range(3))
    with pytest.raises(ValueError, match=r"factor 'f': log_table over \('a', 'b'\)"):
        DiscreteFactor("f", [a, b], np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"factor 'f'.*contains NaN"):
        DiscreteFactor("f", [a, b], np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match=r"each row over 'b' must sum to 1"):
        DiscreteFactor.conditional("f", b, [a], np.zeros((2, 3)))


# --------------------------------------------------------------------------- loopy grids


def test_damping_is_a_convex_combination_of_probabilities():
    import jax.numpy as jnp

    from fgraph.core.messages import Categorical
    from fgraph.core.products import damp

    p_old = np.array([0.7, 0.2, 0.1])[:, None]
    p_new = np.array([0.1, 0.3, 0.6])[:, None]
    out = damp(Categorical(jnp.log(p_old)), Categorical(jnp.log(p_new)), 0.25)
    np.testing.assert_allclose(np.exp(out.log_p), 0.75 * p_new + 0.25 * p_old, atol=1e-15)


@pytest.mark.parametrize("n", [3, 5])
def test_grid_matches_independent_loopy_bp(n):
    rng = np.random.default_rng(n)
    couplings = np.array([0.2, 0.4, 0.6])
    field = rng.normal(0.0, 0.5, (len(couplings), n * n))
    h = np.stack([-field, field], axis=-1)
    T = np.stack([[[J, -J], [-J, J]] for J in couplings])
    g = grid(n, rng)
    prog = compile(g, flooding_schedule(g, max_iter=2000, tol=1e-13, damping=0.3,
                                        parallel=True))
    res = prog.run({"h": {"log_p": h}, "J": {"log_table": T}})
    assert res.converged
    beliefs = res.stacked_beliefs([f"x{i}" for i in range(n * n)]).probs()
    for k, J in enumerate(couplings):
        ref, ok = reference_bp(n, h[k], J, damping=0.3)
        assert ok
        np.testing.assert_allclose(beliefs[k], ref, rtol=0, atol=1e-8)


def test_sequential_and_eager_sweeps_reach_the_same_fixed_point():
    rng = np.random.default_rng(5)
    n, J = 3, 0.5
    field = rng.normal(0.0, 0.5, n * n)
    h = np.stack([-field, field], axis=-1)
    g = grid(n, rng)
    upd = {"h": {"log_p": h}, "J": {"log_table": np.array([[J, -J], [-J, J]])}}
    res = compile(g, flooding_schedule(g, max_iter=500, tol=1e-13)).run_eager(upd)
    assert res.converged and res.iterations < 500
    ref, _ = reference_bp(n, h, J, damping=0.0)
    got = np.array([res.belief(f"x{i}").probs() for i in range(n * n)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)
    # loopy BP is not exact: the fixed point differs from enumeration
    exact = enumerate_graph(_grid_with(g, upd))
    assert max(np.abs(got[i] - exact[f"x{i}"]).max() for i in range(n * n)) > 1e-3


def _grid_with(g: FactorGraph, upd: dict) -> FactorGraph:
    """A copy of the grid with the updates applied to each factor (for enumeration)."""
    out = FactorGraph("copy")
    for f in g.factors.values():
        if f.series is not None:
            f2 = CategoricalPrior(f.name, f.variables[0], upd["h"]["log_p"][f.series[1]])
        else:
            f2 = DiscreteFactor(f.name, f.variables, upd["J"]["log_table"])
        out.add(f2)
    return out


def test_frustrated_grid_reports_non_convergence_or_converges_with_damping():
    # an antiferromagnetic 3x3 grid plus a frustrating diagonal-free field pattern: strong
    # couplings make undamped parallel BP oscillate between two message states
    n, J = 3, -2.5
    h = np.zeros((n * n, 2))
    g = grid(n, np.random.default_rng(0))
    upd = {"h": {"log_p": h + 1e-3 * np.arange(n * n)[:, None] * np.array([-1, 1])},
           "J": {"log_table": np.array([[J, -J], [-J, J]])}}
    prog = compile(g, flooding_schedule(g, max_iter=200, tol=1e-10, parallel=True))
    with pytest.warns(NotConverged, match=r"without converging"):
        res = prog.run(upd)
    assert res.converged is False and res.iterations == 200
    damped = compile(g, flooding_schedule(g, max_iter=3000, tol=1e-12, damping=0.5,
                                          parallel=True))
    with warnings.catch_warnings():
        warnings.simplefilter("error", NotConverged)
        res = damped.run(upd)
    assert res.converged
    ref, ok = reference_bp(n, upd["h"]["log_p"], J, damping=0.5)
    assert ok
    got = res.stacked_beliefs([f"x{i}" for i in range(n * n)]).probs()
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)


# --------------------------------------------------------------------------- schedule checks


def _chain3() -> FactorGraph:
    a, b = DiscreteVariable("a", range(2)), DiscreteVariable("b", range(2))
    g = FactorGraph("chain")
    g.add(CategoricalPrior("pa", a, np.log([0.9, 0.1])))
    g.add(DiscreteFactor("ab", [a, b], np.log([[0.8, 0.2], [0.3, 0.7]])))
    return g


def test_schedule_missing_a_prior_is_refused():
    g = _chain3()
    with pytest.raises(ScheduleError, match=r"step 0 \(ab -> b\).*lack pa -> a"):
        compile(g, Schedule((Message("ab", "b"),)))
    with pytest.raises(ScheduleError, match=r"ab -> b.*lack pa -> a.*sweep never"):
        compile(g, Schedule((Message("ab", "b"), Message("ab", "a")), max_iter=5))


def test_incomplete_belief_is_refused_unless_partial():
    g = _chain3()
    s = Schedule((Message("pa", "a"), Message("ab", "b")))
    res = compile(g, s).run_eager()
    np.testing.assert_allclose(res.belief("b").probs(), [0.75, 0.25], atol=1e-12)
    with pytest.raises(ScheduleError, match=r"belief of 'a'.*ab -> a"):
        res.belief("a")
    res = compile(g, s.with_partial(["a"])).run_eager()
    np.testing.assert_allclose(res.belief("a").probs(), [0.9, 0.1], atol=1e-12)


def test_max_product_refuses_gaussian_factors():
    x = GaussianVariable("x", 1)
    y = GaussianVariable("y", 1)
    g = FactorGraph("gauss")
    g.add(GaussianPrior("px", x, np.zeros(1), np.eye(1)))
    g.add(LinearGaussian("lg", y, [x], [np.eye(1)], np.eye(1)))
    with pytest.raises(ScheduleError, match=r"factor 'px' \(GaussianPrior\) has no max-product"):
        compile(g, tree_schedule(g).as_max_product())
