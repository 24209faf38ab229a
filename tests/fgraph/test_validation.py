"""Input checks: each bad input gives a ValueError naming the thing and what is wrong."""

import numpy as np
import pytest
from hypothesis import given, settings

from fgraph.validation import (
    check_covariance,
    check_finite,
    check_precision,
    check_shape,
    check_symmetric,
)
from tests.fgraph.strategies import random_psd, random_spd, spd_matrices


def test_check_finite_passes_and_returns_float64():
    out = check_finite([1, 2, 3], "x")
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])


@pytest.mark.parametrize("bad, kind", [(np.nan, "NaN"), (np.inf, "an infinite value")])
def test_check_finite_names_variable_kind_and_index(bad, kind):
    x = np.zeros((2, 3))
    x[1, 2] = bad
    with pytest.raises(ValueError, match=rf"s_0 mean: contains {kind}.*\(1, 2\)"):
        check_finite(x, "s_0 mean")


def test_check_finite_rejects_non_numeric():
    with pytest.raises(ValueError, match="label: cannot be read"):
        check_finite(["a", "b"], "label")


def test_check_shape_binds_symbols():
    assert check_shape(np.zeros((5, 3, 3)), (..., "d", "d"), "P") == {"d": 3}
    assert check_shape(np.zeros((3, 3)), "(..., d, d)", "P") == {"d": 3}
    assert check_shape(np.zeros((4, 2)), ("n", 2), "y") == {"n": 4}
    assert check_shape(np.zeros(3), (..., "d"), "m", {"d": 3}) == {"d": 3}


@pytest.mark.parametrize(
    "shape, pattern, sizes, match",
    [
        ((3, 4), (..., "d", "d"), None, r"P: expected shape \(\.\.\., d, d\) with d=3"),
        ((3,), (..., "d", "d"), None, r"P: expected shape .*need at least 2"),
        ((2, 3, 3), ("d", "d"), None, r"P: expected shape \(d, d\), got \(2, 3, 3\)"),
        ((3, 3), (..., 2, 2), None, r"P: expected shape .*not 2"),
        ((4, 4), (..., "d", "d"), {"d": 3}, r"P: expected shape .*d=3"),
    ],
)
def test_check_shape_errors_name_variable(shape, pattern, sizes, match):
    with pytest.raises(ValueError, match=match):
        check_shape(np.zeros(shape), pattern, "P", sizes)


def test_check_covariance_accepts_spd_singular_and_huge():
    rng = np.random.default_rng(0)
    check_covariance(random_spd(rng, 4, (3,)), "P")
    check_covariance(random_psd(rng, 4, 2, (3,)), "P")  # singular allowed by default
    check_covariance(np.diag([1e8, 1e8, 1e-3]), "diffuse prior")  # paper's sigma^2 = 1e8
    check_covariance(np.zeros((2, 2)), "point mass")


def test_check_covariance_nan_names_and_locates():
    P = np.stack([np.eye(2)] * 3)
    P[2, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"R_goal: contains NaN at index \(2, 0, 1\)"):
        check_covariance(P, "R_goal")


def test_check_covariance_non_symmetric_names_batch_index():
    P = np.stack([np.eye(2)] * 3)
    P[1, 0, 1] = 0.5
    with pytest.raises(ValueError, match=r"Q: not symmetric at batch index \(1,\)"):
        check_covariance(P, "Q")


def test_check_covariance_not_psd_names_batch_and_eigenvalue():
    P = np.stack([np.eye(2), np.diag([1.0, -1e-3])])
    with pytest.raises(
        ValueError, match=r"obs: covariance is not positive semi-definite at batch index \(1,\)"
    ):
        check_covariance(P, "obs")


def test_check_covariance_singular_rejected_when_required():
    with pytest.raises(ValueError, match=r"P0: covariance is not positive definite"):
        check_covariance(np.diag([1.0, 0.0]), "P0", allow_singular=False)
    check_covariance(np.diag([1.0, 1e-3]), "P0", allow_singular=False)


def test_check_covariance_not_square():
    with pytest.raises(ValueError, match=r"P: expected a square matrix"):
        check_covariance(np.zeros((2, 3)), "P")


def test_check_precision_allows_zero_but_not_negative():
    check_precision(np.zeros((3, 3)), "diffuse")
    with pytest.raises(ValueError, match=r"lam: precision is not positive semi-definite"):
        check_precision(np.diag([1.0, -0.5]), "lam")


def test_check_symmetric_is_scale_invariant():
    M = 1e8 * np.array([[1.0, 0.3], [0.3 + 1e-12, 2.0]])
    check_symmetric(M, "big")  # relative asymmetry 1e-12
    with pytest.raises(ValueError, match="small: not symmetric"):
        check_symmetric(np.array([[1.0, 0.3], [0.3 + 1e-6, 2.0]]), "small")


@settings(max_examples=30, deadline=None)
@given(spd_matrices())
def test_random_spd_matrices_pass_the_strict_check(M):
    check_covariance(M, "P", allow_singular=False)
