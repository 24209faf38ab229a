"""The user-facing harness must catch wrong rules, with messages that say where.

The wrong rules are registered in the core's rule table under families of their own (the
adapters of LinearGaussian and DiscreteTransition reused), as a user's factor would be.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgraph.categorical import Categorical, Support
from fgraph.core import messages as M
from fgraph.core.families import adapter, register
from fgraph.core.rules import rule
from fgraph.core.rules.gaussian import to_input
from fgraph.factors import DiscreteTransition, Factor, LinearGaussian, Rule
from fgraph.gaussian import MomentGaussian
from fgraph.testing import assert_rule, check_rule_enumeration, check_rule_monte_carlo
from fgraph.variables import DiscreteVariable, GaussianVariable


class _OffByOneScale(LinearGaussian):
    """A deliberately wrong rule toward x: the precision is doubled."""

    family = "TestOffByOneScale"


class _Swapped(DiscreteTransition):
    """A deliberately wrong rule toward y: the labels reversed."""

    family = "TestSwapped"


_y0, _x0 = GaussianVariable("y", 1), GaussianVariable("x", 1)
register("TestOffByOneScale", adapter(LinearGaussian("lg", _y0, [_x0], [[[1.0]]], [[1.0]])))
_d = DiscreteVariable("d", (0, 1))
register("TestSwapped", adapter(DiscreteTransition("T", _d, DiscreteVariable("e", (0, 1)),
                                                   np.log(np.full((2, 2), 0.5)))))


@rule("TestOffByOneScale", "x", M.Gaussian)
def _wrong_scale(p, y, *, i):
    good = to_input(p, y, i=i)
    return M.Canonical(good.eta, 2.0 * good.prec)


@rule("TestSwapped", "y", M.Discrete)
def _wrong_labels(p, x):
    return M.categorical_from_log(M.log_probs(x)[::-1])


def _pair():
    y, x = GaussianVariable("y", 2), GaussianVariable("x", 2)
    A = np.array([[1.0, 0.5], [0.0, 1.0]])
    return y, x, A


def test_assert_rule_reports_the_factor_edge_and_entry():
    y, x, A = _pair()
    f = LinearGaussian("lg", y, [x], [A], np.eye(2))
    gx = MomentGaussian(np.ones(2), np.eye(2))
    with pytest.raises(AssertionError, match=r"factor 'lg' \(LinearGaussian\), rule toward 'y' "
                                             r"\(mean\): max error"):
        assert_rule(f, "y", {"x": gx}, MomentGaussian(np.zeros(2), np.eye(2)))
    assert_rule(f, "y", {"x": gx}, MomentGaussian(A @ np.ones(2), A @ A.T + np.eye(2)))


def test_monte_carlo_catches_a_wrong_rule_and_passes_the_right_one():
    y, x, A = _pair()
    gy = MomentGaussian(np.array([0.3, -0.2]), 0.5 * np.eye(2))
    good = LinearGaussian("lg", y, [x], [A], np.eye(2))
    report = check_rule_monte_carlo(good, "x", {"y": gy}, n_samples=100_000, seed=0)
    assert set(report) == {"mean", "second moment"}
    bad = _OffByOneScale("bad", y, [x], [A], np.eye(2))
    with pytest.raises(AssertionError, match=r"factor 'bad'.*rule toward 'x'.*SE > 5"):
        check_rule_monte_carlo(bad, "x", {"y": gy}, n_samples=100_000, seed=0)


def test_enumeration_and_monte_carlo_catch_a_wrong_discrete_rule():
    x, y = DiscreteVariable("x", Support((0, 1))), DiscreteVariable("y", Support((0, 1)))
    T = np.log([[0.9, 0.1], [0.2, 0.8]])
    mx = Categorical(x.support, np.log([0.7, 0.3]))
    check_rule_enumeration(DiscreteTransition("T", y, x, T), "y", {"x": mx})
    with pytest.raises(AssertionError, match=r"factor 'T'.*toward 'y'.*normalised log_p"):
        check_rule_enumeration(_Swapped("T", y, x, T), "y", {"x": mx})
    with pytest.raises(AssertionError, match=r"probability of label"):
        check_rule_monte_carlo(_Swapped("T", y, x, T), "y", {"x": mx}, n_samples=20_000)


class _OneWay(Factor):
    family = "OneWay"

    def __init__(self, name, a, b):
        super().__init__(name, {"a": a, "b": b})

    def rules(self):
        return {"a": Rule(("b",))}


def test_missing_rule_lists_the_defined_ones():
    a, b = GaussianVariable("a", 1), GaussianVariable("b", 1)
    f = _OneWay("f", a, b)
    with pytest.raises(ValueError, match=r"factor 'f' \(OneWay\) defines no rule toward 'b'; "
                                         r"rules are defined toward \['a'\]"):
        f.message("b", {"a": MomentGaussian(np.zeros(1), np.eye(1))})


def test_quadrature_passes_a_right_rule_and_catches_a_wrong_one():
    from fgraph.testing import check_rule_quadrature

    y, x = GaussianVariable("y", 1), GaussianVariable("x", 1)
    A, S = np.array([[1.3]]), np.array([[0.7]])
    gy = MomentGaussian(np.array([0.4]), np.array([[0.5]]))
    pts = np.array([[-1.0], [0.0], [0.7], [2.0]])
    check_rule_quadrature(LinearGaussian("lg", y, [x], [A], S), "x", {"y": gy}, pts)
    with pytest.raises(AssertionError, match=r"factor 'bad'.*by quadrature"):
        check_rule_quadrature(_OffByOneScale("bad", y, [x], [A], S), "x", {"y": gy}, pts)
