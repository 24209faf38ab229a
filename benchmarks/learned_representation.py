"""Compare F_loc input representations and k-conditioning by held-out position RMSE per k.

Trains Stage 1 (backbone + position head, MSE, all k) of each variant on the same ``stage1``
split with the same seed, epochs and batch size, then reports the position RMSE per k on the
``test`` split (fresh noise, seed 1234). Variants: the raw (real, imag) planes, the angle–delay
map (default), and the angle–delay map with a k input plane. Prints a markdown table.

    PYTHONPATH=. nice python3 benchmarks/learned_representation.py --data data/dev --epochs 6
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fgraph_models.isac.learning.data import load_split, noise_variance
from fgraph_models.isac.learning.training import (
    TrainConfig,
    _prepare,
    _stage1,
    build_localizer,
    frozen_outputs,
)

VARIANTS = {
    "angle_delay (shared backbone)": dict(representation="angle_delay"),
    "angle_delay + k plane": dict(representation="angle_delay", k_channel=True),
    "raw planes (shared backbone)": dict(representation="raw"),
    "angle_delay, 5 ns grid": dict(representation="angle_delay", delay_oversampling=2),
    "angle_delay + per-k batch norm": dict(representation="angle_delay", per_k_norm=True),
    "angle_delay + Hann taper": dict(representation="angle_delay", window="hann"),
    "angle_delay, 5 ns grid, triangle-smoothed power": dict(representation="angle_delay",
                                                           delay_smoothing="triangle"),
    "angle_delay, 5 ns grid, binomial5-smoothed power": dict(representation="angle_delay",
                                                            delay_smoothing="binomial5"),
    "angle_delay + Hann + k plane": dict(representation="angle_delay", window="hann",
                                         k_channel=True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--width", type=int, default=16)
    parser.add_argument("--limit", type=int, default=None, help="use the first N stage-1 samples")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS))
    parser.add_argument("--threads", type=int, default=2, help="torch threads (1 on a busy host)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    stage1 = load_split(args.data, "stage1", limit=args.limit)
    test = load_split(args.data, "test")
    noise_var = noise_variance(args.data)
    rows = []
    for name in args.variants:
        config = TrainConfig.preset("quick", epochs=args.epochs, width=args.width,
                                    num_threads=args.threads, **VARIANTS[name])
        torch.manual_seed(config.seed)
        with tempfile.TemporaryDirectory() as tmp:
            run = _prepare(Path(args.data), Path(tmp), config, stage1)
            model = build_localizer(config, run.features)
            start = time.perf_counter()
            torch.set_num_threads(args.threads)
            _stage1(run, model, stage1)
            seconds = time.perf_counter() - start
            rng = np.random.default_rng(1234)
            rmse = []
            for k in config.k_values:
                run.rng = rng
                _, pred = frozen_outputs(run, model, test.cfr, k)
                pos = pred.numpy() * run.scale + run.centre
                rmse.append(float(np.sqrt(np.mean(np.sum((pos - test.positions) ** 2, 1)))))
        rows.append((name, rmse, seconds))
        print(f"{name}: {' '.join(f'{r:.2f}' for r in rmse)} ({seconds:.0f} s)", flush=True)
    ks = TrainConfig().k_values
    print(f"\nStage-1 test RMSE (m), {len(stage1)} training positions, {args.epochs} epochs, "
          f"ResNet-18 width {args.width}, noise var {noise_var:.3g}\n")
    print("| variant | " + " | ".join(f"k={k}" for k in ks) + " | train s |")
    print("|---|" + "---|" * (len(ks) + 1))
    for name, rmse, seconds in rows:
        print(f"| {name} | " + " | ".join(f"{r:.2f}" for r in rmse) + f" | {seconds:.0f} |")


if __name__ == "__main__":
    main()
