"""EFE of every depth-3 policy (64) for 1000 agents of pymdp's T-maze, in one batched call:
fgraph.aif (pymdp 1.x's definition: info gain per modality, raw preferences, float64)
against pymdp 1.x's batched JAX ``Agent.infer_policies``, both jitted, in the same run.

    PYTHONPATH=. python3 benchmarks/bench_aif.py [--agents 1000] [--repeats 20]

Prints the median wall time of each (after a warm-up call), their ratio, and the largest
difference between the two EFEs (ours is minus pymdp's ``neg_efe``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from tmaze import tmaze_arrays

from fgraph.aif import all_policies
from fgraph.aif.pymdp import policy_evaluator


def _median_time(fn, repeats: int) -> float:
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    from pymdp.agent import Agent

    A, B, C, D = tmaze_arrays()
    N = args.agents
    policies = all_policies([4, 1], 3)  # 64
    rng = np.random.default_rng(0)
    q_cond = rng.dirichlet(np.ones(2), size=N)
    q_loc = rng.dirichlet(np.ones(4), size=N)
    qs = [jnp.asarray(q_loc), jnp.asarray(q_cond)]

    ours = policy_evaluator(A, B, C, policies, gamma=16.0)
    jax.block_until_ready(ours(qs))

    def batch(x):
        return jnp.broadcast_to(jnp.asarray(x), (N, *np.shape(x)))
    agent = Agent([batch(a) for a in A], [batch(b) for b in B], C=[batch(c) for c in C],
                  D=[batch(d) for d in D], policies=jnp.asarray(policies), gamma=16.0,
                  batch_size=N)
    peer = jax.jit(lambda q: agent.infer_policies(q))
    qs_peer = [q[:, None, :] for q in qs]  # (batch, time, s_f)

    t_ours = _median_time(lambda: ours(qs)[0].efe, args.repeats)
    t_peer = _median_time(lambda: peer(qs_peer)[1], args.repeats)
    G = np.asarray(ours(qs)[0].efe)
    neg = np.asarray(peer(qs_peer)[1])
    print(f"T-maze, {len(policies)} policies x {N} agents, float64, jax {jax.__version__}")
    print(f"fgraph.aif      : {t_ours * 1e3:8.2f} ms (median of {args.repeats})")
    print(f"pymdp 1.x Agent : {t_peer * 1e3:8.2f} ms")
    print(f"ratio ours/pymdp: {t_ours / t_peer:.2f}x;  max |G + neg_efe| = "
          f"{np.abs(G + neg).max():.2e}")


if __name__ == "__main__":
    main()
