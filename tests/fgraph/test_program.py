"""Compiled programs (fgraph.compile / fgraph.run, on fgraph.core): exact beliefs on trees,
flooding, decisions, re-runs on new parameters, batching, named errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteTransition,
    DiscreteVariable,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    compile,
    flooding_schedule,
    run,
    tree_schedule,
)
from fgraph.gaussian import CanonicalGaussian, MomentGaussian


def _cpt(rng, n=3):
    T = rng.random((n, n)) + 0.1
    return np.log(T / T.sum(1, keepdims=True))


def discrete_tree(rng, loop=False):
    """a → b, a → c, c → d with unary priors; optionally an extra b → d edge (a loop)."""
    g = FactorGraph("tree")
    a, b, c, d = (DiscreteVariable(n, range(3)) for n in "abcd")
    g.add(CategoricalPrior("pa", a, np.log(rng.dirichlet(np.ones(3)))),
          DiscreteTransition("ab", b, a, _cpt(rng)), DiscreteTransition("ac", c, a, _cpt(rng)),
          DiscreteTransition("cd", d, c, _cpt(rng)),
          CategoricalPrior("lb", b, rng.standard_normal(3)),
          CategoricalPrior("ld", d, rng.standard_normal(3)))
    if loop:
        g.add(DiscreteTransition("bd", d, b, _cpt(rng)))
    return g


def enumerate_marginals(g):
    names = list(g.variables)
    marg = {n: np.zeros(3) for n in names}
    for combo in itertools.product(range(3), repeat=len(names)):
        values = {n: np.asarray(c) for n, c in zip(names, combo)}
        p = np.exp(sum(float(f.log_density(values)) for f in g.factors.values()))
        for n, c in zip(names, combo):
            marg[n][c] += p
    return {n: m / m.sum() for n, m in marg.items()}


def test_tree_schedule_gives_exact_marginals():
    g = discrete_tree(np.random.default_rng(0))
    res = run(g, tree_schedule(g))
    exact = enumerate_marginals(g)
    for n in "abcd":
        np.testing.assert_allclose(res.belief(n).probs(), exact[n], rtol=0, atol=1e-12)


def test_flooding_converges_to_the_exact_marginals_on_a_tree():
    g = discrete_tree(np.random.default_rng(1))
    res = run(g, flooding_schedule(g, max_iter=50, tol=1e-13))
    assert res.converged and res.iterations < 50
    exact = enumerate_marginals(g)
    for n in "abcd":
        np.testing.assert_allclose(res.belief(n).probs(), exact[n], rtol=0, atol=1e-10)


def test_flooding_on_a_loop_reports_convergence():
    g = discrete_tree(np.random.default_rng(2), loop=True)
    res = run(g, flooding_schedule(g, max_iter=200, tol=1e-10))
    assert res.converged
    exact = enumerate_marginals(g)
    assert np.abs(res.belief("d").probs() - exact["d"]).max() < 0.2  # loopy BP, approximate
    capped = run(g, flooding_schedule(g, max_iter=1, tol=1e-10))
    assert capped.converged is False and capped.iterations == 1


def test_decide_clamps_the_variable_at_its_mode():
    rng = np.random.default_rng(3)
    g = discrete_tree(rng)
    sched = Schedule((Message("pa", "a"), Decide("a"), Message("ab", "b"),
                      Message("ac", "c"))).with_partial(["a"])  # decide on the prior alone
    res = run(g, sched)
    mode = int(np.argmax(g.factor("pa").prepared.message.log_p))
    assert res.decisions == {"a": mode}
    expected_b = np.exp(g.factor("ab").prepared.log_table[mode])
    np.testing.assert_allclose(res.message("ab", "b").probs(), expected_b, atol=1e-12)
    np.testing.assert_array_equal(res.belief("a").probs(), np.eye(3)[mode])


def test_compiled_program_reruns_on_new_parameters_like_a_fresh_graph():
    rng = np.random.default_rng(4)
    g = discrete_tree(rng)
    prog = compile(g, tree_schedule(g))
    new = np.log([0.7, 0.2, 0.1])
    rerun = prog.run({"pa": {"log_p": new}})
    g.factor("pa").set_params(log_p=new)
    fresh = run(g, tree_schedule(g))
    for n in "abcd":
        np.testing.assert_allclose(rerun.belief(n).log_p, fresh.belief(n).log_p, atol=1e-14)
    with pytest.raises(ValueError, match=r"has no factor, tie or series 'nope'"):
        prog.run({"nope": {}})
    with pytest.raises(ValueError, match=r"factor 'pa'.*no parameter\(s\) \['bogus'\]"):
        prog.run({"pa": {"bogus": 1}})


def _gaussian_pair():
    x, y = GaussianVariable("x", 2), GaussianVariable("y", 1)
    g = FactorGraph("pair")
    g.add(GaussianPrior("prior", x, np.zeros(2), np.eye(2)),
          LinearGaussian("obs", y, [x], [np.array([[1.0, 1.0]])], np.eye(1)),
          Evidence("y=", y, [0.5]))
    return g


def test_batched_run_equals_looped_runs():
    g = _gaussian_pair()
    prog = compile(g, tree_schedule(g))
    means = np.random.default_rng(5).standard_normal((4, 2))
    ys = np.linspace(-1, 1, 4)[:, None]
    batch = prog.run({"prior": {"mean": means}, "y=": {"value": ys}}).belief("x")
    for i in range(4):
        one = prog.run({"prior": {"mean": means[i]}, "y=": {"value": ys[i]}}).belief("x")
        np.testing.assert_allclose(batch.mean[i], one.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.broadcast_to(batch.cov, (4, 2, 2))[i], one.cov,
                                   rtol=0, atol=1e-12)


def test_gaussian_belief_is_the_posterior_and_improper_beliefs_stay_canonical():
    g = _gaussian_pair()
    res = run(g, tree_schedule(g))
    H, P, R = np.array([[1.0, 1.0]]), np.eye(2), np.eye(1)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    belief = res.belief("x")
    assert isinstance(belief, MomentGaussian)
    np.testing.assert_allclose(belief.mean, K @ [0.5], atol=1e-14)
    np.testing.assert_allclose(belief.cov, P - K @ H @ P, atol=1e-14)
    only_obs = run(g, Schedule((Message("obs", "x"),)).with_partial(["x"])).belief("x")
    assert isinstance(only_obs, CanonicalGaussian)  # rank-1 precision: improper
    assert res.belief("y").mean[0] == 0.5  # clamped


def test_schedule_errors_name_the_step_and_variable():
    g = _gaussian_pair()
    with pytest.raises(ValueError, match=r"schedule step 0 \(decide x\): the belief of 'x' "
                                         r"lacks the messages prior -> x, obs -> x"):
        compile(g, Schedule((Decide("x"),)))
    with pytest.raises(ValueError, match=r"variable 'y' is already clamped"):
        compile(g, Schedule((Message("prior", "x"), Message("obs", "y"), Decide("y"))))
    with pytest.raises(ValueError, match=r"no factor 'nope'"):
        compile(g, Schedule((Message("nope", "x"),)))
    res = run(g, Schedule((Message("prior", "x"),)).with_partial(["x"]))
    with pytest.raises(ValueError, match=r"no message obs -> x was computed"):
        res.message("obs", "x")


def test_ties_must_join_one_family():
    g = _gaussian_pair()
    g.factor("prior").tied("shared")
    g.factor("obs").tied("shared")
    with pytest.raises(ValueError, match=r"tie or series 'shared' groups factors of "
                                         r"different families"):
        compile(g, tree_schedule(g))


def _switching_graph(table):
    from fgraph import SwitchingGaussianObservation
    from fgraph.categorical import Support

    s, y = GaussianVariable("s", 4), GaussianVariable("y", 2)
    k = DiscreteVariable("k", Support((50, 100, 200)))
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    g = FactorGraph("isac-like")
    g.add(GaussianPrior("belief", s, np.zeros(4), np.eye(4)),
          GaussianPrior("goal", y, np.ones(2), precision=np.eye(2) * 0.5),
          CategoricalPrior.gaussian("pk", k, 0.0, 1e-5),
          SwitchingGaussianObservation("obs", y, s, k, C, table))
    return g


def test_new_callback_tables_in_updates_match_a_fresh_graph_checked_or_not():
    base = np.stack([np.eye(2) * v for v in (1.0, 0.5, 0.25)])
    new = np.stack([np.eye(2) * v for v in (2.0, 0.3, 0.1)])
    sched = Schedule((Message("goal", "y"), Message("pk", "k"), Message("obs", "s"),
                      Message("belief", "s"), Message("obs", "k"), Decide("k")))
    prog = compile(_switching_graph(base), sched)
    fresh = run(_switching_graph(new), sched)
    calls = []

    def callback(labels):
        calls.append(labels)
        return new

    for upd, check in (({"obs": {"covariance": new}}, True),
                       ({"obs": {"covariance": callback}}, False)):
        res = prog.run(upd, check=check)
        np.testing.assert_allclose(res.belief("s").mean, fresh.belief("s").mean, atol=1e-14)
        np.testing.assert_allclose(res.belief("k").log_p, fresh.belief("k").log_p, atol=1e-14)
        assert res.decisions == fresh.decisions
    # the callback is called with all of k's labels at once (to validate, then to compile)
    assert calls and all(list(c) == [50, 100, 200] for c in calls)


def test_gaussian_loopy_flooding_converges_to_the_exact_means():
    """Gaussian BP on a loop: at convergence the means are exact (variances are not)."""
    from tests.models.test_point_mass import dense_joint

    rng = np.random.default_rng(9)
    a, b, c = (GaussianVariable(n, 2) for n in "abc")
    g = FactorGraph("gaussian-loop")
    for v in (a, b, c):
        g.add(GaussianPrior(f"p{v.name}", v, rng.standard_normal(2), np.eye(2)))
    for name, out, inp in (("ab", b, a), ("bc", c, b), ("ca", a, c)):
        g.add(LinearGaussian(name, out, [inp], [0.3 * rng.standard_normal((2, 2))], np.eye(2)))
    res = run(g, flooding_schedule(g, max_iter=200, tol=1e-12))
    assert res.converged
    post, sl = dense_joint(g, {})
    for n in "abc":
        np.testing.assert_allclose(res.belief(n).mean, post[sl(n)], rtol=0, atol=1e-9)
