"""fgraph.aif: EFE against enumeration of its defining sums, Monte Carlo, closed forms, and
pymdp (1.x and its numpy API, pymdp.legacy) as a peer; named errors on bad input."""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

from fgraph.aif import (
    action_marginals,
    all_policies,
    gaussian_efe,
    policy_efe,
    select_action,
)
from fgraph.aif.policy import TieError
from fgraph.aif.pymdp import evaluate_policies

pymdp = pytest.importorskip("pymdp")
from pymdp import control as pymdp_control  # noqa: E402
from pymdp.legacy import control as legacy_control  # noqa: E402
from pymdp.legacy.envs import TMazeEnv  # noqa: E402


def _norm(x, axis=0):
    return x / x.sum(axis, keepdims=True)


def random_pomdp(seed, num_states=(3, 2), num_obs=(4, 3), num_controls=(2, 3), sparse=False):
    rng = np.random.default_rng(seed)
    A = []
    for o in num_obs:
        a = rng.gamma(1.0, size=(o, *num_states))
        if sparse:
            a[rng.random(a.shape) < 0.3] = 0.0
            a[0] += 1e-3
        A.append(_norm(a))
    B = [_norm(rng.gamma(1.0, size=(s, s, u))) for s, u in zip(num_states, num_controls)]
    C = [rng.normal(size=o) * 2 for o in num_obs]
    qs = [_norm(rng.gamma(1.0, size=s)) for s in num_states]
    return A, B, C, qs


def tmaze():
    env = TMazeEnv(reward_probs=[0.98, 0.02])
    A = [np.asarray(a, float) for a in env.get_likelihood_dist()]
    B = [np.asarray(b, float) for b in env.get_transition_dist()]
    C = [np.zeros(4), np.array([0.0, 3.0, -3.0]), np.zeros(2)]
    qs = [np.array([1.0, 0, 0, 0]), np.array([0.5, 0.5])]
    return A, B, C, qs


def enumerate_efe(A, B, C, qs, policy, joint, softmax_c):
    """The defining sums written out state by state, outcome by outcome (numpy, loops)."""
    G = 0.0
    q = [np.array(x, float) for x in qs]
    for t in range(policy.shape[0]):
        q = [sum(B[f][:, s, policy[t, f]] * q[f][s] for s in range(len(q[f])))
             for f in range(len(q))]
        states = list(itertools.product(*[range(len(x)) for x in q]))
        p_s = {s: np.prod([q[f][s[f]] for f in range(len(q))]) for s in states}
        lnC = [c - np.log(np.exp(c).sum()) if softmax_c else c for c in C]
        util, gain = 0.0, 0.0
        mods = range(len(A)) if not joint else [None]
        for m in mods:
            outs = (list(itertools.product(*[range(a.shape[0]) for a in A])) if joint
                    else [(o,) for o in range(A[m].shape[0])])
            idx = list(range(len(A))) if joint else [m]

            def lik(o, s, idx=idx):
                return np.prod([A[i][(o[j], *s)] for j, i in enumerate(idx)])
            for o in outs:
                qo = sum(p_s[s] * lik(o, s) for s in states)
                if qo > 0:
                    gain -= qo * np.log(qo)
                for s in states:
                    p = lik(o, s)
                    if p > 0:
                        gain += p_s[s] * p * np.log(p)
                util += qo * sum(lnC[i][o[j]] for j, i in enumerate(idx))
        G += -util - gain
    return G


@pytest.mark.parametrize("joint", [False, True])
@pytest.mark.parametrize("softmax_c", [False, True])
def test_exact_efe_against_enumeration(joint, softmax_c):
    for seed, sparse in ((0, False), (1, True)):
        A, B, C, qs = random_pomdp(seed, sparse=sparse)
        pols = all_policies([2, 3], 2)[::5]
        opts = dict(info_gain="joint" if joint else "per_modality",
                    preferences="softmax" if softmax_c else "raw")
        G = np.asarray(evaluate_policies(A, B, C, qs, pols, **opts)[0])
        ref = np.array([enumerate_efe(A, B, C, qs, p, joint, softmax_c) for p in pols])
        np.testing.assert_allclose(G, ref, rtol=0, atol=1e-10)


def test_terms_decompose():
    A, B, C, qs = random_pomdp(2)
    pols = all_policies([2, 3], 2)
    for ig in ("per_modality", "joint"):
        terms = evaluate_policies(A, B, C, qs, pols, info_gain=ig, preferences="softmax",
                                  terms=True)[0]
        np.testing.assert_allclose(terms.efe, terms.risk + terms.ambiguity, atol=1e-12)
        np.testing.assert_allclose(terms.efe, -terms.utility - terms.info_gain, atol=1e-12)
        assert np.all(np.asarray(terms.risk) >= -1e-12)  # a KL with softmaxed preferences
        assert np.all(np.asarray(terms.info_gain) >= -1e-12)


def test_one_step_efe_against_monte_carlo():
    """Sample s ~ q(s), o ~ p(o|s); average -ln C~(o) - ln p(s|o) + ln q(s) (one step, joint)."""
    A, B, C, qs = random_pomdp(3)
    pol = np.array([[[1, 2]]])
    terms = evaluate_policies(A, B, C, qs, pol, info_gain="joint", preferences="softmax",
                              terms=True)[0]
    rng = np.random.default_rng(7)
    q = [B[f][:, :, pol[0, 0, f]] @ qs[f] for f in range(2)]
    n = 400_000
    s0 = rng.choice(3, n, p=q[0])
    s1 = rng.choice(2, n, p=q[1])
    joint_s = np.outer(q[0], q[1])
    logp = np.zeros(n)
    post_log = np.zeros((n, 3, 2)) + np.log(joint_s)
    for m, a in enumerate(A):
        u = rng.random(n)
        cdf = np.cumsum(a[:, s0, s1], axis=0)
        o = (u[None] > cdf).sum(0)
        lnC = C[m] - np.log(np.exp(C[m]).sum())
        logp += -lnC[o]
        post_log += np.log(a[o])
    post_log -= np.log(np.exp(post_log).sum((1, 2), keepdims=True))
    samples = logp - (post_log[np.arange(n), s0, s1] - np.log(joint_s[s0, s1]))
    se = samples.std() / np.sqrt(n)
    assert abs(samples.mean() - float(terms.efe[0])) < 4 * se


def _pymdp_neg_efe(A, B, C, qs, pols, gamma):
    import jax.numpy as jnp
    F = len(B)
    q_pi, neg = pymdp_control.update_posterior_policies(
        jnp.asarray(pols), [jnp.asarray(q) for q in qs], [jnp.asarray(a) for a in A],
        [jnp.asarray(b) for b in B], [jnp.asarray(c) for c in C], jnp.ones(len(pols)) / len(pols),
        None, None, [list(range(F))] * len(A), [[f] for f in range(F)], gamma=gamma)
    return np.asarray(neg), np.asarray(q_pi)


def _legacy_neg_efe(A, B, C, qs, pols, gamma):
    def obj(xs):
        arr = np.empty(len(xs), dtype=object)
        for i, x in enumerate(xs):
            arr[i] = x
        return arr
    q_pi, G = legacy_control.update_posterior_policies(obj(qs), obj(A), obj(B), obj(C),
                                                       list(pols), gamma=gamma)
    return np.asarray(G, float), np.asarray(q_pi, float)


CASES = [("tmaze", tmaze()), ("random0", random_pomdp(10)),
         ("random1", random_pomdp(11, sparse=True))]


@pytest.mark.parametrize("name,model", CASES)
@pytest.mark.parametrize("peer", ["pymdp1", "legacy"])
def test_against_pymdp(name, model, peer):
    A, B, C, qs = model
    nc = [b.shape[2] for b in B]
    pols = all_policies(nc, 2)
    opts = dict(info_gain="per_modality", preferences="raw") if peer == "pymdp1" else \
        dict(info_gain="joint", preferences="softmax")
    ref = _pymdp_neg_efe if peer == "pymdp1" else _legacy_neg_efe
    neg, q_ref = ref(A, B, C, qs, pols, 16.0)
    G_exact, q_exact = evaluate_policies(A, B, C, qs, pols, 16.0, "exact", **opts)
    G_pym, q_pym = evaluate_policies(A, B, C, qs, pols, 16.0, "pymdp", **opts)
    np.testing.assert_allclose(-np.asarray(G_exact), neg, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(q_exact), q_ref, rtol=0, atol=1e-4)
    np.testing.assert_allclose(-np.asarray(G_pym), neg, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(q_pym), q_ref, rtol=0, atol=1e-10)


def test_batched_agents_match_single():
    A, B, C, _ = random_pomdp(4)
    rng = np.random.default_rng(0)
    qs = [_norm(rng.gamma(1.0, size=(5, s)), -1) for s in (3, 2)]
    pols = all_policies([2, 3], 2)
    G, q = evaluate_policies(A, B, C, qs, pols)
    assert G.shape == (5, len(pols))
    for i in range(5):
        Gi, qi = evaluate_policies(A, B, C, [qs[0][i], qs[1][i]], pols)
        np.testing.assert_allclose(G[i], Gi, atol=1e-12)
        np.testing.assert_allclose(q[i], qi, atol=1e-12)


def test_tmaze_first_action_is_the_cue_and_ties_reported():
    A, B, C, qs = tmaze()
    pols = all_policies([4, 1], 2)
    _, q_pi = evaluate_policies(A, B, C, qs, pols)
    marg = action_marginals(q_pi, pols, [4, 1])
    choice = select_action(marg)
    assert int(choice.action[0]) == 3  # the cue location
    assert not bool(choice.tied[0])
    # without the epistemic term the two arms tie: reported, and refused on request
    tied = select_action([np.array([0.1, 0.45, 0.45, 0.0])])
    assert bool(tied.tied[0])
    with pytest.raises(TieError, match="control factor 0"):
        select_action([np.array([0.1, 0.45, 0.45, 0.0])], on_tie="raise")


def test_stochastic_selection_is_seeded_and_sharpened():
    m = np.array([0.2, 0.5, 0.3])
    draws = [int(select_action([m], "stochastic", alpha=1.0,
                               key=jax.random.PRNGKey(i)).action[0]) for i in range(3000)]
    freq = np.bincount(draws, minlength=3) / 3000
    np.testing.assert_allclose(freq, m, atol=0.03)
    a = select_action([m], "stochastic", alpha=16.0, key=jax.random.PRNGKey(5)).action
    b = select_action([m], "stochastic", alpha=16.0, key=jax.random.PRNGKey(5)).action
    assert int(a[0]) == int(b[0])
    with pytest.raises(ValueError, match="key="):
        select_action([m], "stochastic")


def test_gaussian_efe_closed_form_and_monte_carlo():
    rng = np.random.default_rng(0)
    n, d = 3, 2
    m = rng.normal(size=n)
    L = rng.normal(size=(n, n))
    P = L @ L.T + np.eye(n)
    H = rng.normal(size=(d, n))
    R = np.diag([0.5, 0.8])
    mu = rng.normal(size=d)
    Sc = np.array([[2.0, 0.3], [0.3, 1.0]])
    t = gaussian_efe(m, P, H, R, mu, Sc)
    np.testing.assert_allclose(t.efe, t.risk + t.ambiguity, atol=1e-12)
    np.testing.assert_allclose(t.efe, -t.utility - t.info_gain, atol=1e-12)
    # Monte Carlo: utility = E log N(y; mu, Sc), y = H s + v
    N = 400_000
    s = rng.multivariate_normal(m, P, N)
    y = s @ H.T + rng.multivariate_normal(np.zeros(d), R, N)
    r = y - mu
    logp = -0.5 * (d * np.log(2 * np.pi) + np.linalg.slogdet(Sc)[1]
                   + np.einsum("ni,ij,nj->n", r, np.linalg.inv(Sc), r))
    assert abs(logp.mean() - float(t.utility)) < 4 * logp.std() / np.sqrt(N)
    # info gain = mutual information of s and y (Gaussian closed form via the joint)
    S = H @ P @ H.T + R
    np.testing.assert_allclose(t.info_gain,
                               0.5 * (np.linalg.slogdet(S)[1] - np.linalg.slogdet(R)[1]))
    # batched over leading dims
    tb = gaussian_efe(np.stack([m, m + 1]), P, H, R, mu, Sc)
    assert tb.efe.shape == (2,)
    np.testing.assert_allclose(tb.efe[0], t.efe, atol=1e-12)


def test_policy_efe_is_batched_over_agents_and_policies():
    A, B, C, qs = random_pomdp(5)
    pols = all_policies([2, 3], 1)
    t = policy_efe(A, B, C, [q[None] for q in qs], pols)
    assert t.efe.shape == (1, 6)


@pytest.mark.parametrize("mutate,match", [
    (lambda A, B, C, qs, p: A.__setitem__(0, A[0] * 1.1), r"A\[0\]: the column"),
    (lambda A, B, C, qs, p: A.__setitem__(1, A[1][:, :2]), r"A\[1\] has shape"),
    (lambda A, B, C, qs, p: B[0].__setitem__((0, 0, 0), -0.1), r"B\[0\] has a negative"),
    (lambda A, B, C, qs, p: p.__setitem__((0, 0, 1), 7),
     r"policies\[0, 0, 1\] = 7 is out of range"),
    (lambda A, B, C, qs, p: qs.__setitem__(1, np.array([0.3, 0.3])), r"qs\[1\]"),
    (lambda A, B, C, qs, p: C.pop(), r"C has 1 modalities"),
])
def test_bad_input_named(mutate, match):
    A, B, C, qs = random_pomdp(6)
    pols = all_policies([2, 3], 2)
    mutate(A, B, C, qs, pols)
    with pytest.raises(ValueError, match=match):
        evaluate_policies(A, B, C, qs, pols)


def test_gaussian_kl_against_monte_carlo_and_its_zero():
    """KL[N(m, P) ‖ N(mu, L⁻¹)] against the sample mean of log q − log p (5 standard errors),
    zero at equality, and the compiled-layout kernel equal to the batch-first function."""
    from fgraph.aif import gaussian_kl
    from fgraph.aif.gaussian import gaussian_kl_batch_last

    rng = np.random.default_rng(4)
    m, mu = rng.normal(size=3), rng.normal(size=3)
    X, Y = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    P, Lam = X @ X.T + 0.5 * np.eye(3), Y @ Y.T + 0.5 * np.eye(3)
    got = float(gaussian_kl(m, P, mu, Lam))
    n = 400_000
    x = rng.multivariate_normal(m, P, n)

    def log_normal(x, mean, prec):
        r = x - mean
        return 0.5 * (np.linalg.slogdet(prec)[1] - 3 * np.log(2 * np.pi)
                      - np.einsum("ni,ij,nj->n", r, prec, r))

    ratio = log_normal(x, m, np.linalg.inv(P)) - log_normal(x, mu, Lam)
    assert abs(ratio.mean() - got) < 5 * ratio.std() / np.sqrt(n)
    np.testing.assert_allclose(gaussian_kl(m, P, m, np.linalg.inv(P)), 0.0, atol=1e-12)
    # batch-first leading dims broadcast; the compiled-layout kernel is the same formula
    ms = np.stack([m, mu])
    batched = np.asarray(gaussian_kl(ms, P, mu, Lam))
    assert batched.shape == (2,)
    np.testing.assert_allclose(batched[0], got, rtol=1e-13)
    last = gaussian_kl_batch_last(ms.T, P[..., None], mu[:, None], Lam[..., None])
    np.testing.assert_allclose(np.asarray(last), batched, rtol=1e-13)


def test_expected_log_normal_against_monte_carlo():
    from fgraph.aif import expected_log_normal

    rng = np.random.default_rng(5)
    m, mu = rng.normal(size=2), rng.normal(size=2)
    X = rng.normal(size=(2, 2))
    S, Lam = X @ X.T + 0.3 * np.eye(2), np.array([[2.0, 0.4], [0.4, 1.0]])
    got = float(expected_log_normal(m, S, mu, Lam))
    n = 400_000
    r = rng.multivariate_normal(m, S, n) - mu
    logp = 0.5 * (np.linalg.slogdet(Lam)[1] - 2 * np.log(2 * np.pi)
                  - np.einsum("ni,ij,nj->n", r, Lam, r))
    assert abs(logp.mean() - got) < 5 * logp.std() / np.sqrt(n)


def test_categorical_kl_by_its_sum_with_zero_entries():
    from fgraph.aif import categorical_kl

    q = np.array([0.5, 0.5, 0.0])
    p = np.array([0.25, 0.25, 0.5])
    with np.errstate(divide="ignore"):
        log_q = np.log(q)
    want = 0.5 * np.log(2.0) * 2  # the q = 0 entry contributes nothing
    np.testing.assert_allclose(categorical_kl(log_q, np.log(p)), want, rtol=1e-14)
    np.testing.assert_allclose(categorical_kl(np.log(p), np.log(p)), 0.0, atol=1e-15)
    # batched over leading dims, KL over the given axis
    both = np.stack([log_q, np.log(p)], axis=1)  # (3, 2)
    np.testing.assert_allclose(categorical_kl(both, np.log(p)[:, None], axis=0), [want, 0.0],
                               atol=1e-14)
