"""Categorical messages: closed forms against enumeration, batching, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from fgraph.categorical import (
    Categorical,
    Support,
    categorical,
    gaussian_on_support,
    uniform,
)
from tests.fgraph.strategies import rngs

PROPS = settings(max_examples=40, deadline=None)
K = Support(range(50, 401, 50))  # the paper's subcarrier counts


@st.composite
def categoricals(draw, support=K, batch_shape=(3,)):
    rng = draw(rngs)
    log_p = 3.0 * rng.standard_normal((*batch_shape, len(support)))
    n_zero = draw(st.integers(0, len(support) - 1))
    log_p[..., :n_zero] = -np.inf  # exact zeros allowed, never all of them
    return Categorical(support, log_p[..., rng.permutation(len(support))])


def test_support_labels_and_index():
    assert len(K) == 8
    assert K.labels == (50, 100, 150, 200, 250, 300, 350, 400)
    np.testing.assert_array_equal(K.index_of([[400, 50], [100, 100]], "k"), [[7, 0], [1, 1]])
    assert K.index_of(np.int64(150), "k") == 2
    s = Support(["left", "stay", "right"])
    np.testing.assert_array_equal(s.index_of(["right", "left"], "move"), [2, 0])
    assert s.index_of("stay", "move") == 1
    assert Support([1, 2]) == Support((1, 2)) and Support([1, 2]) != Support([2, 1])
    unsorted = Support([300, 50, 100])  # numeric arrays take a vectorised lookup
    np.testing.assert_array_equal(unsorted.index_of(np.array([50, 300, 100, 50]), "k"),
                                  [1, 0, 2, 1])
    with pytest.raises(ValueError, match=r"k: unknown label\(s\) 75"):
        unsorted.index_of(np.array([[50], [75]]), "k")


def test_unknown_label_names_variable_and_lists_valid_ones():
    with pytest.raises(ValueError, match=r"k_3: unknown label\(s\) 75, 33; valid labels are "
                                         r"\[50, 100, 150, 200, 250, 300, 350, 400\]"):
        K.index_of([100, 75, 33, 75], "k_3")
    with pytest.raises(ValueError, match=r"move: unknown label\(s\) 'up'"):
        Support(["left", "right"]).index_of("up", "move")
    with pytest.raises(ValueError, match="appears more than once"):
        Support([1, 2, 1])


@PROPS
@given(categoricals())
def test_normalize_probs_log_normalizer_against_enumeration(c):
    p = np.exp(c.log_p)
    Z = p.sum(-1)
    np.testing.assert_allclose(c.log_normalizer(), np.log(Z), rtol=1e-12)
    np.testing.assert_allclose(c.probs(), p / Z[:, None], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(c.normalized().log_normalizer(), 0.0, atol=1e-12)


@PROPS
@given(categoricals())
def test_entropy_against_scipy(c):
    ref = [stats.entropy(np.exp(row)) for row in c.log_p]
    np.testing.assert_allclose(c.entropy(), ref, rtol=1e-10, atol=1e-12)


def test_disjoint_weights_are_caught_by_the_constructor():
    a = categorical(Support([1, 2]), [0.0, -np.inf])
    b = categorical(Support([1, 2]), [-np.inf, 0.0])
    with pytest.raises(ValueError, match=r"q\(k\) \(log_p\): every label has zero probability"):
        categorical(a.support, a.log_p + b.log_p, name="q(k)")


@PROPS
@given(categoricals())
def test_mode_against_enumeration(c):
    idx = c.mode_index()
    for row, i in zip(c.log_p, idx):
        assert row[i] == row.max()
    np.testing.assert_array_equal(c.mode(), np.asarray(K.labels)[idx])
    assert c.mode().dtype == np.int64


def test_mode_with_string_labels_and_ties():
    s = Support(["a", "b", "c"])
    c = categorical(s, [[0.0, 1.0, 1.0], [2.0, 0.0, -np.inf]])
    assert list(c.mode()) == ["b", "a"]  # first of tied labels


def test_gaussian_on_support_is_paper_prior_k():
    """eq. prior_k: p_k(k) ∝ N(k; 0, alpha^{-1}) on K, normalised over K."""
    alpha = 1e-4
    c = gaussian_on_support(K, 0.0, alpha)
    k = np.arange(50, 401, 50)
    dens = stats.norm.pdf(k, 0.0, 1.0 / np.sqrt(alpha))
    np.testing.assert_allclose(c.probs(), dens / dens.sum(), rtol=1e-12)
    assert c.mode() == 50
    batched = gaussian_on_support(K, np.array([[0.0], [200.0]]), np.array([alpha, 1e-3]))
    assert batched.log_p.shape == (2, 2, 8)
    np.testing.assert_allclose(batched.probs()[0, 0], c.probs(), rtol=1e-12)
    assert batched.mode()[1, 1] == 200
    flat = gaussian_on_support(K, 0.0, 0.0)  # alpha = 0: uniform
    np.testing.assert_allclose(flat.probs(), 1 / 8)


def test_batched_equals_looped():
    rng = np.random.default_rng(0)
    a = Categorical(K, rng.standard_normal((2, 3, 8)))
    b = Categorical(K, rng.standard_normal((2, 3, 8)))
    batched = [b.probs(), a.entropy(), a.mode_index(), a.log_normalizer()]
    for idx in np.ndindex(2, 3):
        ai, bi = Categorical(K, a.log_p[idx]), Categorical(K, b.log_p[idx])
        single = [bi.probs(), ai.entropy(), ai.mode_index(), ai.log_normalizer()]
        for got, ref in zip(batched, single):
            np.testing.assert_allclose(got[idx], ref, rtol=1e-12, atol=1e-12)
    assert uniform(K, (4,)).entropy().shape == (4,)
    np.testing.assert_allclose(uniform(K).entropy(), np.log(8), rtol=1e-14)


def test_stable_for_huge_log_weights():
    c = categorical(K, np.array([1e5, 1e5 - 1.0, -1e5, 0, 0, 0, 0, 0]))
    p = c.probs()
    np.testing.assert_allclose(p[:2], [1 / (1 + np.e**-1), np.e**-1 / (1 + np.e**-1)])
    assert np.all(np.isfinite(c.entropy()))


def test_bad_input_names_the_message():
    with pytest.raises(ValueError, match=r"mu_8 \(log_p\): expected shape \(\.\.\., 8\)"):
        categorical(K, np.zeros(7), name="mu_8")
    with pytest.raises(ValueError, match=r"mu_8 \(log_p\): contains NaN at index \(1,\)"):
        categorical(K, [0, np.nan, 0, 0, 0, 0, 0, 0], name="mu_8")
    with pytest.raises(ValueError, match=r"mu_8 \(log_p\): contains \+inf"):
        categorical(K, [0, np.inf, 0, 0, 0, 0, 0, 0], name="mu_8")
    with pytest.raises(ValueError, match=r"every label has zero probability .* \(1,\)"):
        categorical(K, np.vstack([np.zeros(8), np.full(8, -np.inf)]), name="mu_8")
    with pytest.raises(ValueError, match="non-numeric"):
        gaussian_on_support(Support(["a", "b"]), 0.0, 1.0)


def test_logsumexp_matches_scipy_including_zero_rows():
    from scipy.special import logsumexp as scipy_lse

    from fgraph.categorical import logsumexp

    rng = np.random.default_rng(1)
    a = 50.0 * rng.standard_normal((3, 4, 5))
    a[0, 1, :] = -np.inf  # an all-zero slice
    a[1, :, 2] = -np.inf
    for axis in (-1, 0, 1):
        for keepdims in (False, True):
            with np.errstate(divide="ignore"):
                ref = scipy_lse(a, axis=axis, keepdims=keepdims)
            np.testing.assert_allclose(logsumexp(a, axis=axis, keepdims=keepdims), ref,
                                       rtol=1e-13)
    assert logsumexp(np.array([1e308, 1e308])) == pytest.approx(1e308)
