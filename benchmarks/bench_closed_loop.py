"""Benchmark: the full Table I closed loop (5 methods × 10 seeds × 1000 steps, analytic sensor).

Measures, in the same process:

1. the batched loop (all runs step together: one ``plan`` call per horizon group per step, one
   sensor call per step) over the full N steps — the target is under 60 s;
2. the per-run (unbatched) loop — the same runs simulated one at a time. By default it is timed
   over the first ``--baseline-steps`` steps and scaled linearly to N (the per-step cost of a
   closed loop does not depend on t); ``--full-baseline`` times it over all N steps.

It also checks that the two loops give the same cost totals over the baseline's steps.

    nice python3 benchmarks/bench_closed_loop.py [--seeds 10] [--steps 1000]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from fgraph_models.isac.experiments.paper import table_runs
from fgraph_models.isac.model.ckm import AnalyticCkm
from fgraph_models.isac.model.closed_loop import simulate
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.policies import METHODS
from fgraph_models.isac.sensors.analytic import AnalyticSensor

TARGET_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--baseline-steps", type=int, default=100)
    parser.add_argument("--full-baseline", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)

    config = IsacConfig(n_steps=args.steps)
    sensor = AnalyticSensor(subcarriers=config.subcarriers)
    ckm = AnalyticCkm(sensor)
    runs = table_runs(range(args.seeds), METHODS, config.horizon)
    n_runs = len(runs)
    print(f"table: {len(METHODS)} methods x {args.seeds} seeds = {n_runs} runs, "
          f"T = {config.horizon}, N = {args.steps} steps, analytic sensor")

    t0 = time.perf_counter()
    batched = simulate(runs, config, sensor, ckm, progress="batched")
    t_batched = time.perf_counter() - t0

    base_steps = args.steps if args.full_baseline else min(args.baseline_steps, args.steps)
    t0 = time.perf_counter()
    per_run = [simulate([run], config, sensor, ckm, n_steps=base_steps) for run in runs]
    t_base = (time.perf_counter() - t0) * args.steps / base_steps

    check = simulate(runs, config, sensor, ckm, n_steps=base_steps)
    worst = max(abs(check.costs[key][i] - r.costs[key][0]) / max(abs(r.costs[key][0]), 1e-300)
                for i, r in enumerate(per_run) for key in r.costs)

    step_us = t_batched / args.steps * 1e6
    print(f"batched loop     : {t_batched:8.2f} s  ({step_us:8.0f} us/step, "
          f"{step_us / n_runs:6.1f} us per run-step)  target < {TARGET_S:.0f} s: "
          f"{'PASS' if t_batched < TARGET_S else 'FAIL'}")
    how = ("measured" if args.full_baseline
           else f"measured on {base_steps} steps, scaled to {args.steps}")
    print(f"per-run loop     : {t_base:8.2f} s  ({how})")
    print(f"speed-up         : {t_base / t_batched:8.1f} x")
    print(f"batched vs per-run cost totals over {base_steps} steps: max rel. diff {worst:.1e}")
    aif = [i for i, r in enumerate(runs) if r.method == "aif"]
    print(f"(sanity) AIF mean J over seeds: {np.mean(batched.costs['J'][aif]):.2f}")


if __name__ == "__main__":
    main()
