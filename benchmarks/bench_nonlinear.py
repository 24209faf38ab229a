"""Benchmark: range-bearing filtering on fgraph.core against batched numpy and filterpy.

Many targets × many steps of the constant-velocity, range-and-bearing model of
``fgraph_models.range_bearing``, filtered in one batched call by the extended (``linearize``)
and unscented Kalman filters compiled by fgraph.core, beside (a) a hand-written batched
numpy EKF (stacked arrays, one Python loop over time, none over targets) in the same run,
and (b) filterpy 2.0's ExtendedKalmanFilter run in a Python loop over ``--filterpy``
targets, compared per target-step. The EKF must agree with the numpy EKF to 1e-8.
Steady state after one warm-up (compile time printed separately); medians of ``--repeats``.

Run: ``nice python3 benchmarks/bench_nonlinear.py [--targets 1000] [--steps 1000]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph_models import range_bearing as rb

M0 = np.array([0.5, -0.3, 5.5, 0.3])
P0 = np.diag([1.0, 1.0, 0.5, 0.5])
R = np.diag([0.5 ** 2, 0.02 ** 2])


def numpy_ekf(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched EKF: ``Y (n, N, 2)`` -> means ``(n, N, 4)``, covariances ``(n, N, 4, 4)``."""
    F, Q = rb.cv_model()
    n, N, _ = Y.shape
    s = np.asarray(rb.BASE_STATION)
    m = np.broadcast_to(M0, (n, 4)).copy()
    P = np.broadcast_to(P0, (n, 4, 4)).copy()
    ms, Ps = np.empty((n, N, 4)), np.empty((n, N, 4, 4))
    for t in range(N):
        if t:
            m = m @ F.T
            P = F @ P @ F.T + Q
        d = m[:, :2] - s
        r2 = np.einsum("bi,bi->b", d, d)
        r = np.sqrt(r2)
        h = np.stack([r, np.arctan2(d[:, 1], d[:, 0])], -1)
        H = np.zeros((n, 2, 4))
        H[:, 0, 0], H[:, 0, 1] = d[:, 0] / r, d[:, 1] / r
        H[:, 1, 0], H[:, 1, 1] = -d[:, 1] / r2, d[:, 0] / r2
        PHt = P @ H.transpose(0, 2, 1)
        S = H @ PHt + R
        K = np.linalg.solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)
        res = Y[:, t] - h
        res[:, 1] = np.pi - np.mod(np.pi - res[:, 1], 2 * np.pi)
        m = m + np.einsum("bij,bj->bi", K, res)
        P = P - K @ S @ K.transpose(0, 2, 1)
        P = 0.5 * (P + P.transpose(0, 2, 1))
        ms[:, t], Ps[:, t] = m, P
    return ms, Ps


def filterpy_ekf(Y: np.ndarray) -> np.ndarray:
    from filterpy.kalman import ExtendedKalmanFilter

    F, Q = rb.cv_model()
    s = np.asarray(rb.BASE_STATION)

    def hx(x):
        d = x[:2] - s
        return np.array([np.hypot(d[0], d[1]), np.arctan2(d[1], d[0])])

    def H(x):
        d = x[:2] - s
        r2 = d @ d
        r = np.sqrt(r2)
        return np.array([[d[0] / r, d[1] / r, 0, 0], [-d[1] / r2, d[0] / r2, 0, 0]])

    out = np.empty((*Y.shape[:2], 4))
    for i in range(Y.shape[0]):
        kf = ExtendedKalmanFilter(4, 2)
        kf.x, kf.P, kf.R, kf.F, kf.Q = M0.copy(), P0.copy(), R, F, Q
        for t in range(Y.shape[1]):
            if t:
                kf.predict()
            kf.update(Y[i, t], H, hx)
            out[i, t] = kf.x
    return out


def timed(fn, repeats: int) -> tuple[float, object]:
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--filterpy", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.python_version()}; "
          f"load {os.getloadavg()[0]:.1f}")
    _, Y = rb.simulate(a.steps, np.random.default_rng(0), R=R, batch=(a.targets,))
    results = {}
    for method in ("linearize", "unscented"):
        t0 = time.perf_counter()
        rb.filter(Y, M0, P0, R, method=method)
        first = time.perf_counter() - t0
        t, (m, P) = timed(lambda method=method: rb.filter(Y, M0, P0, R, method=method),
                          a.repeats)
        results[method] = (t, m, P)
        print(f"fgraph.core {method:9s}: {t:.3f} s steady, first call {first:.1f} s "
              f"(compile ≈ {first - t:.1f} s)")
    t_np, (m_np, P_np) = timed(lambda: numpy_ekf(Y), a.repeats)
    print(f"batched numpy EKF      : {t_np:.3f} s")
    _, m, P = results["linearize"]
    err = max(np.abs(m - m_np).max() / np.abs(m_np).max(),
              np.abs(np.broadcast_to(P, P_np.shape) - P_np).max() / np.abs(P_np).max())
    print(f"EKF vs numpy EKF: max relative difference {err:.1e}")
    assert err < 1e-8
    t_fp, m_fp = timed(lambda: filterpy_ekf(Y[:a.filterpy]), 1)
    per_fp = t_fp / (a.filterpy * a.steps)
    print(f"filterpy EKF, {a.filterpy} targets in a loop: {t_fp:.2f} s "
          f"({per_fp * 1e6:.1f} µs per target-step)")
    assert np.abs(m_fp - m[:a.filterpy]).max() < 1e-8 * np.abs(m_fp).max()
    for method in ("linearize", "unscented"):
        t = results[method][0]
        per = t / (a.targets * a.steps)
        print(f"{method:9s}: {t / t_np:.2f}x the batched numpy EKF's time; "
              f"{per * 1e6:.2f} µs per target-step, {per_fp / per:.0f}x filterpy's throughput")


if __name__ == "__main__":
    main()
