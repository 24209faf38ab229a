"""HMM posterior marginals by a forward–backward schedule vs enumeration of all sequences."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fgraph_models import hmm


def _random_hmm(rng, S, N):
    A = rng.random((S, S)) + 0.05
    A /= A.sum(1, keepdims=True)
    pi = rng.random(S) + 0.05
    pi /= pi.sum()
    return np.log(pi), np.log(A), rng.standard_normal((N, S))


def brute_force(log_pi, log_A, log_lik):
    N, S = log_lik.shape
    marg = np.zeros((N, S))
    for seq in itertools.product(range(S), repeat=N):
        lp = log_pi[seq[0]] + sum(log_A[a, b] for a, b in itertools.pairwise(seq))
        lp += sum(log_lik[t, s] for t, s in enumerate(seq))
        for t, s in enumerate(seq):
            marg[t, s] += np.exp(lp)
    return marg / marg.sum(1, keepdims=True)


@pytest.mark.parametrize(("S", "N"), [(2, 1), (3, 5), (4, 4)])
def test_marginals_match_enumeration(S, N):
    args = _random_hmm(np.random.default_rng(S * 10 + N), S, N)
    np.testing.assert_allclose(hmm.posterior_marginals(*args), brute_force(*args),
                               rtol=0, atol=1e-12)


def test_impossible_transitions_and_batches():
    rng = np.random.default_rng(7)
    log_pi, log_A, _ = _random_hmm(rng, 3, 4)
    log_A[0, 2] = -np.inf
    log_A[0] -= np.logaddexp.reduce(log_A[0])
    lik = rng.standard_normal((5, 4, 3))
    out = hmm.posterior_marginals(log_pi, log_A, lik)
    assert out.shape == (5, 4, 3)
    for i in range(5):
        np.testing.assert_allclose(out[i], brute_force(log_pi, log_A, lik[i]), atol=1e-12)
        np.testing.assert_allclose(out[i], hmm.posterior_marginals(log_pi, log_A, lik[i]),
                                   rtol=0, atol=1e-12)


def test_bad_input():
    log_pi, log_A, lik = _random_hmm(np.random.default_rng(0), 3, 4)
    with pytest.raises(ValueError, match=r"hmm: log_A rows must be normalised"):
        hmm.posterior_marginals(log_pi, log_A + 1.0, lik)
    with pytest.raises(ValueError, match=r"hmm: log_pi \(\.\.\., S\)"):
        hmm.posterior_marginals(log_pi[:2], log_A, lik)
    with pytest.raises(ValueError, match=r"hmm: log_lik contains NaN"):
        hmm.posterior_marginals(log_pi, log_A, np.full((4, 3), np.nan))


def test_viterbi_matches_enumeration():
    rng = np.random.default_rng(21)
    log_pi, log_A, _ = _random_hmm(rng, 3, 5)
    lik = rng.standard_normal((4, 5, 3))
    z = hmm.viterbi(log_pi, log_A, lik)
    assert z.shape == (4, 5)
    for b in range(4):
        def score(seq, b=b):
            return (log_pi[seq[0]] + sum(log_A[i, j] for i, j in itertools.pairwise(seq))
                    + sum(lik[b, t, s] for t, s in enumerate(seq)))
        best = max(itertools.product(range(3), repeat=5), key=score)
        assert tuple(z[b]) == best
