"""Benchmark: 1000-step LGSSM smoothing (4-D state, 2-D observation) through fgraph.

Prints, on this machine, measured in the same run:

1. the generic graph + schedule smoother (``fgraph_models.lgssm.smooth``, compiled program cached)
   against a hand-written numpy Kalman filter + RTS smoother (target: at most 1.5x);
2. the same figure against RxInfer's published 91 ms (Julia, Apple M4 Max);
3. the throughput of batched smoothing of 1000 independent chains against the looped
   single-chain run (target: at least 20x per chain);
4. a planning schedule (the point-mass AIF model, horizon 10): time per plan, single and
   batched over 1000 agents.

Run: ``nice python3 benchmarks/bench_lgssm.py [--repeats 7] [--chains 1000]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph_models import lgssm, point_mass

RXINFER_MS = 91.0


def problem(N: int, seed: int, chains: int | None = None):
    """A tracked constant-velocity target: 4-D state, 2-D position observations."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q = 0.01 * np.eye(4)
    R = 0.5 * np.eye(2)
    m0, P0 = np.zeros(4), np.eye(4)
    shape = (N, 2) if chains is None else (chains, N, 2)
    y = rng.normal(size=shape)
    return y, A, C, Q, R, m0, P0


def numpy_kf_rts(y, A, C, Q, R, m0, P0):
    """Hand-written Kalman filter + RTS smoother (numpy, Cholesky solves)."""
    N, d = y.shape[0], A.shape[0]
    mf = np.empty((N, d))
    Pf = np.empty((N, d, d))
    mp = np.empty((N, d))
    Pp = np.empty((N, d, d))
    m, P = m0, P0
    I = np.eye(d)
    for t in range(N):
        if t > 0:
            m = A @ m
            P = A @ P @ A.T + Q
        mp[t], Pp[t] = m, P
        S = C @ P @ C.T + R
        PCt = P @ C.T
        K = np.linalg.solve(S, PCt.T).T
        m = m + K @ (y[t] - C @ m)
        P = (I - K @ C) @ P
        P = 0.5 * (P + P.T)
        mf[t], Pf[t] = m, P
    ms = np.empty_like(mf)
    Ps = np.empty_like(Pf)
    ms[-1], Ps[-1] = mf[-1], Pf[-1]
    for t in range(N - 2, -1, -1):
        G = np.linalg.solve(Pp[t + 1], A @ Pf[t]).T
        ms[t] = mf[t] + G @ (ms[t + 1] - mp[t + 1])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp[t + 1]) @ G.T
    return ms, Ps


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def interleaved(fns, repeats: int, paired: list | None = None) -> list[float]:
    """Best-of-``repeats`` times of several functions, run alternately so that load
    changes on a shared machine hit them alike. With ``paired`` (a list), the per-round
    times are appended to it (for the median of paired ratios)."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        row = []
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            row.append(time.perf_counter() - t0)
            best[i] = min(best[i], row[-1])
        if paired is not None:
            paired.append(row)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--chains", type=int, default=1000)
    ap.add_argument("--loop-chains", type=int, default=20,
                    help="chains smoothed one by one to measure the looped throughput")
    ap.add_argument("--repeats", type=int, default=25)
    args = ap.parse_args()
    N = args.steps
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, numpy {np.__version__}")

    y, A, C, Q, R, m0, P0 = problem(N, seed=0)
    ms_ref, Ps_ref = numpy_kf_rts(y, A, C, Q, R, m0, P0)
    t0 = time.perf_counter()
    ms, Ps = lgssm.smooth(y, A, C, Q, R, m0, P0)
    first = time.perf_counter() - t0
    err = max(np.abs(ms - ms_ref).max(), np.abs(Ps - Ps_ref).max())
    rounds: list = []
    t_np, t_fg = interleaved([lambda: numpy_kf_rts(y, A, C, Q, R, m0, P0),
                              lambda: lgssm.smooth(y, A, C, Q, R, m0, P0)], args.repeats, rounds)
    median_ratio = float(np.median([fg / npy for npy, fg in rounds]))
    print(f"[1] smoothing N={N}, 4-D state, 2-D obs (best of {args.repeats}):")
    print(f"    hand-written numpy KF + RTS : {t_np * 1e3:8.2f} ms")
    print(f"    fgraph graph + schedule     : {t_fg * 1e3:8.2f} ms  "
          f"(ratio of best times {t_fg / t_np:.2f}x, median of {len(rounds)} paired ratios "
          f"{median_ratio:.2f}x; target <= 1.5x)")
    print(f"    first call incl. graph build + compile {first * 1e3:.0f} ms (cached after); "
          f"max |diff| vs numpy {err:.1e}; load average {os.getloadavg()[0]:.1f}")
    print(f"[2] vs RxInfer's published {RXINFER_MS:.0f} ms (Julia, M4 Max): "
          f"{t_fg * 1e3:.2f} ms = {RXINFER_MS / (t_fg * 1e3):.2f}x faster")

    yb = problem(N, seed=1, chains=args.chains)[0]
    n_loop = min(args.loop_chains, args.chains)
    lgssm.smooth(yb, A, C, Q, R, m0, P0)  # warm-up: a new batch shape compiles once
    t_loop, t_batch = interleaved(
        [lambda: [lgssm.smooth(yb[i], A, C, Q, R, m0, P0) for i in range(n_loop)],
         lambda: lgssm.smooth(yb, A, C, Q, R, m0, P0)], max(1, args.repeats // 3))
    t_loop /= n_loop
    msb, _ = lgssm.smooth(yb, A, C, Q, R, m0, P0)
    loop_check = np.abs(msb[3] - lgssm.smooth(yb[3], A, C, Q, R, m0, P0)[0]).max()
    per_chain = t_batch / args.chains
    print(f"[3] {args.chains} chains: looped {t_loop * 1e3:.2f} ms/chain (over {n_loop} chains), "
          f"batched {t_batch * 1e3:.1f} ms total = {per_chain * 1e6:.1f} us/chain -> "
          f"{t_loop / per_chain:.0f}x throughput (target >= 20x; batched vs looped "
          f"max |diff| {loop_check:.1e})")
    T = 10
    n_steps = len(point_mass._program(T, point_mass.PointMassConfig()).schedule)
    mean, cov = np.array([0.0, 0.0]), 1e-4 * np.eye(2)
    means = np.random.default_rng(2).standard_normal((1000, 2))
    point_mass.plan(mean, cov, 1.0, T=T)  # warm-up: each batch shape compiles once
    point_mass.plan(means, cov, 1.0, T=T)
    t_one, t_many = interleaved([lambda: point_mass.plan(mean, cov, 1.0, T=T),
                                 lambda: point_mass.plan(means, cov, 1.0, T=T)], args.repeats)
    print(f"[4] point-mass AIF plan, T={T} ({n_steps} message/decision steps): "
          f"{t_one * 1e3:.3f} ms per plan; 1000 agents batched {t_many * 1e3:.2f} ms = "
          f"{t_many / 1000 * 1e6:.2f} us per agent")


if __name__ == "__main__":
    main()
