"""Benchmark: 1000-step 4-D LGSSM smoothing with covariances, fgraph against GTSAM 4.3.

The model of ``bench_lgssm.py`` (a tracked constant-velocity target: 4-D state, 2-D position
observations, one chain). Both sides return every state's smoothed mean and covariance:

- **GTSAM** (C++ with Python bindings, the ``benchmark`` extra): the linear factor graph
  (a ``JacobianFactor`` per prior, transition and observation, Gaussian noise models from
  the covariances) is built outside the timer; inside it, ``GaussianFactorGraph.optimize``
  (elimination and back-substitution: the means), ``Marginals`` on the graph and the
  solution (its Bayes tree) and ``marginalCovariance`` of every state.
- **fgraph**: ``fgraph_models.lgssm.smooth`` (the declared graph and forward–backward
  schedule compiled by fgraph.core, input checks on), steady state after one warm-up call;
  the compile time (first call minus steady state) is printed separately.

The two sides' means and covariances are compared (max absolute difference printed, must be
below 1e-8). Timings are the best of ``--repeats`` rounds, the two sides run alternately so
that load on a shared machine hits both alike; the ratio is fgraph / GTSAM (target <= 1.0x).

Run: ``nice python3 benchmarks/bench_gtsam.py [--steps 1000] [--repeats 25]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from importlib.metadata import version

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph_models import lgssm


def problem(N: int, seed: int = 0):
    """The constant-velocity target of ``bench_lgssm.py``: 4-D state, 2-D observations."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q = 0.01 * np.eye(4)
    R = 0.5 * np.eye(2)
    m0, P0 = np.zeros(4), np.eye(4)
    return rng.normal(size=(N, 2)), A, C, Q, R, m0, P0


def gtsam_graph(y, A, C, Q, R, m0, P0):
    """The chain as a GTSAM linear factor graph: ``(graph, keys)``."""
    import gtsam

    N, d = y.shape[0], A.shape[0]
    keys = list(range(N))
    g = gtsam.GaussianFactorGraph()
    cov = gtsam.noiseModel.Gaussian.Covariance
    g.add(gtsam.JacobianFactor(keys[0], np.eye(d), m0, cov(P0)))
    noise_R, noise_Q = cov(R), cov(Q)
    for t in range(N):
        g.add(gtsam.JacobianFactor(keys[t], C, y[t], noise_R))
        if t + 1 < N:  # x_{t+1} - A x_t = q_t
            g.add(gtsam.JacobianFactor(keys[t], -A, keys[t + 1], np.eye(d), np.zeros(d),
                                       noise_Q))
    return g, keys


def gtsam_smooth(graph, keys) -> tuple[np.ndarray, np.ndarray]:
    """Means (elimination) and every state's marginal covariance (Marginals)."""
    import gtsam

    sol = graph.optimize()
    marginals = gtsam.Marginals(graph, sol)
    means = np.stack([sol.at(k) for k in keys])
    covs = np.stack([marginals.marginalCovariance(k) for k in keys])
    return means, covs


def interleaved(fns, repeats: int) -> list[float]:
    """Best-of-``repeats`` times, the functions run alternately."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=25)
    args = ap.parse_args()
    import gtsam

    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"gtsam {version('gtsam')}, jax {version('jax')}, "
          f"load average {os.getloadavg()[0]:.1f}")
    y, A, C, Q, R, m0, P0 = problem(args.steps)

    def ours():
        return lgssm.smooth(y, A, C, Q, R, m0, P0)

    t0 = time.perf_counter()
    ours()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours()
    steady = time.perf_counter() - t0
    print(f"fgraph compile ({args.steps}-step 4-D chain, smoothing with covariances): "
          f"{first - steady:.2f} s (first call {first:.2f} s)")

    graph, keys = gtsam_graph(y, A, C, Q, R, m0, P0)
    (m, P), (mg, Pg) = ours(), gtsam_smooth(graph, keys)
    err_m, err_P = np.abs(m - mg).max(), np.abs(P - Pg).max()
    print(f"max |fgraph - GTSAM|: means {err_m:.2e}, covariances {err_P:.2e}")
    assert max(err_m, err_P) < 1e-8, (err_m, err_P)

    sol = graph.optimize()
    marginals = gtsam.Marginals(graph, sol)
    t_ours, t_gtsam, t_opt, t_marg, t_covs = interleaved(
        [ours, lambda: gtsam_smooth(graph, keys), graph.optimize,
         lambda: gtsam.Marginals(graph, sol),
         lambda: [marginals.marginalCovariance(k) for k in keys]], args.repeats)
    print(f"GTSAM optimize + Marginals (all {args.steps} covariances): {1e3 * t_gtsam:.2f} ms "
          f"(of which, timed alone: optimize {1e3 * t_opt:.2f} ms, Marginals {1e3 * t_marg:.2f} "
          f"ms, the {args.steps} marginalCovariance calls {1e3 * t_covs:.2f} ms)")
    print(f"fgraph lgssm.smooth (means + covariances):        {1e3 * t_ours:.2f} ms")
    print(f"ratio fgraph / GTSAM: {t_ours / t_gtsam:.2f}x (target <= 1.0x; best of "
          f"{args.repeats}, alternated)")


if __name__ == "__main__":
    main()
