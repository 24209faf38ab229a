"""CategoricalPrior, DiscreteTransition and Evidence: closed forms, enumeration, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from fgraph.categorical import Categorical, Support
from fgraph.factors import CategoricalPrior, DiscreteTransition, Evidence
from fgraph.gaussian import MomentGaussian
from fgraph.testing import assert_rule, check_rule_enumeration, check_rule_monte_carlo
from fgraph.variables import DiscreteVariable, GaussianVariable


def _cpt(rng, n_in, n_out):
    T = rng.random((n_in, n_out)) + 0.1
    return np.log(T / T.sum(1, keepdims=True))


def test_categorical_prior_and_the_papers_sensing_prior():
    k = DiscreteVariable("k", Support((50, 100, 150)))
    assert_rule(CategoricalPrior("pk", k, np.log([0.2, 0.3, 0.5])), "k", {},
                Categorical(k.support, np.log([0.2, 0.3, 0.5])))
    alpha = 1e-4
    f = CategoricalPrior.gaussian("pk", k, 0.0, alpha)
    expected = -0.5 * alpha * np.array([50.0, 100.0, 150.0]) ** 2
    assert_rule(f, "k", {}, Categorical(k.support, expected - logsumexp(expected)))


def test_discrete_transition_closed_form_and_enumeration():
    rng = np.random.default_rng(0)
    x = DiscreteVariable("x", Support(("a", "b", "c")))
    y = DiscreteVariable("y", Support((0, 1)))
    logT = _cpt(rng, 3, 2)
    f = DiscreteTransition("T", y, x, logT)
    mx = Categorical(x.support, np.log([0.5, 0.3, 0.2]))
    my = Categorical(y.support, np.log([0.9, 0.1]))
    assert_rule(f, "y", {"x": mx}, Categorical(y.support, np.log(mx.probs() @ np.exp(logT))))
    assert_rule(f, "x", {"y": my}, Categorical(x.support, np.log(np.exp(logT) @ my.probs())))
    check_rule_enumeration(f, "y", {"x": mx})
    check_rule_enumeration(f, "x", {"y": my})
    check_rule_monte_carlo(f, "y", {"x": mx}, n_samples=50_000, seed=1)


def test_discrete_transition_batched_equals_looped_and_keeps_zeros():
    rng = np.random.default_rng(1)
    x, y = DiscreteVariable("x", Support(range(3))), DiscreteVariable("y", Support(range(3)))
    logT = _cpt(rng, 3, 3)
    logT[0, 2] = -np.inf
    logT[0] -= logsumexp(logT[0])
    f = DiscreteTransition("T", y, x, logT)
    mx = Categorical(x.support, rng.standard_normal((4, 3)))
    out = f.message("y", {"x": mx})
    for i in range(4):
        one = f.message("y", {"x": Categorical(x.support, mx.log_p[i])})
        np.testing.assert_allclose(out.log_p[i], one.log_p, rtol=0, atol=1e-12)
    point = f.message("y", {"x": Categorical(x.support, np.array([0.0, -np.inf, -np.inf]))})
    assert point.log_p[2] == -np.inf


def test_evidence_clamps_discrete_and_gaussian_variables():
    k = DiscreteVariable("k", Support((50, 100, 150)))
    msg = Evidence("k=", k, 100).message("k")
    np.testing.assert_array_equal(msg.log_p, [-np.inf, 0.0, -np.inf])
    batch = Evidence("k=", k, [150, 50]).message("k")
    np.testing.assert_array_equal(batch.mode(), [150, 50])
    x = GaussianVariable("x", 2)
    pm = Evidence("x=", x, [1.0, 2.0]).message("x")
    assert isinstance(pm, MomentGaussian)
    np.testing.assert_array_equal(pm.cov, np.zeros((2, 2)))


def test_bad_input_names_the_factor_and_variable():
    k = DiscreteVariable("k", Support((50, 100, 150)))
    with pytest.raises(ValueError, match=r"factor 'k_obs': value of 'k': unknown label.*75"):
        Evidence("k_obs", k, 75)
    x = GaussianVariable("pos", 2)
    with pytest.raises(ValueError, match=r"factor 'pos_obs': value of 'pos'.*NaN"):
        Evidence("pos_obs", x, [np.nan, 0.0])
    with pytest.raises(ValueError, match=r"factor 'pos_obs': value of 'pos'.*\(\.\.\., 2\)"):
        Evidence("pos_obs", x, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"factor 'pk': log_p of 'k'.*NaN"):
        CategoricalPrior("pk", k, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r"factor 'pk': log_p of 'k'"):
        CategoricalPrior("pk", k, [0.0, 0.0])
    y = DiscreteVariable("y", Support((0, 1)))
    with pytest.raises(ValueError, match=r"factor 'T'.*rows must sum to 1"):
        DiscreteTransition("T", y, k, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"factor 'T'.*log_table"):
        DiscreteTransition("T", y, k, np.log(np.full((2, 2), 0.5)))
