"""The fused interpreter's branch-free log (fgraph.fusion_vm.log_positive, fdlibm's algorithm)
against libm's ``math.log``: within 1 ulp over the whole positive range, subnormals included,
and exact at the powers of two and at 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgraph import _numba
from fgraph.fusion_vm import log_positive

pytestmark = pytest.mark.skipif(not _numba.AVAILABLE, reason="numba is not installed")


def _logs(x: np.ndarray) -> np.ndarray:
    from numba import njit

    @njit
    def many(x):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = log_positive(x[i])
        return out

    return many(x)


def _ulps(x: np.ndarray) -> np.ndarray:
    ours = _logs(x)
    ref = np.array([math.log(v) for v in x])
    return np.abs(ours - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))


@pytest.mark.parametrize("sample", ["whole range", "near 1", "mantissas", "subnormal"])
def test_within_one_ulp_of_libm(sample):
    rng = np.random.default_rng(7)
    x = {"whole range": np.exp(rng.uniform(-708, 709, 200_000)),
         "near 1": 1.0 + rng.uniform(-1e-5, 1e-5, 100_000),
         "mantissas": rng.uniform(0.5, 2.0, 200_000),
         "subnormal": rng.uniform(1e-3, 1.0, 50_000) * np.finfo(float).tiny}[sample]
    assert _ulps(x).max() <= 1.0


def test_exact_values():
    x = np.array([1.0, 2.0, 0.5, 2.0**-1074, 2.0**-1022, 2.0**1023, np.finfo(float).max,
                  np.nextafter(1.0, 2.0), np.nextafter(1.0, 0.0)])
    np.testing.assert_array_equal(_logs(x), [math.log(v) for v in x])
