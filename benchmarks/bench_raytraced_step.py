"""One closed-loop step with ray-traced sensing for many simultaneous runs (issue 4 target).

For ``--runs`` runs (default 30) spread along the reference line, one step is:

1. the ray-traced sensor: one PathSolver call at every run's true position, fresh noise,
   ``F_loc`` on each run's band (``fgraph_models.isac.sensors.raytraced``);
2. the Kalman update ``fgraph_models.isac.infer`` for all runs at once;
3. planning ``fgraph_models.isac.plan`` for all runs at once, with the learned CKM.

The baseline measured in the same run is the raw tracing call alone (the floor that the step
cannot go below). Prints the breakdown; the target is at most 2 s per step for 30 runs.

Usage::

    PYTHONPATH=. python3 benchmarks/bench_raytraced_step.py --models RUN/models --data RUN/dataset
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph_models.isac import IsacConfig, infer, plan
from fgraph_models.isac.model.ckm import make_ckm
from fgraph_models.isac.sensors import make_sensor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", required=True, help="trained F_loc / F_ckm directory")
    parser.add_argument("--data", default=None, help="dataset directory (its solver settings)")
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    config = IsacConfig()
    sensor = make_sensor("raytraced", models_dir=args.models, data_dir=args.data)
    ckm = make_ckm("learned", models_dir=args.models)
    rng = np.random.default_rng(args.seed)
    t = np.linspace(50, config.n_steps - 50, args.runs).astype(int)
    truth = config.desired_positions(config.n_steps + 1)[t] + rng.normal(0, 0.3, (args.runs, 2))
    k = rng.choice(np.asarray(config.subcarriers), args.runs)
    cov0 = config.initial_belief()[1]
    mean = np.concatenate([truth, np.tile([1.0, 0.0], (args.runs, 1))], axis=1)
    cov = np.broadcast_to(cov0, (args.runs, 4, 4)).copy()
    u = np.zeros((args.runs, 2))
    desired = config.desired_window(t)

    sensor.measure(truth, k, rng)  # warm-up: scene load, JIT of the tracing kernels
    rows = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        sensor.channels(truth)
        t_raw = time.perf_counter() - t0
        t0 = time.perf_counter()
        y, obs_cov = sensor.measure(truth, k, rng)
        t1 = time.perf_counter()
        post_mean, post_cov = infer(mean, cov, u, y, obs_cov, config)
        t2 = time.perf_counter()
        plan(post_mean, post_cov, desired, ckm, config)
        t3 = time.perf_counter()
        times = sensor.last_times
        rows.append((t_raw, times.trace, times.noise, times.localize, t2 - t1, t3 - t2, t3 - t0))
    best = np.min(np.array(rows), axis=0)
    print(f"machine: {cpu_model()}; runs: {args.runs}; best of {args.repeats}")
    print(f"  baseline: raw PathSolver + CFR call   {best[0]:8.3f} s")
    print(f"  step:     trace                       {best[1]:8.3f} s")
    print(f"            noise                       {best[2]:8.3f} s")
    print(f"            F_loc                       {best[3]:8.3f} s")
    print(f"            infer                       {best[4] * 1e3:8.3f} ms")
    print(f"            plan (learned CKM)          {best[5] * 1e3:8.3f} ms")
    print(f"            total                       {best[6]:8.3f} s   (target <= 2 s)")
    print(f"  step / raw tracing: {best[6] / best[0]:.2f}x")


if __name__ == "__main__":
    main()
