"""Benchmark of the ISAC planning stage: ``fgraph_models.isac.plan`` (the compiled planning
schedule on
the declared graph, run as one fused compiled pass for small batches and by fgraph's engine for
large ones) against the numpy transcriptions of ``fgraph_models.isac.model.reference``, measured in
the
same run.

Targets (issue 3): one plan (T = 10, |K| = 8, one agent) <= 0.5 ms; 1000 agents in one call
<= 5 us per agent-plan. Prints every figure and the ratios.

    python3 benchmarks/bench_plan.py [--repeats N] [--agents N] [--seed S] [--default-allocator]

As an application, the benchmark keeps freed memory in the process
(:func:`fgraph.allocator.keep_freed_memory`, as the ``isac`` console script does);
``--default-allocator`` leaves glibc's defaults, which trim the freed heap after every batched
call so that the next one page-faults on fresh pages (the faults per call are printed).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph import allocator, kernels
from fgraph_models.isac import IsacConfig, plan
from fgraph_models.isac.model import reference as ref
from fgraph_models.isac.model.efe import efe_unchecked
from fgraph_models.isac.model.inference import check_belief
from fgraph_models.isac.model.plan_readout import extract_actions, extract_actions_with_efe
from fgraph_models.isac.model.planning import (
    FUSED_MAX_BATCH,
    _check_desired,
    _updates,
    fused_program,
    planning_program,
    query_ckm,
)


def ckm(positions: np.ndarray, k: np.ndarray) -> np.ndarray:
    """A smooth analytic stand-in CKM: variance (1 + 30 exp(−|l − (20, 5)|² / 200)) ·
    0.05 (200/k)² in x, 0.7 times that in y (a bump near (20, 5)), written as a callback for
    many queries should be: elementwise passes in place (numpy's reductions over a short last
    axis, ``.sum(-1)`` on ``(n, 2)``, cost more than the rest of the map)."""
    base = positions[:, 0] - 20.0
    dy = positions[:, 1] - 5.0
    base *= base
    dy *= dy
    base += dy
    base /= -200.0
    np.exp(base, out=base)
    base *= 30.0
    base += 1.0
    scale = 200.0 / k
    scale *= scale
    scale *= 0.05
    base *= scale
    out = np.empty((base.shape[0], 2))
    out[:, 0] = base
    np.multiply(base, 0.7, out=out[:, 1])
    return out


def random_belief(rng: np.random.Generator, batch: tuple = ()):
    mean = np.stack([rng.uniform(-50, 50, batch), rng.normal(0, 2, batch),
                     rng.normal(1, 0.3, batch), rng.normal(0, 0.3, batch)], -1)
    X = rng.standard_normal((*batch, 4, 4))
    return mean, 0.3 * (X @ np.swapaxes(X, -1, -2) / 4 + 1e-2 * np.eye(4))


def random_desired(rng: np.random.Generator, batch: tuple = (), start=None, horizon: int = 10):
    origin = rng.uniform(-50, 50, (*batch, 1, 2)) if start is None else np.asarray(start)
    step = rng.normal(0, 0.15, (*batch, 1, 2)) + np.array([0.1, 0.0])
    return origin + step * np.arange(1, horizon + 1)[:, None]




def breakdown(mean, cov, desired, cfg: IsacConfig, repeats: int) -> dict:
    """Median CPU time of the parts of one ``plan`` call (interleaved): the checks of its
    inputs, the CKM query, building the engine updates, the fused program's run of the planning
    schedule, reading q(u), q(k) and the decisions out, the EFE of the chosen actions, and the
    whole call; for comparison also the engine's run of the same schedule."""
    batch = mean.shape[:-1]
    program = planning_program(cfg, desired.shape[-2])
    var = query_ckm(ckm, desired, cfg)
    updates = _updates(mean, cov, desired, var)
    fused = fused_program(cfg, desired.shape[-2], updates)
    result = fused.run(updates)
    T = desired.shape[-2]
    out = extract_actions(result, T, batch)
    q_k = out.pop("q_k")
    fns = {
        "checks": lambda: (check_belief(mean, cov), _check_desired(desired, batch)),
        "ckm": lambda: query_ckm(ckm, desired, cfg),
        "updates": lambda: _updates(mean, cov, desired, var),
        "fused": lambda: fused.run(updates)}
    if extract_actions_with_efe(result, T, batch, mean, cov, desired, var, cfg) is not None:
        # the path plan takes: the read-out and the EFE in one compiled pass
        fns["readout+efe"] = lambda: extract_actions_with_efe(result, T, batch, mean, cov,
                                                              desired, var, cfg)
    else:
        fns["readout"] = lambda: extract_actions(result, T, batch)
        fns["efe"] = lambda: efe_unchecked(mean, cov, out["u_horizon"], out["u_cov"],
                                           out["log_q_k_horizon"], desired, var, cfg, q_k)
    fns["engine"] = lambda: program.run(updates, check=False)
    fns["plan"] = lambda: plan(mean, cov, desired, ckm, cfg)
    return interleaved(fns, repeats)[0]


def print_breakdown(parts: dict, per: float, unit: str) -> None:
    whole = parts["plan"]
    named = [k for k in parts if k not in ("engine", "plan")]
    rest = whole - sum(parts[k] for k in named)
    print(f"  parts (their own interleaved runs; plan {whole * per:.3f} {unit}): " + ", ".join(
        f"{k} {parts[k] * per:.3f}" for k in named) + f", the rest {rest * per:.3f} {unit}; "
        f"the engine's run of the same schedule {parts['engine'] * per:.3f} {unit}")


def numpy_path(fn):
    """``fn`` run with fgraph's compiled kernels switched off (the rules' numpy paths)."""
    def run():
        enabled = kernels.ENABLED
        kernels.ENABLED = False
        try:
            return fn()
        finally:
            kernels.ENABLED = enabled
    return run


#: calls per function and round in :func:`interleaved` (the first one not counted)
BLOCK = 3


def interleaved(fns: dict, repeats: int, block: int = BLOCK) -> tuple[dict, dict]:
    """Median CPU time (s) of each ``fn()``: ``repeats`` rounds, in each of which every function
    runs ``block`` times back to back, the functions in turn.

    The first call of each block runs right after the other functions (a transcription's
    100 ms of numpy, say). On this machine that call is slower, for every function: a
    one-agent plan took about 1.5× as long on 2026-12-15 (probably caches and predictors
    warming up again). The median of the other
    calls is the steady state of calling the function repeatedly, and is what the benchmark
    reports; it is returned with the medians of the first calls, printed beside it.

    Process CPU time rather than wall time: on a shared machine (load ≫ cores) wall time
    mostly measures the other processes; interleaving the blocks exposes every function to the
    same machine state. Everything here is single-threaded numpy.
    """
    for fn in fns.values():
        fn()  # warm-up (compiles the schedule, fills caches)
    warm = {name: [] for name in fns}
    cold = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            for call in range(block):
                t0 = time.process_time()
                fn()
                (cold if call == 0 else warm)[name].append(time.process_time() - t0)
    steady = {name: float(np.median(t or cold[name])) for name, t in warm.items()}
    return steady, {name: float(np.median(t)) for name, t in cold.items()}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave glibc's malloc settings (see the module)")
    args = parser.parse_args(argv)
    kept = False if args.default_allocator else allocator.keep_freed_memory()
    rng = np.random.default_rng(args.seed)
    cfg = IsacConfig()
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (run with OMP_NUM_THREADS=1 on a quiet machine)")
    print("allocator: " + ("freed memory kept (fgraph.allocator.keep_freed_memory)" if kept
                           else "the C library's defaults"))
    print(f"T = {cfg.horizon}, |K| = {len(cfg.subcarriers)}; median CPU time over {args.repeats} "
          f"rounds, in each every function called {BLOCK} times back to back (the first call, "
          "right after the other functions, not counted: printed as 'first call')")

    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    one_plan = lambda: plan(mean, cov, desired, ckm, cfg)  # noqa: E731
    one, one_first = interleaved({"plan": one_plan, "numpy": numpy_path(one_plan),
                       "ref": lambda: ref.plan_looped(mean, cov, desired, ckm, cfg)}, args.repeats)
    t_plan, t_ref = one["plan"], one["ref"]
    print(f"one agent (compiled kernels: {'on' if kernels.ENABLED else 'off'}):")
    print(f"  fgraph plan (fused schedule)        {t_plan * 1e3:8.3f} ms   (target <= 0.5 ms; "
          f"first call {one_first['plan'] * 1e3:.3f} ms)")
    print(f"  the same, rules on numpy paths      {one['numpy'] * 1e3:8.3f} ms")
    print(f"  numpy transcription (reference)     {t_ref * 1e3:8.3f} ms")
    print(f"  ratio plan / transcription          {t_plan / t_ref:8.2f}")
    print_breakdown(breakdown(mean, cov, desired, cfg, args.repeats), 1e3, "ms")

    n = args.agents
    mean, cov = random_belief(rng, (n,))
    desired = random_desired(rng, (n,))
    window = desired[0]
    reps = max(3, args.repeats // 5)
    own = lambda: plan(mean, cov, desired, ckm, cfg)  # noqa: E731
    var = query_ckm(ckm, desired, cfg)
    updates = _updates(mean, cov, desired, var)
    fused = fused_program(cfg, desired.shape[-2], updates)
    program = planning_program(cfg, desired.shape[-2])
    many, cold = interleaved({"own": own, "numpy": numpy_path(own),
                        "shared": lambda: plan(mean, cov, window, ckm, cfg),
                        "ref": lambda: ref.plan_batched(mean, cov, desired, ckm, cfg),
                        "fused_run": lambda: fused.run(updates),
                        "engine_run": lambda: program.run(updates, check=False),
                        "ckm": lambda: query_ckm(ckm, desired, cfg)}, reps)
    t_b, t_bs, t_bref = many["own"], many["shared"], many["ref"]
    print(f"{n} agents in one call (per agent-plan):")
    print(f"  fgraph plan, own desired paths      {t_b / n * 1e6:8.2f} us   (target <= 5 us; "
          f"first call {cold['own'] / n * 1e6:.2f} us)")
    print(f"  the same, rules on numpy paths      {many['numpy'] / n * 1e6:8.2f} us")
    print(f"  fgraph plan, one shared window      {t_bs / n * 1e6:8.2f} us   (the closed loop's "
          "case: backward pass once)")
    print(f"  naively batched numpy transcription {t_bref / n * 1e6:8.2f} us   (first call "
          f"{cold['ref'] / n * 1e6:.2f} us)")
    print(f"  ratio plan / batched transcription  {t_b / t_bref:8.2f}")
    fused_path = FUSED_MAX_BATCH is None or n <= FUSED_MAX_BATCH
    print(f"  of the plan: the CKM query (the callback) {many['ckm'] / n * 1e6:.2f} us; the "
          f"schedule's run by the {'fused program' if fused_path else 'engine'} "
          f"(FUSED_MAX_BATCH = {FUSED_MAX_BATCH})")
    print(f"  schedule run alone: engine {many['engine_run'] / n * 1e6:.2f} us, fused program "
          f"{many['fused_run'] / n * 1e6:.2f} us")
    print(f"  batched speed-up over one-agent plan {t_plan * n / t_b:7.1f}x")
    faults = allocator.minor_faults()
    for _ in range(5):
        own()
    print(f"  page faults per call (own paths)    {(allocator.minor_faults() - faults) / 5:8.0f}")
    print_breakdown(breakdown(mean, cov, desired, cfg, reps), 1e6 / n, "us per agent")


if __name__ == "__main__":
    main()
