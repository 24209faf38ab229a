"""A 1-D point mass reaches a goal by active inference: plan (backward–forward schedule with
Decide steps), act, observe, update the belief; repeat.

Run: ``python examples/point_mass_goal.py [--steps 60] [--goal 1.0] [--horizon 10]``
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph_models import point_mass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--goal", type=float, default=1.0)
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    first = point_mass.plan(np.zeros(2), 1e-4 * np.eye(2), args.goal, T=args.horizon)
    print("first plan u* =", np.round(first.u, 3))
    run = point_mass.simulate(args.steps, 0.0, args.goal, args.horizon, args.seed)
    for t in range(0, args.steps + 1, max(1, args.steps // 10)):
        u = run["control"][t] if t < args.steps else float("nan")
        print(f"t={t:3d}  position {run['position'][t]:+.3f}  control {u:+.3f}")


if __name__ == "__main__":
    main()
