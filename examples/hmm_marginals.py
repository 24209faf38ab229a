"""Posterior marginals of a 3-state HMM ("calm", "busy", "storm") by forward–backward.

Run: ``python examples/hmm_marginals.py [--steps 12] [--seed 0]``
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph_models import hmm

STATES = ("calm", "busy", "storm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    A = np.array([[0.90, 0.08, 0.02], [0.10, 0.80, 0.10], [0.05, 0.25, 0.70]])
    pi = np.array([0.6, 0.3, 0.1])
    rates = np.array([1.0, 4.0, 9.0])  # Poisson emission rates per state
    z = [rng.choice(3, p=pi)]
    for _ in range(args.steps - 1):
        z.append(rng.choice(3, p=A[z[-1]]))
    counts = rng.poisson(rates[np.array(z)])
    log_lik = counts[:, None] * np.log(rates) - rates  # up to a constant per step
    marg = hmm.posterior_marginals(np.log(pi), np.log(A), log_lik)
    print(" t  count  true    " + "  ".join(f"{s:>6}" for s in STATES))
    for t in range(args.steps):
        print(f"{t:2d}  {counts[t]:5d}  {STATES[z[t]]:6}  "
              + "  ".join(f"{p:6.3f}" for p in marg[t]))


if __name__ == "__main__":
    main()
