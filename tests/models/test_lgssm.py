"""LGSSM filter/smoother on the declared graph vs a plain Kalman filter and a joint solve."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgraph_models import lgssm
from tests.fgraph.strategies import random_spd


def problem(rng, N=8, d=3, dy=2, du=None):
    A = np.eye(d) + 0.2 * rng.standard_normal((d, d))
    C = rng.standard_normal((dy, d))
    Q, R, P0 = random_spd(rng, d) * 0.3, random_spd(rng, dy), random_spd(rng, d)
    m0 = rng.standard_normal(d)
    y = rng.standard_normal((N, dy))
    if du is None:
        return y, A, C, Q, R, m0, P0
    B = rng.standard_normal((d, du))
    u = rng.standard_normal((N - 1, du))
    return y, A, C, Q, R, m0, P0, B, u


def plain_kalman(y, A, C, Q, R, m0, P0, B=None, u=None):
    m, P, out_m, out_P = m0, P0, [], []
    for t in range(len(y)):
        if t > 0:
            m = A @ m + (B @ u[t - 1] if B is not None else 0.0)
            P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        m, P = m + K @ (y[t] - C @ m), (np.eye(len(m)) - K @ C) @ P
        out_m.append(m)
        out_P.append(P)
    return np.array(out_m), np.array(out_P)


def joint_posterior(y, A, C, Q, R, m0, P0, B=None, u=None):
    """Direct solve: the joint precision of x_0..x_{N-1} given all y, inverted densely."""
    N, d = len(y), len(m0)
    J = np.zeros((N * d, N * d))
    h = np.zeros(N * d)
    Qi, Ri, P0i = np.linalg.inv(Q), np.linalg.inv(R), np.linalg.inv(P0)
    J[:d, :d] += P0i
    h[:d] += P0i @ m0
    for t in range(N):
        s = slice(t * d, (t + 1) * d)
        J[s, s] += C.T @ Ri @ C
        h[s] += C.T @ Ri @ y[t]
        if t < N - 1:
            n = slice((t + 1) * d, (t + 2) * d)
            b = B @ u[t] if B is not None else np.zeros(d)
            J[s, s] += A.T @ Qi @ A
            J[n, n] += Qi
            J[s, n] -= A.T @ Qi
            J[n, s] -= Qi @ A
            h[s] -= A.T @ Qi @ b
            h[n] += Qi @ b
    cov = np.linalg.inv(J)
    mean = cov @ h
    covs = np.array([cov[t * d:(t + 1) * d, t * d:(t + 1) * d] for t in range(N)])
    return mean.reshape(N, d), covs


@pytest.mark.parametrize("du", [None, 2])
def test_filter_matches_a_plain_kalman_filter(du):
    args = problem(np.random.default_rng(0), du=du)
    m, P = lgssm.filter(*args)
    m_ref, P_ref = plain_kalman(*args)
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("du", [None, 1])
def test_smoother_matches_the_joint_gaussian_solve(du):
    args = problem(np.random.default_rng(1), N=10, du=du)
    m, P = lgssm.smooth(*args)
    m_ref, P_ref = joint_posterior(*args)
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-9)
    # the last smoothed step is the last filtered step
    mf, _Pf = lgssm.filter(*args)
    np.testing.assert_allclose(m[-1], mf[-1], atol=1e-12)


def test_first_filter_output_is_conditioned_on_y0():
    y, A, C, Q, R, m0, P0 = problem(np.random.default_rng(2), N=1)
    m, _P = lgssm.filter(y, A, C, Q, R, m0, P0)
    K = P0 @ C.T @ np.linalg.inv(C @ P0 @ C.T + R)
    np.testing.assert_allclose(m[0], m0 + K @ (y[0] - C @ m0), atol=1e-12)


def test_batched_chains_equal_looped_chains():
    rng = np.random.default_rng(3)
    _y, A, C, Q, R, m0, P0, B, _u = problem(rng, N=6, du=2)
    yb = rng.standard_normal((4, 6, 2))
    ub = rng.standard_normal((4, 5, 2))
    for fn in (lgssm.filter, lgssm.smooth):
        mb, Pb = fn(yb, A, C, Q, R, m0, P0, B, ub)
        assert mb.shape == (4, 6, 3) and Pb.shape == (6, 3, 3)  # covariances are shared
        for i in range(4):
            mi, Pi = fn(yb[i], A, C, Q, R, m0, P0, B, ub[i])
            np.testing.assert_allclose(mb[i], mi, rtol=0, atol=1e-12)
            np.testing.assert_allclose(Pb, Pi, rtol=0, atol=1e-12)


def test_bad_input_names_the_argument():
    y, A, C, Q, R, m0, P0 = problem(np.random.default_rng(4))
    with pytest.raises(ValueError, match=r"lgssm: C \(dy, d\)"):
        lgssm.smooth(y, A, C[:, :2], Q, R, m0, P0)
    with pytest.raises(ValueError, match=r"lgssm: Q.*positive semi-definite"):
        lgssm.smooth(y, A, C, -Q, R, m0, P0)
    bad = y.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"lgssm: y.*NaN at index \(3, 1\)"):
        lgssm.filter(bad, A, C, Q, R, m0, P0)
    with pytest.raises(ValueError, match=r"lgssm: give both B and u"):
        lgssm.filter(y, A, C, Q, R, m0, P0, B=np.eye(3))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(1, 6), d=st.integers(1, 3),
       dy=st.integers(1, 2))
def test_property_smoother_equals_the_joint_solve(seed, N, d, dy):
    args = problem(np.random.default_rng(seed), N=N, d=d, dy=dy)
    m, P = lgssm.smooth(*args)
    m_ref, P_ref = joint_posterior(*args)
    scale = 1 + np.abs(m_ref).max()
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-8 * (1 + np.abs(P_ref).max()))
