"""Learn an LGSSM's unknown observation-noise precision by variational message passing.

A scalar random walk ``x_{t+1} = x_t + q_t`` observed as ``y_t = x_t + r_t`` with
``r_t ~ N(0, τ⁻¹)`` and τ unknown, ``τ ~ Gamma(1, 1)``: each sweep smooths the chain with
the current ``E[τ]`` (forward–backward) and then updates ``q(τ)`` from the smoothed
marginals (structured mean field ``q(x₀..x_T) q(τ)``).

Run: ``python examples/unknown_noise.py [--steps 200] [--sweeps 30]
[--plot docs/img/unknown_noise.png]``
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph import (
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
)
from fgraph.core import compile
from fgraph.factors.vmp import GammaPrior, GaussianMeanPrecision
from fgraph.variables import PrecisionVariable


def build(y: np.ndarray, q: float) -> tuple[FactorGraph, list[Message]]:
    g = FactorGraph("unknown_noise")
    tau = PrecisionVariable("tau")
    g.add(GammaPrior("tau_prior", tau, 1.0, 1.0))
    xs = [GaussianVariable(f"x{t}", 1) for t in range(len(y))]
    g.add(GaussianPrior("prior", xs[0], np.zeros(1), np.eye(1) * 10.0))
    for t, x in enumerate(xs):
        if t:
            g.add(LinearGaussian(f"trans{t}", x, [xs[t - 1]], [np.eye(1)], np.eye(1) * q))
        yv = GaussianVariable(f"y{t}", 1)
        g.add(Evidence(f"y{t}=", yv, y[t:t + 1]), GaussianMeanPrecision(f"obs{t}", yv, x, tau))
    T = len(y)
    steps = [Message("tau_prior", "tau"), Message("prior", "x0")]
    for t in range(T):  # forward
        steps.append(Message(f"obs{t}", f"x{t}"))
        if t + 1 < T:
            steps.append(Message(f"trans{t + 1}", f"x{t + 1}"))
    steps += [Message(f"trans{t + 1}", f"x{t}") for t in reversed(range(T - 1))]  # backward
    steps += [Message(f"obs{t}", "tau") for t in range(T)]  # then q(τ)
    return g, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--sweeps", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    q, tau_true = 0.05, 4.0
    x = np.cumsum(rng.normal(0, np.sqrt(q), args.steps))
    y = x + rng.normal(0, 1 / np.sqrt(tau_true), args.steps)
    g, steps = build(y, q)
    history = []
    for k in range(1, args.sweeps + 1):  # one eager run per sweep count, for the history
        res = compile(g, Schedule(steps, max_iter=k, tol=0.0)).run_eager()
        b = res.belief("tau")
        history.append((float(b.mean), float(np.sqrt(b.shape) / b.rate)))
        if k > 1 and abs(history[-1][0] - history[-2][0]) < 1e-10:
            break
    m = res.stacked_beliefs([f"x{t}" for t in range(args.steps)]).mean[:, 0]
    print(f"true τ {tau_true}; learned E[τ] = {history[-1][0]:.3f} ± {history[-1][1]:.3f} "
          f"after {len(history)} sweeps (first sweep {history[0][0]:.3f})")
    print(f"state RMSE {np.sqrt(np.mean((m - x) ** 2)):.3f} "
          f"(observations {np.sqrt(np.mean((y - x) ** 2)):.3f})")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
        a1.plot(y, ".", color="0.6", ms=3, label="y")
        a1.plot(x, "k-", label="truth")
        a1.plot(m, "C1-", label="smoothed mean (VMP)")
        a1.set_xlabel("t")
        a1.legend(fontsize=7)
        h = np.array(history)
        a2.errorbar(np.arange(1, len(h) + 1), h[:, 0], h[:, 1], fmt="C0o-", ms=3,
                    label="E[τ] ± sd")
        a2.axhline(tau_true, color="k", ls="--", label="true τ")
        a2.set_xlabel("sweep")
        a2.set_ylabel("noise precision τ")
        a2.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
