"""fgraph.core: rules against closed forms and brute force, jit against eager, loops over
tied slices, iterate blocks against enumeration, and the named errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from fgraph import (
    CategoricalPrior,
    DiscreteTransition,
    DiscreteVariable,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    core,
    flooding_schedule,
    forward_backward_schedule,
)
from fgraph.categorical import Categorical
from fgraph.factors.evidence import point_mass_of
from fgraph.gaussian import CanonicalGaussian, MomentGaussian, as_moment
from fgraph.testing import (
    assert_rule,
    check_rule_enumeration,
    check_rule_monte_carlo,
    check_rule_quadrature,
)
from tests.fgraph.strategies import random_spd

# --------------------------------------------------------------------------- rules


def test_linear_gaussian_to_output_closed_form():
    rng = np.random.default_rng(0)
    x1, x2, y = GaussianVariable("x1", 3), GaussianVariable("x2", 2), GaussianVariable("y", 2)
    A, B = rng.standard_normal((2, 3)), rng.standard_normal((2, 2))
    S, P1, P2 = random_spd(rng, 2), random_spd(rng, 3), random_spd(rng, 2)
    b = rng.standard_normal(2)
    f = LinearGaussian("f", y, [x1, x2], [A, B], S, offset=b)
    m1, m2 = rng.standard_normal(3), rng.standard_normal(2)
    expected = MomentGaussian(A @ m1 + B @ m2 + b, A @ P1 @ A.T + B @ P2 @ B.T + S)
    assert_rule(f, "y", {"x1": MomentGaussian(m1, P1), "x2": MomentGaussian(m2, P2)}, expected)


@pytest.mark.parametrize("form", ["moment", "canonical", "point"])
def test_linear_gaussian_to_input_closed_form(form):
    """N(y; A x + b', S') integrated against the message on y, by a direct formula:
    precision Aᵀ (P_y + S')⁻¹ A, information Aᵀ (P_y + S')⁻¹ (m_y − b')."""
    rng = np.random.default_rng(1)
    x, u, y = GaussianVariable("x", 3), GaussianVariable("u", 2), GaussianVariable("y", 2)
    A, B = rng.standard_normal((2, 3)), rng.standard_normal((2, 2))
    S, Py, Pu = random_spd(rng, 2), random_spd(rng, 2), random_spd(rng, 2)
    my, mu = rng.standard_normal(2), rng.standard_normal(2)
    f = LinearGaussian("f", y, [x, u], [A, B], S)
    if form == "point":
        msg_y, Py = point_mass_of(my), np.zeros((2, 2))
    elif form == "moment":
        msg_y = MomentGaussian(my, Py)
    else:
        Li = np.linalg.inv(Py)
        msg_y = CanonicalGaussian(Li @ my, Li)
    V = Py + S + B @ Pu @ B.T
    Vi = np.linalg.inv(V)
    expected = CanonicalGaussian(A.T @ Vi @ (my - B @ mu), A.T @ Vi @ A)
    assert_rule(f, "x", {"y": msg_y, "u": MomentGaussian(mu, Pu)}, expected, rtol=1e-9)


def test_linear_gaussian_pull_back_keeps_improper_directions_exact():
    """A message on y with a zero-precision direction pulls back with zero precision along
    it (the exact σ² → ∞ limit), no matter how small the noise."""
    x, y = GaussianVariable("x", 2), GaussianVariable("y", 2)
    f = LinearGaussian("f", y, [x], [np.eye(2)], 1e-6 * np.eye(2))
    msg = CanonicalGaussian(np.array([2.0, 0.0]), np.diag([4.0, 0.0]))
    got = core.single.message(f, "x", {"y": msg})
    w = 4.0 / (1.0 + 4.0e-6)
    np.testing.assert_allclose(got.prec, np.diag([w, 0.0]), rtol=1e-12, atol=0)
    np.testing.assert_allclose(got.eta, [2.0 / (1.0 + 4.0e-6), 0.0], rtol=1e-12, atol=0)


def test_linear_gaussian_improper_input_pushes_forward_to_the_uniform_message():
    x, y = GaussianVariable("x", 2), GaussianVariable("y", 2)
    rng = np.random.default_rng(2)
    f = LinearGaussian("f", y, [x], [rng.standard_normal((2, 2)) + 2 * np.eye(2)], np.eye(2))
    got = core.single.message(f, "y", {"x": CanonicalGaussian(np.zeros(2), np.zeros((2, 2)))})
    np.testing.assert_allclose(got.prec, 0.0, atol=1e-12)
    np.testing.assert_allclose(got.eta, 0.0, atol=1e-12)


def test_linear_gaussian_rules_against_quadrature_and_monte_carlo():
    x, y = GaussianVariable("x", 1), GaussianVariable("y", 1)
    f = LinearGaussian("f", y, [x], [[[1.7]]], [[0.4]], offset=[0.3])
    incoming = {"x": MomentGaussian(np.array([0.5]), np.array([[0.8]])),
                "y": MomentGaussian(np.array([-0.2]), np.array([[0.6]]))}
    check_rule_quadrature(f, "y", incoming, np.linspace(-3, 3, 7)[:, None])
    check_rule_quadrature(f, "x", incoming, np.linspace(-3, 3, 7)[:, None])
    x2, y2 = GaussianVariable("x2", 2), GaussianVariable("y2", 2)
    rng = np.random.default_rng(3)
    g = LinearGaussian("g", y2, [x2], [rng.standard_normal((2, 2))], random_spd(rng, 2))
    check_rule_monte_carlo(g, "y2", {"x2": MomentGaussian(np.zeros(2), random_spd(rng, 2))})


def test_discrete_rules_against_enumeration():
    rng = np.random.default_rng(4)
    a, b = DiscreteVariable("a", range(3)), DiscreteVariable("b", "pqrs")
    T = rng.random((3, 4))
    T /= T.sum(-1, keepdims=True)
    f = DiscreteTransition("T", b, a, np.log(T))
    incoming = {"a": Categorical(a.support, np.log(rng.random(3))),
                "b": Categorical(b.support, np.log(rng.random(4)))}
    check_rule_enumeration(f, "b", incoming)
    check_rule_enumeration(f, "a", incoming)


def test_priors_and_evidence_are_their_messages():
    x, k = GaussianVariable("x", 2), DiscreteVariable("k", (10, 20, 30))
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    assert_rule(GaussianPrior("p", x, [1.0, 2.0], P), "x", {},
                MomentGaussian(np.array([1.0, 2.0]), P))
    L = np.diag([2.0, 0.0])  # singular precision stays exact (canonical)
    got = core.single.message(GaussianPrior("q", x, [1.0, 2.0], precision=L), "x")
    np.testing.assert_allclose(got.prec, L)
    np.testing.assert_allclose(got.eta, L @ [1.0, 2.0])
    got = core.single.message(CategoricalPrior("c", k, np.log([1.0, 2.0, 1.0])), "k")
    np.testing.assert_allclose(np.exp(got.log_p), [0.25, 0.5, 0.25])
    got = core.single.message(Evidence("e", k, 20), "k")
    assert got.mode() == 20


# --------------------------------------------------------------------------- programs


def _chain(N: int, d: int = 2):
    g = FactorGraph("chain")

    def time_slice(g, t, prev):
        x = GaussianVariable(f"x{t}", d)
        if prev is None:
            g.add(GaussianPrior("prior", x, np.zeros(d), np.eye(d)))
        else:
            g.add(LinearGaussian(f"trans{t - 1}", x, [prev], [0.9 * np.eye(d)],
                                 0.1 * np.eye(d)).tied("trans"))
        y = GaussianVariable(f"y{t}", d)
        g.add(LinearGaussian(f"obs{t}", y, [x], [np.eye(d)], np.eye(d)).tied("obs"),
              Evidence(f"y{t}=", y, np.zeros(d)).in_series("y", t))
        return x

    g.unroll(time_slice, N)
    return g, forward_backward_schedule(g, [f"x{t}" for t in range(N)])


def test_tied_slices_compile_to_loops_and_jit_equals_eager():
    g, sched = _chain(12)
    prog = core.compile(g, sched)
    text = prog.describe()
    assert text.count("loop over") >= 2
    rng = np.random.default_rng(5)
    R = random_spd(rng, 2, (3,))
    upd = {"y": {"value": rng.standard_normal((3, 12, 2))}, "obs": {"noise_cov": R}}
    a = prog.run(upd).stacked_beliefs([f"x{t}" for t in range(12)])
    b = prog.run_eager(upd).stacked_beliefs([f"x{t}" for t in range(12)])
    assert a.mean.shape == (3, 12, 2) and a.cov.shape == (3, 12, 2, 2)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-12, atol=1e-12)


def test_chain_against_the_joint_precision_solve():
    N, d = 6, 2
    g, sched = _chain(N, d)
    rng = np.random.default_rng(6)
    y = rng.standard_normal((N, d))
    res = core.compile(g, sched).run({"y": {"value": y}})
    J = np.zeros((N * d, N * d))
    h = np.zeros(N * d)
    J[:d, :d] += np.eye(d)
    A, Qi = 0.9 * np.eye(d), np.eye(d) / 0.1
    for t in range(N):
        s = slice(t * d, (t + 1) * d)
        J[s, s] += np.eye(d)
        h[s] += y[t]
        if t:
            p = slice((t - 1) * d, t * d)
            J[s, s] += Qi
            J[p, p] += A.T @ Qi @ A
            J[s, p] -= Qi @ A
            J[p, s] -= A.T @ Qi
    cov = np.linalg.inv(J)
    mean = cov @ h
    b = res.stacked_beliefs([f"x{t}" for t in range(N)])
    np.testing.assert_allclose(b.mean.reshape(-1), mean, rtol=1e-10, atol=1e-12)
    for t in range(N):
        s = slice(t * d, (t + 1) * d)
        np.testing.assert_allclose(b.cov[t], cov[s, s], rtol=1e-10, atol=1e-12)


def test_a_matrix_losing_definiteness_is_named_with_its_batch_element():
    x, y = GaussianVariable("x", 2), GaussianVariable("y", 2)
    R = np.stack([np.eye(2), np.zeros((2, 2)), np.eye(2)])  # PSD, but singular at element 1
    g = FactorGraph("bad").add(GaussianPrior("prior", x, np.zeros(2), np.eye(2)),
                               LinearGaussian("obs", y, [x], [np.eye(2)], R),
                               Evidence("y=", y, np.ones(2)))
    prog = core.compile(g, Schedule((Message("obs", "x"),)))
    for run in (prog.run, prog.run_eager):
        with pytest.raises(core.NonFiniteMessage, match=r"obs -> x.*batch element \(1,\)"):
            run()


def test_bad_updates_are_named_before_running():
    g, sched = _chain(3)
    prog = core.compile(g, sched)
    with pytest.raises(ValueError, match="series 'y'"):
        prog.run({"y0=": {"value": np.zeros(2)}})
    with pytest.raises(ValueError, match="no factor, tie or series 'nope'"):
        prog.run({"nope": {}})
    with pytest.raises(ValueError, match=r"NaN|finite"):
        prog.run({"y": {"value": np.full((3, 2), np.nan)}})


def _loop3():
    """Three binary variables in a cycle (a, b, c), pairwise tables and unary priors."""
    rng = np.random.default_rng(7)
    vs = [DiscreteVariable(n, range(2)) for n in "abc"]
    g = FactorGraph("cycle")
    tables = {}
    for v in vs:
        g.add(CategoricalPrior(f"p{v.name}", v, np.log(rng.random(2) + 0.2)))
    for u, v in [(0, 1), (1, 2), (2, 0)]:
        T = rng.random((2, 2)) + 0.5
        T /= T.sum(-1, keepdims=True)
        tables[(u, v)] = T
        g.add(DiscreteTransition(f"T{u}{v}", vs[v], vs[u], np.log(T)))
    return g, tables


def test_flooding_on_a_tree_converges_to_the_enumerated_marginals():
    rng = np.random.default_rng(8)
    a, b, c = (DiscreteVariable(n, range(3)) for n in "abc")
    Tab, Tbc = rng.random((3, 3)), rng.random((3, 3))
    Tab /= Tab.sum(-1, keepdims=True)
    Tbc /= Tbc.sum(-1, keepdims=True)
    pa, pc = rng.random(3), rng.random(3)
    g = FactorGraph("tree").add(
        CategoricalPrior("pa", a, np.log(pa)), CategoricalPrior("pc", c, np.log(pc)),
        DiscreteTransition("Tab", b, a, np.log(Tab)), DiscreteTransition("Tbc", c, b, np.log(Tbc)))
    joint = np.einsum("i,ij,jk,k->ijk", pa, Tab, Tbc, pc)
    joint /= joint.sum()
    for damping in (0.0, 0.5):
        res = core.compile(g, flooding_schedule(g, max_iter=200, tol=1e-12,
                                                damping=damping)).run()
        assert res.converged and 1 < res.iterations < 200
        for v, axes in (("a", (1, 2)), ("b", (0, 2)), ("c", (0, 1))):
            np.testing.assert_allclose(res.belief(v).probs(), joint.sum(axes), atol=1e-9)


def test_loopy_flooding_runs_and_reports_convergence():
    g, tables = _loop3()
    res = core.compile(g, flooding_schedule(g, max_iter=500, tol=1e-12, damping=0.3)).run()
    assert res.converged
    eager = core.compile(g, flooding_schedule(g, max_iter=500, tol=1e-12,
                                              damping=0.3)).run_eager()
    for v in "abc":
        np.testing.assert_allclose(res.belief(v).probs(), eager.belief(v).probs(), atol=1e-12)
        p = res.belief(v).probs()
        assert np.isclose(p.sum(), 1.0) and (p > 0).all()
    # loopy BP is approximate: within a few percent of the enumerated marginals here
    names = "abc"
    joint = np.ones((2, 2, 2))
    for i, v in enumerate(names):
        shape = [1, 1, 1]
        shape[i] = 2
        joint = joint * np.exp(g.factor(f"p{v}").params["log_p"]).reshape(shape)
    for (u, v), T in tables.items():
        for idx in itertools.product(range(2), repeat=3):
            joint[idx] *= T[idx[u], idx[v]]
    joint /= joint.sum()
    for i, v in enumerate(names):
        exact = joint.sum(tuple(j for j in range(3) if j != i))
        assert np.abs(res.belief(v).probs() - exact).max() < 0.05


def test_hmm_batch_jit_equals_eager_and_enumeration():
    from fgraph_models import hmm

    rng = np.random.default_rng(9)
    N, S = 4, 3
    A = rng.random((S, S))
    A /= A.sum(-1, keepdims=True)
    pi = rng.random(S)
    pi /= pi.sum()
    ll = np.log(rng.random((2, N, S)))
    got = hmm.posterior_marginals(np.log(pi), np.log(A), ll)
    for bi in range(2):
        joint = np.zeros([S] * N)
        for z in itertools.product(range(S), repeat=N):
            lp = np.log(pi[z[0]]) + sum(np.log(A[z[t - 1], z[t]]) for t in range(1, N))
            joint[z] = lp + sum(ll[bi, t, z[t]] for t in range(N))
        joint = np.exp(joint - logsumexp(joint))
        for t in range(N):
            exact = joint.sum(tuple(j for j in range(N) if j != t))
            np.testing.assert_allclose(got[bi, t], exact, atol=1e-12)
    prog = hmm._program(N, S)
    upd = {"pi": {"log_p": np.log(pi)}, "trans": {"log_table": np.log(A)}, "lik": {"log_p": ll}}
    a = prog.run(upd).stacked_beliefs([f"z{t}" for t in range(N)]).probs()
    b = prog.run_eager(upd).stacked_beliefs([f"z{t}" for t in range(N)]).probs()
    np.testing.assert_allclose(a, b, atol=1e-14)


def test_a_family_without_rules_is_named():
    from fgraph.factors import Factor

    class Custom(Factor):
        family = "Custom"

    x = GaussianVariable("x", 2)
    g = FactorGraph("g").add(Custom("c", {"x": x}), GaussianPrior("p", x, np.zeros(2), np.eye(2)))
    with pytest.raises(ValueError, match=r"factor 'c'.*no rules for this family"):
        core.compile(g, Schedule((Message("p", "x"),)))


def _switching(null=None):
    from fgraph import SwitchingGaussianObservation

    rng = np.random.default_rng(10)
    x, y, k = GaussianVariable("x", 3), GaussianVariable("y", 2), DiscreteVariable("k", (1, 2, 4))
    C = rng.standard_normal((2, 3))
    table = random_spd(rng, 2, (3,))
    f = SwitchingGaussianObservation("sw", y, x, k, C, lambda labels: table * 1.0,
                                     nullspace_variance=null)
    return f, C, table, rng


def test_switching_rules_closed_forms():
    f, C, table, rng = _switching()
    w = np.array([0.2, 0.5, 0.3])
    msg_k = Categorical(f.roles["k"].support, np.log(w) + 3.0)  # unnormalised on purpose
    my, Py = rng.standard_normal(2), random_spd(rng, 2)
    mx, Px = rng.standard_normal(3), random_spd(rng, 3)
    mix = np.einsum("k,kij->ij", w, table)
    Li = np.linalg.inv(Py + mix)
    assert_rule(f, "x", {"y": MomentGaussian(my, Py), "k": msg_k},
                CanonicalGaussian(C.T @ Li @ my, C.T @ Li @ C))
    assert_rule(f, "y", {"x": MomentGaussian(mx, Px), "k": msg_k},
                MomentGaussian(C @ mx, C @ Px @ C.T + mix))
    from scipy.stats import multivariate_normal

    ev = [multivariate_normal(my, Py + table[i] + C @ Px @ C.T).logpdf(C @ mx) for i in range(3)]
    assert_rule(f, "k", {"y": MomentGaussian(my, Py), "x": MomentGaussian(mx, Px)},
                Categorical(f.roles["k"].support, np.array(ev)))
    check_rule_monte_carlo(f, "k", {"y": MomentGaussian(my, Py), "x": MomentGaussian(mx, Px)})


def test_switching_decided_k_and_nullspace_prior():
    f, C, table, rng = _switching(null=4.0)
    from fgraph.factors.evidence import one_hot

    my, Py = rng.standard_normal(2), random_spd(rng, 2)
    got = core.single.message(f, "x", {"y": MomentGaussian(my, Py),
                                       "k": one_hot(f.roles["k"], 2)})
    Li = np.linalg.inv(Py + table[2])
    null = (np.eye(3) - np.linalg.pinv(C) @ C) / 4.0
    np.testing.assert_allclose(got.prec, C.T @ Li @ C + null, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.eta, C.T @ Li @ my, rtol=1e-10, atol=1e-12)


def test_uncollapsed_messages_are_refused_by_name():
    f = _switching()[0]
    x, y, k = f.roles["x"], f.roles["y"], f.roles["k"]
    g = FactorGraph("g").add(f, CategoricalPrior("pk", k, np.zeros(3)),
                             Evidence("y=", y, np.zeros(2)), GaussianPrior("px", x, np.zeros(3),
                                                                           np.eye(3)))
    with pytest.raises(ValueError, match="collapse=False"):
        core.compile(g, Schedule((Message("pk", "k"), Message("sw", "x", collapse=False))))


def test_beliefs_of_canonical_products_come_back_in_moment_form():
    x = GaussianVariable("x", 2)
    y = GaussianVariable("y", 2)
    g = FactorGraph("g").add(GaussianPrior("p", x, [1.0, 0.0], precision=np.eye(2)),
                             LinearGaussian("o", y, [x], [np.eye(2)], np.eye(2)),
                             Evidence("y=", y, [1.0, 1.0]))
    res = core.compile(g, Schedule((Message("p", "x"), Message("o", "x")))).run()
    b = res.belief("x")
    assert isinstance(b, MomentGaussian)
    np.testing.assert_allclose(b.mean, [1.0, 0.5])
    np.testing.assert_allclose(as_moment(b).cov, 0.5 * np.eye(2))


def test_switching_program_posterior_on_k_is_exact():
    """p(k | y) ∝ p(k) N(y; C m_x, C P_x Cᵀ + Σₖ): the message to k in a compiled program,
    batched over observations, equals the closed form; jit equals eager."""
    from scipy.stats import multivariate_normal

    f, C, table, rng = _switching()
    x, y, k = f.roles["x"], f.roles["y"], f.roles["k"]
    mx, Px = rng.standard_normal(3), random_spd(rng, 3)
    lp = np.log([0.5, 0.3, 0.2])
    g = FactorGraph("g").add(GaussianPrior("px", x, mx, Px), f, CategoricalPrior("pk", k, lp),
                             Evidence("y=", y, np.zeros(2)))
    prog = core.compile(g, Schedule((Message("px", "x"), Message("pk", "k"),
                                     Message("sw", "k"))))
    ys = rng.standard_normal((4, 2))
    a = prog.run({"y=": {"value": ys}}).belief("k").probs()
    b = prog.run_eager({"y=": {"value": ys}}).belief("k").probs()
    np.testing.assert_allclose(a, b, atol=1e-14)
    for i, yv in enumerate(ys):
        post = np.array([lp[j] + multivariate_normal(C @ mx, C @ Px @ C.T + table[j]).logpdf(yv)
                         for j in range(3)])
        np.testing.assert_allclose(a[i], np.exp(post - logsumexp(post)), atol=1e-12)


# --------------------------------------------------------------------------- pure functions


def _chain_joint(y, m0, N, d):
    """The closed form of :func:`_chain`'s smoother: the joint precision of (x_0 … x_{N−1})
    solved directly (prior N(m0, I), x_{t+1} = 0.9 x_t + N(0, 0.1 I), y_t = x_t + N(0, I))."""
    J = np.zeros((N * d, N * d))
    h = np.zeros(N * d)
    J[:d, :d] += np.eye(d)
    h[:d] += m0
    A, Qi = 0.9 * np.eye(d), np.eye(d) / 0.1
    for t in range(N):
        s = slice(t * d, (t + 1) * d)
        J[s, s] += np.eye(d)
        h[s] += y[t]
        if t:
            p = slice((t - 1) * d, t * d)
            J[s, s] += Qi
            J[p, p] += A.T @ Qi @ A
            J[s, p] -= Qi @ A
            J[p, s] -= A.T @ Qi
    cov = np.linalg.inv(J)
    return cov @ h, cov


def test_program_as_a_pure_function_under_jit_vmap_and_grad():
    """``Program.function``: the LGSSM smoother as a pure function of (m0, y), jitted over a
    batch, vmapped over single chains and differentiated inside the caller's code, against
    the joint-precision solve (the smoothed mean is linear in y: its gradient is Σ 1)."""
    import jax
    import jax.numpy as jnp

    from fgraph.core.messages import to_public

    N, d, n = 7, 2, 3
    g, sched = _chain(N, d)
    f = core.compile(g, sched).function({"y": ("value",), "prior": ("mean",)})
    rng = np.random.default_rng(11)
    y, m0 = rng.standard_normal((n, N, d)), rng.standard_normal((n, d))
    names = [f"x{t}" for t in range(N)]

    def smoothed(m0, y):
        b = f({"prior": {"mean": m0}, "y": {"value": y}}).beliefs
        return (jnp.stack([b[v].mean for v in names]), jnp.stack([b[v].cov for v in names]))

    means, covs = jax.jit(smoothed)(m0, y)  # (N, d, n) and (N, d, d, 1): covariances shared
    assert means.shape == (N, d, n) and covs.shape == (N, d, d, 1)
    vm, vc = jax.vmap(smoothed)(m0, y)  # one chain per element: batch axis of size 1 inside
    for i in range(n):
        want_m, want_P = _chain_joint(y[i], m0[i], N, d)
        np.testing.assert_allclose(np.asarray(means[..., i]).reshape(-1), want_m, rtol=1e-10,
                                   atol=1e-12)
        np.testing.assert_allclose(np.asarray(vm[i, ..., 0]).reshape(-1), want_m, rtol=1e-10,
                                   atol=1e-12)
        for t in range(N):
            s = slice(t * d, (t + 1) * d)
            np.testing.assert_allclose(np.asarray(covs[t, ..., 0]), want_P[s, s], rtol=1e-10,
                                       atol=1e-12)
            np.testing.assert_allclose(np.asarray(vc[i, t, ..., 0]), want_P[s, s], rtol=1e-10,
                                       atol=1e-12)
    # the caller's own jnp code in the same traced function: d Σ_t,i E[x_t,i] / d y = Σ 1
    grad = jax.jit(jax.grad(lambda y1: jnp.sum(smoothed(m0[0], y1)[0])))(y[0])
    _, P = _chain_joint(y[0], m0[0], N, d)
    np.testing.assert_allclose(np.asarray(grad).reshape(-1), P @ np.ones(N * d), rtol=1e-10)
    # public layout on the way out
    np.testing.assert_allclose(to_public(means[0], 1, (n,)), np.asarray(means[0]).T)


def test_pure_function_names_bad_parameters_and_reports_non_finite_messages():
    g, sched = _chain(3)
    prog = core.compile(g, sched)
    with pytest.raises(ValueError, match="no factor, tie or series 'nope'"):
        prog.function({"nope": ("mean",)})
    with pytest.raises(ValueError, match="factor 'y0=' belongs to tie or series 'y'"):
        prog.function({"y0=": ("value",)})
    with pytest.raises(ValueError, match=r"'prior' has no array 'precision'.*\['cov', 'mean'\]"):
        prog.function({"prior": ("precision",)})
    f = prog.function({"obs": ("noise_cov",)})
    bad = np.stack([np.eye(2), np.full((2, 2), np.nan)])
    out = f({"obs": {"noise_cov": bad}})
    assert int(out.status[0]) == core.function.OK and int(out.status[1]) != core.function.OK
    with pytest.raises(core.NonFiniteMessage, match=r"batch element \(1,\)"):
        f.check(out.status, (2,))
