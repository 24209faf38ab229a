"""How sure is a change of F_loc's position RMSE from one k to the next? A bootstrap over the
held-out test positions.

Predicts the test split at every k of ``--ks`` with one seeded noise draw (the same positions
and the same draw for every k, so the comparison is paired), then resamples positions with
replacement and prints, for each consecutive pair of k, the RMSE change, its 95 % bootstrap
interval and the median error at both k.

    PYTHONPATH=. python3 benchmarks/rmse_by_k_bootstrap.py \\
        --models runs/quick/stages/training/*/models --data runs/quick/stages/dataset/*
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

from fgraph_models.isac.learning.callbacks import load_localizer
from fgraph_models.isac.learning.data import add_noise, load_split, noise_variance


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", required=True, help="folder written by `isac train`")
    parser.add_argument("--data", required=True, help="dataset folder (holds channels.h5)")
    parser.add_argument("--ks", default="250,300,350,400", help="comma-separated k values")
    parser.add_argument("--seed", type=int, default=1234, help="seed of the noise draw")
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    ks = [int(v) for v in args.ks.split(",")]
    loc = load_localizer(args.models)
    test = load_split(args.data, "test")
    noisy = add_noise(test.cfr, noise_variance(args.data), np.random.default_rng(args.seed))
    sq_err = {}
    for k in ks:
        positions, _ = loc.predict(noisy, np.full(len(test.positions), k))
        sq_err[k] = ((positions - test.positions) ** 2).sum(-1)
    n = len(test.positions)
    idx = np.random.default_rng(0).integers(0, n, (args.resamples, n))
    print(f"{n} test positions, noise seed {args.seed}, {args.resamples} bootstrap resamples")
    for a, b in itertools.pairwise(ks):
        change = np.sqrt(sq_err[b].mean() / sq_err[a].mean()) - 1
        boot = np.sqrt(sq_err[b][idx].mean(1) / sq_err[a][idx].mean(1)) - 1
        lo, hi = np.quantile(boot, [0.025, 0.975])
        rmse_a, rmse_b = np.sqrt(sq_err[a].mean()), np.sqrt(sq_err[b].mean())
        print(f"k {a} -> {b}: RMSE {rmse_a:.3f} -> {rmse_b:.3f} m ({change:+.1%}, 95 % "
              f"interval [{lo:+.1%}, {hi:+.1%}]); median error "
              f"{np.median(np.sqrt(sq_err[a])):.3f} -> {np.median(np.sqrt(sq_err[b])):.3f} m")


if __name__ == "__main__":
    main()
