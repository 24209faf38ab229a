"""Benchmark of the ISAC planning stage: ``fgraph_models.isac.plan`` (the planning schedule
compiled by fgraph.core into one jitted JAX call with the read-out and the EFE) against the
numpy transcriptions of ``fgraph_models.isac.model.reference``, measured in the same run.

Both sides pay for the same CKM queries (every plan queries the CKM at the desired positions
for all T × |K| pairs). Steady state after a warm-up; the compile time (the first call of
each batch shape) is printed separately.

Targets (issue 15): one agent (T = 10, |K| = 8) <= 0.15x ``reference.plan_looped``; 1000
agents in one call <= 0.25x per agent of ``reference.plan_batched`` (the same transcription
batched over the agents with numpy).

    python3 benchmarks/bench_plan.py [--repeats N] [--agents N] [--seed S] [--parts]
        [--compile-options] [--compile-sweep]

``--parts`` also times, for both sizes, the jitted planning call alone (no checks, no CKM
query) and the planning program alone (a jitted function returning only its decisions and
status); ``--compile-options`` also compiles the jitted planning call with XLA's default options and
with :data:`fgraph.core.xla.COMPILER_OPTIONS` (fgraph's) and prints, for both sizes, the compile
time, the memory mappings the compiled program added to the process and the call's time;
``--compile-sweep`` also prints the first-call time of a one-agent plan for T = 1 … 20 (the
horizon sweep of ``isac reproduce``).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)

from fgraph.core.xla import COMPILER_OPTIONS, jit
from fgraph_models.isac import IsacConfig, plan, query_ckm
from fgraph_models.isac.model import reference as ref
from fgraph_models.isac.model.graph import planning_program
from fgraph_models.isac.model.plan_readout import plan_function


def ckm(positions: np.ndarray, k: np.ndarray) -> np.ndarray:
    """A smooth analytic stand-in CKM: variance (1 + 30 exp(−|l − (20, 5)|² / 200)) ·
    0.05 (200/k)² in x, 0.7 times that in y (a bump near (20, 5))."""
    d2 = (positions[:, 0] - 20.0) ** 2 + (positions[:, 1] - 5.0) ** 2
    base = (1.0 + 30.0 * np.exp(-d2 / 200.0)) * 0.05 * (200.0 / k) ** 2
    return np.stack([base, 0.7 * base], axis=-1)


def random_belief(rng: np.random.Generator, batch: tuple = ()):
    mean = np.stack([rng.uniform(-50, 50, batch), rng.normal(0, 2, batch),
                     rng.normal(1, 0.3, batch), rng.normal(0, 0.3, batch)], -1)
    X = rng.standard_normal((*batch, 4, 4))
    return mean, 0.3 * (X @ np.swapaxes(X, -1, -2) / 4 + 1e-2 * np.eye(4))


def random_desired(rng: np.random.Generator, batch: tuple = (), start=None, horizon: int = 10):
    origin = rng.uniform(-50, 50, (*batch, 1, 2)) if start is None else np.asarray(start)
    step = rng.normal(0, 0.15, (*batch, 1, 2)) + np.array([0.1, 0.0])
    return origin + step * np.arange(1, horizon + 1)[:, None]


#: calls per function and round in :func:`interleaved` (the first one not counted)
BLOCK = 3


def interleaved(fns: dict, repeats: int, block: int = BLOCK) -> dict:
    """Median wall time (s) of each ``fn()`` after a warm-up call: ``repeats`` rounds, in each
    of which every function runs ``block`` times back to back, the functions in turn (so each
    sees the same machine state); the first call of a block is not counted."""
    for fn in fns.values():
        fn()
    warm: dict = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            for call in range(block):
                t0 = time.perf_counter()
                fn()
                if call:
                    warm[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in warm.items()}


def first_call(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compile-sweep", action="store_true")
    parser.add_argument("--parts", action="store_true")
    parser.add_argument("--compile-options", action="store_true")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    cfg = IsacConfig()
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (run with OMP_NUM_THREADS=1 on a quiet machine)")
    print(f"T = {cfg.horizon}, |K| = {len(cfg.subcarriers)}; median wall time over "
          f"{args.repeats} rounds x {BLOCK - 1} counted calls, interleaved")

    mean, cov = random_belief(rng)
    desired = random_desired(rng, start=mean[:2])
    n = args.agents
    mean_b, cov_b = random_belief(rng, (n,))
    desired_b = random_desired(rng, (n,))
    single = lambda: plan(mean, cov, desired, ckm, cfg)  # noqa: E731
    batched = lambda: plan(mean_b, cov_b, desired_b, ckm, cfg)  # noqa: E731
    c1, cn = first_call(single), first_call(batched)
    print(f"compile (first call, in-memory cache empty): one agent {c1:.1f} s, "
          f"{n} agents {cn:.1f} s")
    # correctness of what is timed: the batched plan against the looped transcription
    got = batched()
    want = ref.plan_batched(mean_b, cov_b, desired_b, ckm, cfg)
    err = np.abs(got.u_horizon - want["u_horizon"]).max() / np.abs(want["u_horizon"]).max()
    same_k = float(np.mean(got.k_horizon == want["k_horizon"]))
    print(f"check: max relative error of u* {err:.1e}, k* equal in {same_k:.1%} of steps")

    one = interleaved({"plan": single,
                       "ref": lambda: ref.plan_looped(mean, cov, desired, ckm, cfg)},
                      args.repeats)
    print("one agent:")
    print(f"  fgraph plan (one jitted call)         {one['plan'] * 1e3:8.3f} ms")
    print(f"  numpy transcription (plan_looped)     {one['ref'] * 1e3:8.3f} ms")
    print(f"  ratio                                 {one['plan'] / one['ref']:8.3f}x "
          "(target <= 0.15x)")
    many = interleaved({"plan": batched,
                        "ref": lambda: ref.plan_batched(mean_b, cov_b, desired_b, ckm, cfg)},
                       max(3, args.repeats // 4))
    print(f"{n} agents in one call:")
    print(f"  fgraph plan                           {many['plan'] / n * 1e6:8.2f} us/agent")
    print(f"  numpy transcription (plan_batched)    {many['ref'] / n * 1e6:8.2f} us/agent")
    print(f"  ratio                                 {many['plan'] / many['ref']:8.3f}x "
          "(target <= 0.25x)")
    if args.parts:
        print_parts(cfg, mean[None], cov[None], desired, mean_b, cov_b, desired_b, args.repeats)
    if args.compile_options:
        print_compile_options(cfg, mean[None], cov[None], desired, mean_b, cov_b, desired_b,
                              args.repeats)
    if args.compile_sweep:
        print("compile sweep (first call of a one-agent plan):")
        for T in range(1, 21):
            d = random_desired(rng, start=mean[:2], horizon=T)
            print(f"  T = {T:2d}: {first_call(lambda d=d: plan(mean, cov, d, ckm, cfg)):6.1f} s",
                  flush=True)


def print_parts(cfg, mean, cov, desired, mean_b, cov_b, desired_b, repeats: int) -> None:
    """The jitted planning call alone, and the planning program alone (its decisions and
    status: the read-out and the EFE left out), for one agent and for the batch."""
    T = desired.shape[-2]
    params = {"belief": ("mean", "cov")}  # the diffuse constants closed over
    params.update({f"observation{j}": ("table",) for j in range(1, T + 1)})
    params.update({f"prior_y{j}": ("mean",) for j in range(1, T + 1)})
    f = planning_program(cfg, T).function(params)

    def program_only(mean, cov, desired, var):
        values = {"belief": {"mean": mean, "cov": cov}}
        for j in range(1, T + 1):
            values[f"observation{j}"] = {"table": var[..., j - 1, :, :, None] * jnp.eye(2)}
            values[f"prior_y{j}"] = {"mean": desired[..., j - 1, :]}
        out = f(values)
        return out.decisions, out.status

    program, call = jit(program_only), plan_function(cfg, T)
    for label, args in (("one agent", (mean, cov, desired)),
                        (f"{len(mean_b)} agents", (mean_b, cov_b, desired_b))):
        a = (*args, query_ckm(ckm, args[2], cfg))
        t = interleaved({"call": lambda a=a: jax.block_until_ready(call.device(*a)),
                         "program": lambda a=a: jax.block_until_ready(program(*a))},
                        max(3, repeats // 2))
        print(f"parts, {label}: the jitted planning call {t['call'] * 1e3:.3f} ms, the "
              f"planning program alone {t['program'] * 1e3:.3f} ms")
    a = (mean, cov, desired, query_ckm(ckm, desired, cfg))
    lines = [len(call.lower(*a).as_text().splitlines()),
             len(program.lower(*a).as_text().splitlines())]
    print(f"traced size (StableHLO lines, one agent): the planning call {lines[0]}, the "
          f"program alone {lines[1]}")


def map_count() -> int:
    """The memory mappings of this process (``/proc/self/maps``; 0 where there is none)."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def print_compile_options(cfg, mean, cov, desired, mean_b, cov_b, desired_b,
                          repeats: int) -> None:
    """The jitted planning call compiled with XLA's default options and with fgraph's: compile
    time, memory mappings added, and the call's time (interleaved), for both sizes."""
    call = plan_function(cfg, desired.shape[-2])
    for label, args in (("one agent", (mean, cov, desired)),
                        (f"{len(mean_b)} agents", (mean_b, cov_b, desired_b))):
        a = (*args, query_ckm(ckm, args[2], cfg))
        lowered = call.lower(*a)
        compiled, report = {}, {}
        for name, options in (("XLA defaults", {"xla_cpu_use_fusion_emitters": True}),
                              ("fgraph.core.jit", dict(COMPILER_OPTIONS))):
            before, t0 = map_count(), time.perf_counter()
            compiled[name] = lowered.compile(options)
            report[name] = (time.perf_counter() - t0, map_count() - before)
        t = interleaved({name: lambda c=c, a=a: jax.block_until_ready(c(*a, diffuse=call.diffuse))
                         for name, c in compiled.items()}, max(3, repeats // 2))
        for name, (tc, maps) in report.items():
            print(f"compile options, {label}, {name:15s}: compile {tc:5.1f} s, "
                  f"+{maps:5d} memory mappings, call {t[name] * 1e3:8.3f} ms")


if __name__ == "__main__":
    main()
