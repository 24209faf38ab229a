"""F_loc along the reference line: per-position bias against the reported spread, per k.

Traces the channel at ``--positions`` points of the reference line y = 0, x ∈ [x_min, x_max]
(the street the closed loop drives along), draws ``--draws`` independent noise realisations
per point and k, and prints per k: the RMSE, the RMS of the per-point *bias* (the error's mean
over the noise draws — what a Kalman filter cannot average out over consecutive steps, since
the channel there stays the same), the RMS of the noise-driven spread around it, the mean
variance F_loc reports, and the share of points whose bias exceeds twice the reported σ on an
axis. It also prints the stretches of x where the k = 200 bias is largest.

    PYTHONPATH=. python3 benchmarks/reference_line_errors.py \\
        --models runs/quick/stages/training/*/models --data runs/quick/stages/dataset/*
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from fgraph_models.isac.learning.callbacks import load_localizer
from fgraph_models.isac.radio.channels import NoiseModel, add_noise, trace_cfr
from fgraph_models.isac.radio.dataset import scene_config_from_metadata
from fgraph_models.isac.radio.scene import StreetCanyon, set_rt_threads


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", required=True, help="folder written by `isac train`")
    parser.add_argument("--data", required=True, help="dataset folder (solver settings)")
    parser.add_argument("--positions", type=int, default=201)
    parser.add_argument("--x-range", default="-50,50", help="x_min,x_max of the line (m)")
    parser.add_argument("--draws", type=int, default=20, help="noise draws per point and k")
    parser.add_argument("--ks", default="100,200,250,300,400")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="LLVM and torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    set_rt_threads(args.threads)
    x0, x1 = (float(v) for v in args.x_range.split(","))
    line = np.stack([np.linspace(x0, x1, args.positions), np.zeros(args.positions)], -1)
    canyon = StreetCanyon(scene_config_from_metadata(args.data))
    cfr = trace_cfr(canyon, line)
    loc = load_localizer(args.models)
    rng = np.random.default_rng(args.seed)
    noise = NoiseModel()
    n, d = args.positions, args.draws
    print(f"{n} points on y = 0, x in [{x0:g}, {x1:g}] m; {d} noise draws per point and k")
    print("| k | RMSE (m) | RMS bias (m) | RMS spread (m) | mean reported σ (m) | "
          "bias > 2σ on an axis |")
    print("|---|---|---|---|---|---|")
    bias_by_k = {}
    for k in (int(v) for v in args.ks.split(",")):
        kk = np.full(n * d, k)
        noisy = add_noise(np.repeat(cfr, d, axis=0), rng, noise,  # as the ray-traced sensor
                          kk if noise.allocation == "band" else None)
        pos, var = loc.predict(noisy, kk)
        err = (pos - np.repeat(line, d, axis=0)).reshape(n, d, 2)
        bias = err.mean(1)
        spread = err - bias[:, None]
        sigma = np.sqrt(var.reshape(n, d, 2).mean(1))
        bias_by_k[k] = bias
        print(f"| {k} | {np.sqrt((err ** 2).sum(-1).mean()):.3f} | "
              f"{np.sqrt((bias ** 2).sum(-1).mean()):.3f} | "
              f"{np.sqrt((spread ** 2).sum(-1).mean()):.3f} | "
              f"{np.sqrt((sigma ** 2).sum(-1).mean()):.3f} | "
              f"{np.mean((np.abs(bias) > 2 * sigma).any(-1)):.0%} |")
    if 200 in bias_by_k:
        b = np.linalg.norm(bias_by_k[200], axis=-1)
        worst = np.argsort(b)[-5:][::-1]
        print("largest k = 200 biases:", ", ".join(
            f"x = {line[i, 0]:.1f} m: {b[i]:.2f} m" for i in worst))


if __name__ == "__main__":
    main()
