"""Micro-benchmark of fgraph's Gaussian message operations against a plain numpy baseline.

Prints microseconds per operation at d = 4 for a single message (batch 1) and for a batch
of 1000, for fgraph and for a straightforward numpy transcription with ``np.linalg.inv``
measured in the same run (and checks that both give the same numbers)::

    nice python3 benchmarks/bench_messages.py [--dim 4] [--batch 1 1000] [--seed 0] [--repeats 25]

The baseline is what one would write by hand from the paper's equations: explicit
inverses, no validation, no dataclasses. The "fuse" row is a full fusion of two
moment-form messages (eq. ``P_fuse``/``m_fuse``): fgraph converts both to canonical
form, adds, converts back; the baseline is the equation with three inverses.
"""

from __future__ import annotations

import argparse
import timeit
from collections.abc import Callable

import numpy as np

import fgraph.gaussian as G

inv = np.linalg.inv


def spd(rng: np.random.Generator, d: int, batch: tuple[int, ...]) -> np.ndarray:
    X = rng.standard_normal((*batch, d, 2 * d))
    return X @ np.swapaxes(X, -1, -2) / (2 * d) + 0.5 * np.eye(d)


def mv(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (M @ v[..., None])[..., 0]


def make_cases(d: int, batch: tuple[int, ...], rng: np.random.Generator):
    """(name, fgraph callable, baseline callable, outputs-to-compare) per operation."""
    T = lambda M: np.swapaxes(M, -1, -2)  # noqa: E731
    m1, m2 = rng.standard_normal((*batch, d)), rng.standard_normal((*batch, d))
    P1, P2 = spd(rng, d, batch), spd(rng, d, batch)
    A, b, S = rng.standard_normal((d, d)), rng.standard_normal(d), spd(rng, d, ())
    g1, g2 = G.MomentGaussian(m1, P1), G.MomentGaussian(m2, P2)
    c1, c2 = G.to_canonical(g1), G.to_canonical(g2)
    L, eta = c1.prec, c1.eta

    def fuse_fgraph():
        return G.to_moment(G.product(G.to_canonical(g1), G.to_canonical(g2)))

    def fuse_numpy():
        I1, I2 = inv(P1), inv(P2)
        P = inv(I1 + I2)
        return P, mv(P, mv(I1, m1) + mv(I2, m2))

    def affine_numpy():
        return mv(A, m1) + b, A @ P1 @ T(A) + S

    def backward_numpy():
        K = inv(inv(L) + S)
        return T(A) @ K @ A, mv(T(A) @ K, mv(inv(L), eta) - b)

    def to_moment_numpy():
        P = inv(L)
        return mv(P, eta), P

    return [
        ("product (canonical)", lambda: G.product(c1, c2),
         lambda: (c1.eta + c2.eta, c1.prec + c2.prec), ("eta", "prec")),
        ("fuse two moment msgs", fuse_fgraph, fuse_numpy, ("cov", "mean")),
        ("affine", lambda: G.affine(g1, A, b, S), affine_numpy, ("mean", "cov")),
        ("affine_backward", lambda: G.affine_backward(c1, A, b, S), backward_numpy,
         ("prec", "eta")),
        ("to_moment", lambda: G.to_moment(c1), to_moment_numpy, ("mean", "cov")),
    ]


def interleaved_us(ours: Callable[[], object], base: Callable[[], object], repeats: int,
                   chunk_s: float = 0.02) -> tuple[float, float]:
    """Best-of-``repeats`` microseconds per call for both, timed in alternating chunks so
    that load from other processes on a shared machine hits both alike."""
    timers = [timeit.Timer(ours), timeit.Timer(base)]
    numbers = []
    for timer in timers:
        n, t = timer.autorange()  # n calls take t >= 0.2 s
        numbers.append(max(1, int(n * chunk_s / t)))
    best = [float("inf"), float("inf")]
    for _ in range(repeats):
        for i, timer in enumerate(timers):
            best[i] = min(best[i], timer.timeit(numbers[i]) / numbers[i] * 1e6)
    return best[0], best[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dim", type=int, default=4)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 1000])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=25)
    args = parser.parse_args()
    print(f"d = {args.dim}; microseconds per operation (best of {args.repeats} interleaved "
          "repeats); speed-up = baseline / fgraph")
    print(f"{'operation':<22} {'batch':>6} {'fgraph':>10} {'numpy inv':>10} {'speed-up':>9}")
    for n in args.batch:
        batch = () if n == 1 else (n,)
        rng = np.random.default_rng(args.seed)
        for name, ours, base, fields in make_cases(args.dim, batch, rng):
            got, ref = ours(), base()
            for field, r in zip(fields, ref):
                np.testing.assert_allclose(getattr(got, field), r, rtol=1e-7, atol=1e-9,
                                           err_msg=f"{name}: {field} differs from baseline")
            t_ours, t_base = interleaved_us(ours, base, args.repeats)
            print(f"{name:<22} {n:>6} {t_ours:>10.2f} {t_base:>10.2f} {t_base / t_ours:>8.2f}x")


if __name__ == "__main__":
    main()
