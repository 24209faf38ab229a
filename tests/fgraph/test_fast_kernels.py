"""The planner's fast kernels: closed-form 2 × 2 algebra, batched products, one-hot decisions,
the engine's shared products and the memoised absorption of static messages.

Every kernel is checked against a closed form or numpy's general routines, and batched
against looped (to 1e-12).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteVariable,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    SwitchingGaussianObservation,
    compile,
)
from fgraph.categorical import Categorical, Support, gaussian_on_support
from fgraph.factors._fast import inv_nonsingular, mm, mv
from fgraph.factors._small import evidence2, general_inverse2, spd_inverse2
from fgraph.factors.evidence import OneHot, one_hot
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.linalg import spd_solve
from fgraph.products import multiply
from fgraph.soa import inverse4


def _spd(rng, batch, d=2, jitter=0.1):
    X = rng.standard_normal((*batch, d, d))
    return X @ X.swapaxes(-1, -2) + jitter * np.eye(d)


# ----------------------------------------------------------------- closed-form 2 × 2 kernels


@pytest.mark.parametrize("batch", [(), (7,), (3, 5), (60,)])
def test_spd_inverse2_is_the_inverse_and_exactly_symmetric(batch):
    rng = np.random.default_rng(1)
    M = _spd(rng, batch)
    inv = spd_inverse2(M, "f", "M")
    np.testing.assert_allclose(inv, np.linalg.inv(M), rtol=1e-12, atol=1e-12)
    assert np.array_equal(inv, inv.swapaxes(-1, -2))
    if batch:  # batched == looped
        flat = M.reshape(-1, 2, 2)
        looped = np.stack([spd_inverse2(m, "f", "M") for m in flat]).reshape(inv.shape)
        np.testing.assert_allclose(inv, looped, rtol=1e-12, atol=0)


@pytest.mark.parametrize("bad", [np.array([[1.0, 2.0], [2.0, 1.0]]),  # indefinite
                                 np.array([[-1.0, 0.0], [0.0, 1.0]]),
                                 np.array([[np.nan, 0.0], [0.0, 1.0]]),
                                 np.array([[np.inf, 0.0], [0.0, 1.0]])])
def test_spd_inverse2_names_the_factor_when_not_positive_definite(bad):
    with pytest.raises(ValueError, match="factor 'obs7': covariance"):
        spd_inverse2(bad, "factor 'obs7'", "covariance")
    batch = np.stack([np.eye(2), bad, np.eye(2)])
    with pytest.raises(ValueError, match=r"factor 'obs7': covariance.*batch index \(1,\)"):
        spd_inverse2(batch, "factor 'obs7'", "covariance")


@pytest.mark.parametrize("batch", [(), (9,), (2, 4)])
def test_general_inverse2_inverts_i_plus_p_lambda(batch):
    rng = np.random.default_rng(2)
    M = np.eye(2) + _spd(rng, batch, jitter=0.0) @ _spd(rng, batch, jitter=0.0)
    np.testing.assert_allclose(general_inverse2(M), np.linalg.inv(M), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("batch", [(), (6,), (2, 3)])
def test_evidence2_is_the_gaussian_log_density_for_every_k(batch):
    rng = np.random.default_rng(3)
    K = 5
    S = _spd(rng, batch, jitter=0.0) * 0.3
    table = _spd(rng, (K,))  # shared over the batch
    diff = rng.standard_normal((*batch, 2))
    got = evidence2(S, table, diff, "f", "V")
    assert got.shape == (*batch, K)
    S_f, d_f = S.reshape(-1, 2, 2), diff.reshape(-1, 2)
    want = np.array([[multivariate_normal(np.zeros(2), S_f[n] + table[k]).logpdf(d_f[n])
                      for k in range(K)] for n in range(len(d_f))]).reshape(got.shape)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    if batch:  # a batched table too: batched == looped
        tables = _spd(rng, (*batch, K))
        got = evidence2(S, tables, diff, "f", "V")
        t_f = tables.reshape(-1, K, 2, 2)
        looped = np.stack([evidence2(S_f[n], t_f[n], d_f[n], "f", "V")
                           for n in range(len(d_f))]).reshape(got.shape)
        np.testing.assert_allclose(got, looped, rtol=1e-12, atol=1e-12)


def test_evidence2_names_the_failing_matrix():
    table = np.stack([np.eye(2), np.array([[1.0, 0.0], [0.0, np.nan]])])
    with pytest.raises(ValueError, match=r"factor 'o': per-k evidence covariance.*\(1,\)"):
        evidence2(np.zeros((2, 2)), table, np.zeros(2), "factor 'o'", "per-k evidence covariance")


# ----------------------------------------------------------------- batched products


@pytest.mark.parametrize("contiguous", [True, False])
def test_mm_and_mv_batched_equal_looped(contiguous):
    rng = np.random.default_rng(4)
    a = rng.standard_normal((50, 4, 3))
    if not contiguous:
        a = rng.standard_normal((50, 3, 4)).swapaxes(-1, -2)
    b = rng.standard_normal((3, 5))
    x = rng.standard_normal((50, 3))
    np.testing.assert_allclose(mm(a, b), np.stack([m @ b for m in a]), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(mv(a, x), np.stack([m @ v for m, v in zip(a, x)]),
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(mm(x[0], b), x[0] @ b, rtol=1e-12, atol=1e-13)


# ----------------------------------------------------------------- one-hot decisions


def test_one_hot_is_a_categorical_point_mass_with_its_index():
    k = DiscreteVariable("k", (50, 100, 200))
    m = one_hot(k, np.array([[2, 0], [1, 1]]))
    assert isinstance(m, OneHot) and isinstance(m, Categorical)
    np.testing.assert_array_equal(m.index, [[2, 0], [1, 1]])
    want = np.where(np.arange(3) == m.index[..., None], 0.0, -np.inf)
    np.testing.assert_array_equal(m.log_p, want)
    np.testing.assert_array_equal(m.mode(), [[200, 50], [100, 100]])
    prior = gaussian_on_support(k.support, 0.0, 1e-4)
    np.testing.assert_array_equal(multiply([m, prior]).log_p, m.log_p + prior.log_p)


def _switching(batch_table=False, rng=None):
    y, s = GaussianVariable("y", 2), GaussianVariable("s", 4)
    k = DiscreteVariable("k", Support((50, 100, 200, 400)))
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    table = _spd(rng, (3, 4) if batch_table else (4,))  # (3, K) tables: one per element
    return SwitchingGaussianObservation("obs", y, s, k, C, table, 1e4), k


@pytest.mark.parametrize("batch_table", [False, True])
def test_switching_rules_under_one_hot_equal_the_weighted_rules(batch_table):
    """A decided k (one-hot, picked by index) gives exactly the rule on its weights."""
    rng = np.random.default_rng(5)
    f, k = _switching(batch_table, rng)
    goal = MomentGaussian(rng.standard_normal((3, 2)), np.linalg.inv(np.diag([0.5, 0.5])))
    idx = np.array([3, 0, 2])
    hot = one_hot(k, idx)
    plain = Categorical(k.support, hot.log_p.copy())  # the same message without the index
    for to, incoming in (("s", {"y": goal}), ("y", {"s": MomentGaussian(
            rng.standard_normal((3, 4)), _spd(rng, (3,), d=4))})):
        a = f.message(to, {**incoming, "k": hot})
        b = f.message(to, {**incoming, "k": plain})
        for x, z in zip(_arrays(a), _arrays(b)):
            np.testing.assert_array_equal(x, z)


def _arrays(m):
    return (m.eta, m.prec) if isinstance(m, CanonicalGaussian) else (m.mean, m.cov)


def test_switching_to_k_closed_form_equals_the_cholesky_solve():
    rng = np.random.default_rng(6)
    f, _k = _switching(rng=rng)
    goal = MomentGaussian(rng.standard_normal((5, 2)), np.linalg.inv(np.diag([0.5, 0.5])))
    x = MomentGaussian(rng.standard_normal((5, 4)), _spd(rng, (5,), d=4))
    got = f.message("k", {"y": goal, "s": x}).log_p
    C = f.prepared.C
    V = (goal.cov + C @ x.cov @ C.T)[:, None] + f.prepared.table
    diff = np.broadcast_to(((C @ x.mean[..., None])[..., 0] - goal.mean)[:, None], (5, 4, 2))
    sol, logdet = spd_solve(V, diff[..., None], "f", logdet=True)
    want = -0.5 * ((diff * sol[..., 0]).sum(-1) + logdet + 2 * np.log(2 * np.pi))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_switching_to_s_weights_of_a_static_prior_are_reused_and_stay_right():
    """The memo of the weights is keyed by the message's array: a new message recomputes."""
    rng = np.random.default_rng(7)
    f, k = _switching(rng=rng)
    goal = MomentGaussian(np.array([1.0, 2.0]), np.eye(2))
    p1 = gaussian_on_support(k.support, 0.0, 1e-5)
    p2 = gaussian_on_support(k.support, 100.0, 1e-3)
    a1 = f.message("s", {"y": goal, "k": p1})
    a2 = f.message("s", {"y": goal, "k": p2})
    a1_again = f.message("s", {"y": goal, "k": p1})
    for m, prior in ((a1, p1), (a2, p2), (a1_again, p1)):
        lam_bar = goal.cov + np.einsum("k,kij->ij", prior.probs(), f.prepared.table)
        np.testing.assert_allclose(m.prec[:2, :2], np.linalg.inv(lam_bar), rtol=1e-12)
    assert not np.allclose(a1.prec, a2.prec)


# ----------------------------------------------------------------- engine: shared products


def _chain(rng):
    """s0 → s1 → s2 (LinearGaussian), a prior on s0, observations priors on s1, s2."""
    g = FactorGraph("chain")
    s = [GaussianVariable(f"s{i}", 2) for i in range(3)]
    u = GaussianVariable("u", 2)
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    g.add(GaussianPrior("p0", s[0], rng.standard_normal(2), _spd(rng, (), 2)),
          GaussianPrior("pu", u, np.zeros(2), precision=np.diag([2.0, 3.0])),
          LinearGaussian("t0", s[1], [s[0], u], [A, np.eye(2)], 0.1 * np.eye(2)),
          LinearGaussian("t1", s[2], [s[1]], [A], 0.1 * np.eye(2)),
          GaussianPrior("g1", s[1], rng.standard_normal(2), np.eye(2)),
          GaussianPrior("g2", s[2], rng.standard_normal(2), np.eye(2)))
    return g.validate()


def test_a_product_read_by_several_rules_is_formed_once_and_is_right():
    rng = np.random.default_rng(8)
    g = _chain(rng)
    steps = [Message("p0", "s0"), Message("pu", "u"), Message("g1", "s1"), Message("g2", "s2"),
             Message("t0", "s1"),
             Message("t1", "s2"),  # reads s1's product g1 × t0
             Message("t1", "s1"),  # from s2: the single message g2, no product
             Message("t0", "u")]   # reads s1's product g1 × t1 (a different one)
    prog = compile(g, Schedule(tuple(steps)))
    products = [key[1] for key in prog.slot_of if key[0] == "#product"]
    slot = prog.slot_of
    assert sorted(products) == sorted([(slot[("g1", "s1")], slot[("t0", "s1")]),
                                       (slot[("g1", "s1")], slot[("t1", "s1")])])
    res = prog.run()
    msg = res.message
    s1_in = multiply([msg("g1", "s1"), msg("t0", "s1")])
    want = g.factor("t1").message("s2", {"s1": s1_in})
    for x, z in zip(_arrays(msg("t1", "s2")), _arrays(want)):
        np.testing.assert_allclose(x, z, rtol=1e-13, atol=1e-14)
    s1_for_t0 = multiply([msg("g1", "s1"), msg("t1", "s1")])
    want_u = g.factor("t0").message("u", {"s1": s1_for_t0, "s0": msg("p0", "s0")})
    for x, z in zip(_arrays(msg("t0", "u")), _arrays(want_u)):
        np.testing.assert_allclose(x, z, rtol=1e-13, atol=1e-14)


def test_a_repeated_product_is_reused_only_while_its_inputs_are_unchanged():
    rng = np.random.default_rng(9)
    g = _chain(rng)
    base = [Message("p0", "s0"), Message("pu", "u"), Message("g1", "s1"), Message("g2", "s2"),
            Message("t1", "s1"), Message("t0", "s0"), Message("t0", "u")]
    # t0 → s0 and t0 → u both read s1's product g1 × t1 (unchanged in between): formed once
    prog = compile(g, Schedule(tuple(base)))
    assert sum(key[0] == "#product" for key in prog.slot_of) == 1
    # t1 → s1 rewritten between the two reads (with a changed g2): formed again, and right
    rewritten = [*base[:6], Message("g2", "s2"), Message("t1", "s1"), base[6]]
    prog2 = compile(g, Schedule(tuple(rewritten)))
    assert sum(key[0] == "#product" for key in prog2.slot_of) == 2
    g2_new = {"mean": np.array([5.0, -3.0]), "cov": 0.2 * np.eye(2)}
    for p in (prog, prog2):
        res = p.run({"g2": g2_new})
        for to, other in (("s0", {"u": res.message("pu", "u")}),
                          ("u", {"s0": res.message("p0", "s0")})):
            s1_in = multiply([res.message("g1", "s1"), res.message("t1", "s1")])
            want = g.factor("t0").message(to, {"s1": s1_in, **other})
            for x, z in zip(_arrays(res.message("t0", to)), _arrays(want)):
                np.testing.assert_allclose(x, z, rtol=1e-13, atol=1e-14)


def test_absorbed_static_messages_follow_parameter_updates():
    """The memo of an absorbed input is keyed by the message object: updating that input's
    prior between runs gives the new result (no stale cache)."""
    rng = np.random.default_rng(10)
    g = _chain(rng)
    steps = [Message("pu", "u"), Message("g1", "s1"), Message("t0", "s0")]
    prog = compile(g, Schedule(tuple(steps)))
    first = prog.run().message("t0", "s0")
    again = prog.run().message("t0", "s0")
    np.testing.assert_array_equal(first.prec, again.prec)
    new_prec = np.diag([0.5, 7.0])
    changed = prog.run({"pu": {"mean": np.ones(2), "precision": new_prec}})
    u_msg = MomentGaussian(np.ones(2), np.linalg.inv(new_prec))
    want = g.factor("t0").message("s0", {"s1": changed.message("g1", "s1"), "u": u_msg})
    for x, z in zip(_arrays(changed.message("t0", "s0")), _arrays(want)):
        np.testing.assert_allclose(x, z, rtol=1e-12, atol=1e-13)
    assert not np.allclose(changed.message("t0", "s0").prec, first.prec)


def test_decisions_leave_their_clamps_readable():
    rng = np.random.default_rng(11)
    g = FactorGraph("decide")
    k = DiscreteVariable("k", (1, 2, 3))
    x = GaussianVariable("x", 2)
    g.add(CategoricalPrior("pk", k, np.log([0.2, 0.5, 0.3])),
          GaussianPrior("px", x, rng.standard_normal(2), np.eye(2)))
    res = compile(g, Schedule((Message("pk", "k"), Decide("k"), Message("px", "x"),
                               Decide("x")))).run()
    assert res.clamp("k").index == 1
    np.testing.assert_array_equal(res.clamp("x").mean, g.factor("px").prepared.message.mean)
    with pytest.raises(ValueError, match="'nope'"):
        res.clamp("nope")


# ----------------------------------------------------------------- batched 4 × 4 inverse


@pytest.mark.parametrize("batch", [(40,), (5, 13), (300,)])
def test_inverse4_of_i_plus_p_lambda_equals_lapack_and_looped(batch):
    """The vectorised adjugate (used by ``inv_nonsingular`` for large batches) equals
    LAPACK's inverse and the looped single-matrix inverses to 1e-12 (relative to the
    largest entry), on I + P Λ with P, Λ ⪰ 0 (the matrices the rules invert)."""
    rng = np.random.default_rng(12)
    M = np.eye(4) + _spd(rng, batch, 4, 0.0) @ _spd(rng, batch, 4, 0.0)
    got = inverse4(M)
    scale = np.abs(got).max(axis=(-1, -2), keepdims=True)
    np.testing.assert_array_less(np.abs(got - np.linalg.inv(M)) / scale, 1e-12)
    fast = inv_nonsingular(M)  # the dispatching entry point takes the adjugate here
    np.testing.assert_array_equal(fast, got)
    looped = np.stack([inv_nonsingular(m) for m in M.reshape(-1, 4, 4)]).reshape(M.shape)
    np.testing.assert_array_less(np.abs(fast - looped) / scale, 1e-12)
    np.testing.assert_allclose(got @ M, np.broadcast_to(np.eye(4), M.shape), atol=1e-12)


def test_pushed_input_is_shared_by_the_output_and_input_rules_and_follows_new_messages():
    """LinearGaussian remembers (A m, A P Aᵀ) of the last message on an input: the rule to
    the output and the rule to another input agree with the closed forms, for the same message
    object and for a new one."""
    rng = np.random.default_rng(13)
    s, u, y = GaussianVariable("s", 3), GaussianVariable("u", 2), GaussianVariable("y", 3)
    A, B, Q = rng.standard_normal((3, 3)), rng.standard_normal((3, 2)), _spd(rng, (), 3)
    f = LinearGaussian("t", y, [s, u], [A, B], Q)
    lam = CanonicalGaussian(rng.standard_normal(3), _spd(rng, (), 3))
    u_msg = MomentGaussian(rng.standard_normal(2), _spd(rng, (), 2))
    for _ in range(2):
        belief = MomentGaussian(rng.standard_normal(3), _spd(rng, (), 3))
        for _again in range(2):  # the second pass hits the memo
            out = f.message("y", {"s": belief, "u": u_msg})
            np.testing.assert_allclose(out.mean, A @ belief.mean + B @ u_msg.mean, rtol=1e-12)
            np.testing.assert_allclose(
                out.cov, A @ belief.cov @ A.T + B @ u_msg.cov @ B.T + Q, rtol=1e-12)
            to_u = f.message("u", {"y": lam, "s": belief})
            # closed form: N(y; A m + B u, Q + A P Aᵀ) against exp(−½ yᵀΛy + ηᵀy), in u
            S = Q + A @ belief.cov @ A.T
            M = np.linalg.inv(np.eye(3) + lam.prec @ S)
            W = M @ lam.prec
            e = M @ (lam.eta - lam.prec @ (A @ belief.mean))
            np.testing.assert_allclose(to_u.prec, B.T @ W @ B, rtol=1e-11, atol=1e-13)
            np.testing.assert_allclose(to_u.eta, B.T @ e, rtol=1e-11, atol=1e-13)


def test_switching_to_s_one_agent_equals_the_batched_path_and_names_bad_input():
    """One agent's lift (Python floats for a coordinate-selecting C) equals the batched
    numpy path, and an indefinite collapsed covariance names the factor."""
    rng = np.random.default_rng(14)
    f, k = _switching(rng=rng)
    prior = gaussian_on_support(k.support, 0.0, 1e-5)
    goals = MomentGaussian(rng.standard_normal((6, 2)), 0.5 * _spd(rng, (6,)))
    batched = f.message("s", {"y": goals, "k": prior})
    for n in range(6):
        one = f.message("s", {"y": MomentGaussian(goals.mean[n], goals.cov[n]), "k": prior})
        np.testing.assert_allclose(one.prec, batched.prec[n], rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(one.eta, batched.eta[n], rtol=1e-14, atol=1e-15)
        lam_bar = goals.cov[n] + np.einsum("k,kij->ij", prior.probs(), f.prepared.table)
        want = np.zeros((4, 4))
        want[:2, :2] = np.linalg.inv(lam_bar)
        want[2:, 2:] = 1e-4 * np.eye(2)  # the nullspace precision 1 / σ²
        np.testing.assert_allclose(one.prec, want, rtol=1e-12, atol=1e-15)
    bad = MomentGaussian(np.zeros(2), np.array([[1.0, 30.0], [30.0, 1.0]]))
    with pytest.raises(ValueError, match="factor 'obs': collapsed observation-space covariance"):
        f.message("s", {"y": bad, "k": prior})


@pytest.mark.parametrize("d", [2, 3, 4])
def test_moment_times_canonical_equals_the_information_sum_one_and_batched(d):
    """The fused product N(m, P) · exp(−½ xᵀΛx + ηᵀx) (one pair on Python floats for d = 2,
    numpy otherwise; batched) equals the canonical sum converted back, and batched == looped."""
    rng = np.random.default_rng(15 + d)
    P, lam = _spd(rng, (5,), d), _spd(rng, (5,), d, jitter=0.0)
    m, eta = rng.standard_normal((5, d)), rng.standard_normal((5, d))
    batched = multiply([MomentGaussian(m, P), CanonicalGaussian(eta, lam)])
    for n in range(5):
        one = multiply([MomentGaussian(m[n], P[n]), CanonicalGaussian(eta[n], lam[n])])
        cov = np.linalg.inv(np.linalg.inv(P[n]) + lam[n])
        np.testing.assert_allclose(one.cov, cov, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(one.mean, cov @ (np.linalg.solve(P[n], m[n]) + eta[n]),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(one.cov, batched.cov[n], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(one.mean, batched.mean[n], rtol=1e-12, atol=1e-14)
