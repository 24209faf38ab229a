"""Benchmark: a model that is not ISAC, smoothed by fgraph.core against hand-written numpy.

A 3-D constant-velocity target (state 6: position and velocity), two 3-D position sensors
stacked into one 6-D observation, sensor noise R different for every chain; 1000 chains ×
100 steps smoothed in one call of ``fgraph_models.lgssm.smooth`` (the declared graph and
forward–backward schedule, compiled by JAX, input checks on), against a hand-written
batched numpy Kalman filter + RTS smoother (stacked arrays, no Python loop over chains)
in the same run. Both must agree to 1e-8. Also printed: the compile time of this program
and of a 1000-step 4-D chain (first call minus steady state).

Run: ``nice python3 benchmarks/bench_smoother.py [--chains 1000] [--steps 100] [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph_models import lgssm


def problem(chains: int, steps: int, seed: int = 0):
    """The constant-velocity model with two 3-D sensors and per-chain noise."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    A = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    C = np.vstack([np.hstack([np.eye(3), np.zeros((3, 3))])] * 2)
    Q = 0.01 * np.eye(6)
    L = 0.3 * rng.standard_normal((chains, 6, 6))
    R = L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(6)  # per chain, SPD
    m0, P0 = np.zeros(6), np.eye(6)
    y = rng.standard_normal((chains, steps, 6))
    return y, A, C, Q, R, m0, P0


def numpy_smoother(y, A, C, Q, R, m0, P0):
    """Batched Kalman filter + RTS smoother over chains (numpy, Cholesky-free solves)."""
    n, N, _ = y.shape
    d = A.shape[0]
    mf = np.empty((n, N, d))
    Pf = np.empty((n, N, d, d))
    m = np.broadcast_to(m0, (n, d))
    P = np.broadcast_to(P0, (n, d, d))
    for t in range(N):
        if t > 0:
            m = m @ A.T
            P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = np.linalg.solve(S, C @ P).swapaxes(-1, -2)  # P Cᵀ S⁻¹ (S symmetric)
        m = m + (K @ (y[:, t] - m @ C.T)[..., None])[..., 0]
        P = P - K @ C @ P
        P = 0.5 * (P + P.swapaxes(-1, -2))
        mf[:, t], Pf[:, t] = m, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(N - 2, -1, -1):
        Pp = A @ Pf[:, t] @ A.T + Q
        G = np.linalg.solve(Pp, A @ Pf[:, t]).swapaxes(-1, -2)  # Pf Aᵀ Pp⁻¹
        ms[:, t] = mf[:, t] + (G @ (ms[:, t + 1] - mf[:, t] @ A.T)[..., None])[..., 0]
        Ps[:, t] = Pf[:, t] + G @ (Ps[:, t + 1] - Pp) @ G.swapaxes(-1, -2)
    return ms, Ps


def interleaved(fns, repeats: int) -> list[float]:
    """Best-of-``repeats`` times, the functions run alternately (shared-machine load hits
    them alike)."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def first_call(fn) -> tuple[float, float]:
    """(first call, steady state) seconds: the difference is the compile time."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    fn()
    return first, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--chains", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--long", type=int, default=1000, help="steps of the compile-time chain")
    args = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.python_version()}")
    y, A, C, Q, R, m0, P0 = problem(args.chains, args.steps)

    def ours():
        return lgssm.smooth(y, A, C, Q, R, m0, P0)

    def theirs():
        return numpy_smoother(y, A, C, Q, R, m0, P0)

    first, steady = first_call(ours)
    print(f"compile ({args.chains} chains x {args.steps} steps, state 6, obs 6): "
          f"{first - steady:.1f} s (first call {first:.1f} s)")
    (m, P), (mr, Pr) = ours(), theirs()
    err = max(np.abs(m - mr).max(), np.abs(P - Pr).max())
    print(f"max |fgraph - numpy| over means and covariances: {err:.2e}")
    assert err < 1e-8, err
    t_ours, t_np = interleaved([ours, theirs], args.repeats)
    print(f"fgraph.core smooth: {1e3 * t_ours:.1f} ms, batched numpy: {1e3 * t_np:.1f} ms, "
          f"ratio {t_ours / t_np:.2f}x (target <= 0.5x)")

    rng = np.random.default_rng(1)
    d = 4
    A4 = np.block([[np.eye(2), 0.1 * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    C4 = np.hstack([np.eye(2), np.zeros((2, 2))])
    y4 = rng.standard_normal((args.long, 2))
    first, steady = first_call(lambda: lgssm.smooth(y4, A4, C4, 0.01 * np.eye(d),
                                                    0.5 * np.eye(2), np.zeros(d), np.eye(d)))
    print(f"compile, {args.long}-step 4-D chain: {first - steady:.1f} s "
          f"(steady state {1e3 * steady:.1f} ms)")


if __name__ == "__main__":
    main()
