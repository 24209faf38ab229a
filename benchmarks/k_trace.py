"""The k trace of one closed-loop run on trained models: chosen k against F_loc's local error.

Runs one recorded closed-loop run (``--method``, ``--seed``, ``--n-steps``) with the ray-traced
sensor and the learned CKM of a finished training folder, measures F_loc's error at
``--points`` points of the reference line (traced once, ``--draws`` noise draws, at
``--error-k``) exactly as the pipeline's trajectory stage does, and prints the Spearman
correlation of the chosen k with that error, the k counts and a table by stretch of the street.
It reads the dataset and models folders only.

    PYTHONPATH=.dev:. python3 benchmarks/k_trace.py \\
        --models runs/quick/stages/training/*/models --data runs/quick/stages/dataset/* \\
        --n-steps 300 --points 61
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fgraph_models.isac.experiments.paper import run_trajectory
from fgraph_models.isac.experiments.pipeline.stages import k_trace_points
from fgraph_models.isac.learning.callbacks import load_ckm
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.sensors import make_sensor
from fgraph_models.isac.sensors.local_error import local_errors, rank_correlation


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--n-steps", type=int, default=300)
    parser.add_argument("--points", type=int, default=61)
    parser.add_argument("--draws", type=int, default=20)
    parser.add_argument("--error-k", type=int, default=200)
    parser.add_argument("--error-seed", type=int, default=4321)
    parser.add_argument("--method", default="aif")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    config = IsacConfig(n_steps=args.n_steps)
    sensor = make_sensor("raytraced", models_dir=args.models, data_dir=args.data,
                         threads=args.threads, k_values=config.subcarriers)
    ckm = load_ckm(args.models, k_values=config.subcarriers)
    t0 = time.perf_counter()
    result = run_trajectory(config, sensor, ckm, seed=args.seed, method=args.method)
    t1 = time.perf_counter()
    steps = k_trace_points(config.n_steps, args.points)
    desired = config.desired_positions(config.n_steps)[steps]
    err = local_errors(sensor, desired, args.error_k, args.draws,
                       np.random.default_rng(args.error_seed))
    t2 = time.perf_counter()
    k = result.k[0][steps - 1]
    rho = rank_correlation(k, err.rmse)
    print(f"{args.method} seed {args.seed}, N = {config.n_steps}: J = {result.costs['J'][0]:.2f} "
          f"({t1 - t0:.0f} s); local error at {len(steps)} points, {args.draws} draws, "
          f"k = {args.error_k} ({t2 - t1:.0f} s)")
    counts = {int(v): int((result.k[0] == v).sum()) for v in config.subcarriers}
    print("k counts over the run:", {v: n for v, n in counts.items() if n})
    print("Spearman rho(chosen k, local RMSE):", "undefined" if rho is None else f"{rho:+.3f}")
    print("| x (m) | mean chosen k | mean local RMSE (m) | mean |bias| (m) |")
    print("|---|---|---|---|")
    edges = np.linspace(desired[0, 0], desired[-1, 0], 7)
    which = np.clip(np.searchsorted(edges, desired[:, 0], side="right") - 1, 0, 5)
    for b in range(6):
        sel = which == b
        if sel.any():
            print(f"| {edges[b]:.1f} … {edges[b + 1]:.1f} | {k[sel].mean():.1f} | "
                  f"{err.rmse[sel].mean():.3f} | "
                  f"{np.linalg.norm(err.bias[sel], axis=1).mean():.3f} |")


if __name__ == "__main__":
    main()
