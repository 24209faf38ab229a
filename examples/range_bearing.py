"""Track a target in the street canyon from the base station at (−32, 12) by range and bearing:
extended, unscented and iterated extended smoothers on the declared graph, against the truth.

Run: ``python examples/range_bearing.py [--steps 60] [--seed 1] [--eager]
[--plot docs/img/range_bearing.png]``
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph_models import range_bearing as rb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plot", default=None, help="write the figure to this file")
    ap.add_argument("--eager", action="store_true", help="run without jax.jit (no compile)")
    args = ap.parse_args()
    kw = {"eager": args.eager}
    R = np.diag([1.0 ** 2, 0.05 ** 2])  # 1 m in range, 0.05 rad (2.9°) in bearing
    truth, y = rb.simulate(args.steps, np.random.default_rng(args.seed), R=R)
    m0, P0 = np.array([1.0, -1.0, 5.0, 0.0]), np.diag([4.0, 4.0, 1.0, 1.0])
    runs = {
        "EKF (filter)": rb.filter(y, m0, P0, R, **kw)[0],
        "extended smoother": rb.smooth(y, m0, P0, R, **kw)[0],
        "unscented smoother": rb.smooth(y, m0, P0, R, method="unscented", alpha=0.5, **kw)[0],
    }
    m_it, _, sweeps = rb.iterated_smooth(y, m0, P0, R, max_iter=30, tol=1e-9, eager=True)
    runs[f"iterated extended smoother ({int(sweeps)} sweeps)"] = m_it
    s = np.asarray(rb.BASE_STATION)
    raw = s + y[:, :1] * np.stack([np.cos(y[:, 1]), np.sin(y[:, 1])], -1)

    def rmse(p):
        return float(np.sqrt(np.mean(np.sum((p - truth[:, :2]) ** 2, axis=1))))

    print(f"position RMSE  raw observations {rmse(raw):.3f} m")
    for name, m in runs.items():
        print(f"               {name}: {rmse(m[:, :2]):.3f} m")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(*truth[:, :2].T, "k-", lw=2, label="truth")
        ax.plot(*raw.T, ".", color="0.6", ms=4, label="observations (range, bearing)")
        for (name, m), style in zip(runs.items(), ["C0:", "C1-", "C2--", "C3-"]):
            ax.plot(*m[:, :2].T, style, label=name)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"range-bearing tracking from the base station at {rb.BASE_STATION}")
        ax.legend(fontsize=7)
        ax.set_aspect("equal", adjustable="datalim")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
