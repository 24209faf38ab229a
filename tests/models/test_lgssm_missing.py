"""lgssm.filter/smooth(missing="skip"): NaN observations against a hand-written Kalman
filter / RTS smoother that skips a fully missing update and reduces a partial one to the
observed rows of C and R."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph_models import lgssm


def kalman_reduced(y, A, C, Q, R, m0, P0):
    N, d = y.shape[0], A.shape[0]
    mf, Pf = np.zeros((N, d)), np.zeros((N, d, d))
    m, P = m0, P0
    for t in range(N):
        if t > 0:
            m, P = A @ m, A @ P @ A.T + Q
        o = ~np.isnan(y[t])
        if o.any():
            Co, Ro = C[o], R[np.ix_(o, o)]
            S = Co @ P @ Co.T + Ro
            K = P @ Co.T @ np.linalg.inv(S)
            m = m + K @ (y[t, o] - Co @ m)
            P = P - K @ Co @ P
        mf[t], Pf[t] = m, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(N - 2, -1, -1):
        Pp = A @ Pf[t] @ A.T + Q
        G = Pf[t] @ A.T @ np.linalg.inv(Pp)
        ms[t] = mf[t] + G @ (ms[t + 1] - A @ mf[t])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp) @ G.T
    return mf, Pf, ms, Ps


def test_missing_observations_match_a_reduced_kalman_filter():
    rng = np.random.default_rng(8)
    N, d, dy = 6, 2, 2
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    C = np.array([[1.0, 0.0], [0.3, 1.0]])
    Q, R = 0.05 * np.eye(2), np.array([[0.4, 0.1], [0.1, 0.3]])
    m0, P0 = np.zeros(2), np.eye(2)
    y = rng.normal(size=(2, N, dy))
    y[0, 1, :] = np.nan  # a fully missing step
    y[0, 3, 0] = np.nan  # a partly missing one (correlated noise: the marginal matters)
    y[1, 4, 1] = np.nan
    fm, fP = lgssm.filter(y, A, C, Q, R, m0, P0, missing="skip")
    sm, sP = lgssm.smooth(y, A, C, Q, R, m0, P0, missing="skip")
    for b in range(2):
        mf, Pf, ms, Ps = kalman_reduced(y[b], A, C, Q, R, m0, P0)
        np.testing.assert_allclose(fm[b], mf, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.broadcast_to(fP, (2, N, d, d))[b], Pf, rtol=0, atol=1e-10)
        np.testing.assert_allclose(sm[b], ms, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.broadcast_to(sP, (2, N, d, d))[b], Ps, rtol=0, atol=1e-10)


def test_nan_is_refused_without_skip():
    y = np.zeros((3, 1))
    y[1] = np.nan
    with pytest.raises(ValueError, match=r"lgssm: y"):
        lgssm.filter(y, np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.zeros(1), np.eye(1))
