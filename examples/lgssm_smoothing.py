"""Track a constant-velocity target: filter and smooth a 2-D LGSSM on the declared graph.

Run: ``python examples/lgssm_smoothing.py [--steps 200] [--seed 0]``
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph_models import lgssm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q, R = 1e-3 * np.eye(4), 0.25 * np.eye(2)
    x = np.array([0.0, 0.0, 1.0, 0.5])
    truth, ys = [], []
    for _ in range(args.steps):
        truth.append(x)
        ys.append(C @ x + rng.multivariate_normal(np.zeros(2), R))
        x = A @ x + rng.multivariate_normal(np.zeros(4), Q)
    truth, y = np.array(truth), np.array(ys)
    m0, P0 = np.zeros(4), np.eye(4)
    mf, _ = lgssm.filter(y, A, C, Q, R, m0, P0)
    ms, Ps = lgssm.smooth(y, A, C, Q, R, m0, P0)

    def rmse(positions):
        return float(np.sqrt(np.mean(np.sum((positions - truth[:, :2]) ** 2, axis=1))))

    print(f"position RMSE  raw observations {rmse(y):.3f}  "
          f"filter {rmse(mf[:, :2]):.3f}  smoother {rmse(ms[:, :2]):.3f}")
    print(f"final smoothed position {ms[-1, :2].round(3)} ± {np.sqrt(np.diag(Ps[-1])[:2]).round(3)}"
          f"  (truth {truth[-1, :2].round(3)})")


if __name__ == "__main__":
    main()
