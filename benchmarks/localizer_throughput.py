"""Stage-1 training throughput of F_loc per backbone width (samples per second, one process).

Times Adam steps of the localizer on random inputs of the training shape (the default
angle-delay features, 2 × 16 × 128) at each ``--widths`` value, interleaved ``--rounds``
times so that machine load affects every width alike; prints the median samples/s per width
and the cost relative to the first width. ``docs/reproduce.md`` scales the ``quick`` preset's
measured training time by these ratios to size the ``medium`` preset.

    PYTHONPATH=.dev:. python3 benchmarks/localizer_throughput.py --widths 16,24,32
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from fgraph_models.isac.learning.training import TrainConfig, build_localizer
from fgraph_models.isac.radio.features import FeatureConfig


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--widths", default="16,24,32")
    parser.add_argument("--depth", type=int, default=18)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=6, help="timed Adam steps per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    features = FeatureConfig()
    widths = [int(w) for w in args.widths.split(",")]
    models, optims = {}, {}
    for w in widths:
        config = TrainConfig(backbone_depth=args.depth, width=w)
        models[w] = build_localizer(config, features)
        optims[w] = torch.optim.Adam(models[w].parameters(), lr=1e-3)
    x = torch.randn(args.batch, *features.shape)
    k = torch.as_tensor(np.resize(np.array(TrainConfig().k_values), args.batch))
    target = torch.randn(args.batch, 2)
    rates: dict[int, list[float]] = {w: [] for w in widths}
    for _ in range(args.rounds):
        for w in widths:
            model, opt = models[w], optims[w]
            model.train()
            pos, _ = model(x, k)  # warm-up step
            for i in range(args.steps + 1):
                if i == 1:
                    start = time.perf_counter()
                opt.zero_grad()
                pos, _ = model(x, k)
                loss = (pos - target).square().mean()
                loss.backward()
                opt.step()
            rates[w].append(args.steps * args.batch / (time.perf_counter() - start))
    base = float(np.median(rates[widths[0]]))
    print(f"ResNet-{args.depth}, batch {args.batch}, {args.threads} threads, "
          f"{args.rounds} interleaved rounds of {args.steps} steps")
    for w in widths:
        r = float(np.median(rates[w]))
        print(f"width {w:3d}: {r:8.1f} samples/s (median), cost × {base / r:.2f} of width "
              f"{widths[0]}")


if __name__ == "__main__":
    main()
