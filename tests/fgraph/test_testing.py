"""The user-facing harness must catch wrong rules, with messages that say where."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph.categorical import Categorical, Support
from fgraph.factors import DiscreteTransition, Factor, LinearGaussian, Rule
from fgraph.factors.linear_gaussian import to_input, to_output
from fgraph.gaussian import CanonicalGaussian, MomentGaussian
from fgraph.testing import assert_rule, check_rule_enumeration, check_rule_monte_carlo
from fgraph.variables import DiscreteVariable, GaussianVariable


class _OffByOneScale(LinearGaussian):
    """A deliberately wrong rule toward x: the precision is doubled."""

    def rules(self):
        rules = super().rules()

        def wrong(p, msg_y):
            good = to_input(0, p, msg_y)
            return CanonicalGaussian(good.eta, 2.0 * good.prec)

        rules["x1"] = Rule(wrong, ("y",))
        return rules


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
    assert_rule(f, "y", {"x": gx}, to_output(f.prepared, gx))


def test_monte_carlo_catches_a_wrong_rule_and_passes_the_right_one():
    y, x, A = _pair()
    gy = MomentGaussian(np.array([0.3, -0.2]), 0.5 * np.eye(2))
    good = LinearGaussian("lg", y, [x], [A], np.eye(2))
    report = check_rule_monte_carlo(good, "x", {"y": gy}, n_samples=100_000, seed=0)
    assert set(report) == {"mean", "second moment"}
    bad = _OffByOneScale("bad", y, [x], [A], np.eye(2))
    with pytest.raises(AssertionError, match=r"factor 'bad'.*rule toward 'x'.*SE > 5"):
        check_rule_monte_carlo(bad, "x", {"y": gy}, n_samples=100_000, seed=0)


class _Swapped(DiscreteTransition):
    def rules(self):
        def wrong(p, msg_x):
            return Categorical(p.support_y, msg_x.log_p[..., ::-1])

        return {**super().rules(), "y": Rule(wrong, ("x",))}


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
        return {"a": Rule(lambda p, m: m, ("b",))}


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
