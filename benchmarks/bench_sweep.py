"""Sweep scale-out: the same closed-loop sweep on 1 and on 2 Dask workers (embedded cluster).

Targets (issue 5): a sweep that takes at least 2 minutes on 1 worker runs at least 1.7× faster
on 2 workers of a 2-core machine. The sweep's size is calibrated first (one shard timed in
this process) so that the 1-worker run lasts about ``--target-s`` seconds. Both runs must give
identical tables. The per-shard overhead of the Dask path (submit, schedule, pickle the result,
gather, persist) is measured on no-op shards and printed too.

    python3 benchmarks/bench_sweep.py            # ~2 min + ~1 min + calibration
    python3 benchmarks/bench_sweep.py --target-s 30   # a quicker look
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fgraph_models.isac.experiments.executors import DaskExecutor, LocalExecutor, Shard, ShardStore
from fgraph_models.isac.experiments.sweep import SweepSpec, closed_loop_shard, run_sweep

METHODS = ["aif", "prior_k_aif_u", "aif_k_greedy_u"]


def noop_shard(i: int) -> dict:
    return {"i": i}


def spec(n_steps: int) -> SweepSpec:
    return SweepSpec(grid={"alpha": [1e-7, 1e-6, 1e-5, 1e-4], "horizon": [5, 10]},
                     methods=METHODS, seeds=[0, 1, 2, 3], n_steps=n_steps, shard_runs=3)


def calibrate(target_s: float) -> tuple[int, float]:
    """Steps per run so that the 1-worker sweep takes about ``target_s`` seconds."""
    probe = spec(50)
    shard = probe.shards()[-1]  # horizon 10: the slower half
    closed_loop_shard(**shard.kwargs)  # warm caches
    t0 = time.perf_counter()
    closed_loop_shard(**shard.kwargs)
    per_step = (time.perf_counter() - t0) / 50 * 0.75  # horizon 5 shards cost ~half
    n_shards = len(probe.shards())
    return max(20, round(target_s / (per_step * n_shards))), per_step


def overhead(executor, n: int = 200) -> float:
    """Seconds per no-op shard through ``executor``, persisted as in a real sweep."""
    with tempfile.TemporaryDirectory() as tmp:
        shards = [Shard(f"noop-{i}", noop_shard, {"i": i}) for i in range(n)]
        t0 = time.perf_counter()
        executor.run(shards, ShardStore(tmp))
        return (time.perf_counter() - t0) / n


def timed_sweep(workers: int, sweep: SweepSpec) -> tuple[float, pd.DataFrame, float]:
    with DaskExecutor(workers=workers) as executor:
        executor.run([Shard("warm", noop_shard, {"i": 0})])  # workers up before the clock
        per_shard = overhead(executor)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            frame = run_sweep(sweep, executor, Path(tmp))
            return time.perf_counter() - t0, frame, per_shard


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--target-s", type=float, default=130.0,
                        help="wall time of the 1-worker sweep to calibrate for (default 130)")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    n_steps, per_step = calibrate(args.target_s)
    sweep = spec(n_steps)
    n_shards, n_runs = len(sweep.shards()), len(sweep.shards()) * sweep.shard_runs
    print(f"sweep: {n_shards} shards × {sweep.shard_runs} runs × {n_steps} steps "
          f"(calibrated at {per_step * 1e3:.2f} ms per shard-step)")
    t1, frame1, o1 = timed_sweep(1, sweep)
    print(f"1 Dask worker : {t1:7.1f} s   (overhead {o1 * 1e3:.2f} ms per no-op shard)")
    t2, frame2, o2 = timed_sweep(2, sweep)
    print(f"2 Dask workers: {t2:7.1f} s   (overhead {o2 * 1e3:.2f} ms per no-op shard)")
    pd.testing.assert_frame_equal(frame1, frame2, check_exact=True)
    with LocalExecutor(1) as serial:
        local = overhead(serial)
    ratio = t1 / t2
    print(f"speed-up 1 → 2 workers: {ratio:.2f}× (target ≥ 1.7×, 1-worker run ≥ 120 s: "
          f"{'yes' if t1 >= 120 else 'no'}); tables identical: yes; {n_runs} runs")
    print(f"per-shard overhead: Dask {o2 * 1e3:.2f} ms vs in-process {local * 1e3:.3f} ms; "
          f"shard compute {t1 / n_shards:.2f} s on 1 worker → overhead "
          f"{100 * o1 / (t1 / n_shards):.2f}% of a shard")
    print(f"load average {os.getloadavg()[0]:.1f} at the end (other processes share the cores)")


if __name__ == "__main__":
    main()
