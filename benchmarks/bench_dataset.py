"""Dataset generation throughput vs the raw PathSolver throughput, measured in the same run.

    python3 benchmarks/bench_dataset.py [--positions 1000] [--chunk-size 500]
                                        [--samples-per-src 100000] [--seed 0]

*Raw*: the PathSolver call alone (plus ``Paths.cfr``), on the same positions in the same chunks,
scene already loaded and kernels warm. *Dataset*: ``generate_dataset`` end to end (scene
load, position sampling, tracing, atomic chunk files, HDF5 assembly). Target: dataset ≥ 80 %
of raw, in positions per second.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fgraph_models.isac.radio.channels import subcarrier_offsets
from fgraph_models.isac.radio.dataset import generate_dataset
from fgraph_models.isac.radio.scene import (
    SceneConfig,
    StreetCanyon,
    rt_variant,
    sample_outdoor_positions,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--positions", type=int, default=1000)
    parser.add_argument("--chunk-size", type=int, default=500)
    parser.add_argument("--samples-per-src", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--convergence", type=int, default=0, metavar="N",
                        help="instead: ray-count convergence on N positions (1e5, 1e6 vs 3e6)")
    parser.add_argument("--sensor-runs", type=int, default=30,
                        help="also time one ray-traced sensor trace for this many runs (0: skip)")
    args = parser.parse_args()
    if args.convergence:
        return convergence(args.convergence, args.seed)
    n, chunk = args.positions, args.chunk_size
    config = replace(SceneConfig(), samples_per_src=args.samples_per_src)
    sizes = {"stage1": n - 2 * (n // 10), "stage2": n // 10, "test": n // 10}
    print(f"variant {rt_variant()}, {n} positions, chunks of {chunk}, "
          f"samples_per_src {args.samples_per_src}")

    canyon = StreetCanyon(config)
    positions = sample_outdoor_positions(n, np.random.default_rng(args.seed), canyon.footprints,
                                         config.region)
    freqs = subcarrier_offsets()
    canyon.place_receivers(positions[:chunk])  # warm-up: JIT compilation, not timed
    canyon.solve().cfr(frequencies=freqs, normalize_delays=False, out_type="numpy")

    def raw_pass() -> tuple[float, float]:
        t_solve = t_cfr = 0.0
        for start in range(0, n, chunk):
            canyon.place_receivers(positions[start:start + chunk])
            t0 = time.perf_counter()
            paths = canyon.solve()
            t1 = time.perf_counter()
            paths.cfr(frequencies=freqs, normalize_delays=False, out_type="numpy")
            t2 = time.perf_counter()
            t_solve += t1 - t0
            t_cfr += t2 - t1
        return t_solve, t_cfr

    # raw before and after the dataset run, averaged: the machine's load drifts
    before = raw_pass()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate_dataset(tmp, sizes, args.seed, config=config, chunk_size=chunk, progress=False)
        t_data = time.perf_counter() - t0
    after = raw_pass()
    t_solve = (before[0] + after[0]) / 2
    t_cfr = (before[1] + after[1]) / 2
    raw = n / (t_solve + t_cfr)
    rate = n / t_data
    print(f"raw PathSolver + cfr : {raw:8.1f} positions/s  (solver {t_solve:.2f} s, "
          f"cfr {t_cfr:.2f} s; passes {n / sum(before):.1f} and {n / sum(after):.1f})")
    print(f"raw PathSolver only  : {n / t_solve:8.1f} positions/s")
    print(f"dataset (end to end) : {rate:8.1f} positions/s  ({t_data:.2f} s)")
    print(f"dataset / raw (solver + cfr) = {rate / raw:.1%}   "
          f"dataset / raw (solver only) = {rate * t_solve / n:.1%}   target >= 80%")
    if args.sensor_runs > 0:
        # the closed loop's sensing step: n runs along the reference line, one solver call
        from fgraph_models.isac.radio.channels import trace_cfr

        line = np.column_stack([np.linspace(-50, 50, args.sensor_runs),
                                np.zeros(args.sensor_runs)])
        times = []
        for step in range(3):
            t0 = time.perf_counter()
            trace_cfr(canyon, line + np.array([0.1 * step, 0.0]))
            times.append(time.perf_counter() - t0)
        print(f"sensor trace, {args.sensor_runs} runs in one call: "
              f"{np.median(times) * 1e3:.0f} ms (median of 3; steps "
              f"{', '.join(f'{t * 1e3:.0f}' for t in times)} ms)")
    return 0


def convergence(n: int, seed: int) -> int:
    """NMSE and path-gain error of 1e5 / 1e6 rays (and a second solver seed) vs 3e6 rays."""
    from fgraph_models.isac.radio.channels import trace_cfr
    from fgraph_models.isac.radio.scene import default_footprints

    pos = sample_outdoor_positions(n, np.random.default_rng(seed), default_footprints())
    runs = [(100_000, 42), (100_000, 7), (1_000_000, 42), (1_000_000, 7), (3_000_000, 42)]
    cfr = {}
    for rays, solver_seed in runs:
        canyon = StreetCanyon(SceneConfig(samples_per_src=rays, solver_seed=solver_seed))
        t0 = time.perf_counter()
        cfr[rays, solver_seed] = trace_cfr(canyon, pos).astype(np.complex128)
        print(f"traced {n} positions, {rays:.0e} rays, seed {solver_seed}: "
              f"{time.perf_counter() - t0:.1f} s", flush=True)

    def compare(a: tuple[int, int], b: tuple[int, int]) -> None:
        ref = cfr[b]
        power = np.sum(np.abs(ref) ** 2, axis=(1, 2))
        nmse = np.sum(np.abs(cfr[a] - ref) ** 2, axis=(1, 2)) / power
        gain = np.abs(10 * np.log10(np.sum(np.abs(cfr[a]) ** 2, axis=(1, 2)) / power))
        p_nmse = 10 * np.log10(np.percentile(nmse, [50, 95]) + 1e-30)
        p_gain = np.percentile(gain, [50, 95, 100])
        print(f"{a[0]:.0e} (seed {a[1]}) vs {b[0]:.0e} (seed {b[1]}): NMSE p50/p95 "
              f"{p_nmse[0]:.1f}/{p_nmse[1]:.1f} dB, path-gain error p50/p95/max "
              f"{p_gain[0]:.2f}/{p_gain[1]:.2f}/{p_gain[2]:.2f} dB")

    compare((100_000, 42), (3_000_000, 42))
    compare((1_000_000, 42), (3_000_000, 42))
    compare((1_000_000, 7), (1_000_000, 42))
    compare((100_000, 7), (100_000, 42))
    return 0


if __name__ == "__main__":
    sys.exit(main())
