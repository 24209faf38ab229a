"""Where does a method's estimation cost come from? A ray-traced closed loop, recorded.

Runs ``--methods`` × ``--seeds`` on the ray-traced sensor with the learned F_loc and CKM of a
pipeline run folder (``isac reproduce ... --out RUN``), records the trajectories and prints,
per run, J_est split into its measurement part ½ (y − l)ᵀ Q_goal (y − l) and its tracking part
½ (l − y_des)ᵀ Q_goal (l − y_des) (l the true position; the two do not add up exactly, the
cross term is left out), the mean k, and per segment of ``--segment`` steps the squared
tracking error, the squared belief error and the median k.

    PYTHONPATH=. python3 benchmarks/closed_loop_breakdown.py --run runs/quick --seeds 0,1
"""

from __future__ import annotations

import argparse
import glob

import numpy as np

from fgraph_models.isac import IsacConfig
from fgraph_models.isac.learning.callbacks import load_ckm
from fgraph_models.isac.model.closed_loop import RunSpec, simulate
from fgraph_models.isac.sensors import make_sensor


def _one(pattern: str) -> str:
    found = sorted(glob.glob(pattern))
    if len(found) != 1:
        raise ValueError(f"expected one folder matching {pattern!r}, found {found}")
    return found[0]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a pipeline run folder")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--methods", default="aif,fixed_k_400")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--segment", type=int, default=20)
    args = parser.parse_args(argv)
    models = _one(f"{args.run}/stages/training/*/models")
    data = _one(f"{args.run}/stages/dataset/*")
    config = IsacConfig(n_steps=args.steps)
    sensor = make_sensor("raytraced", models_dir=models, data_dir=data, threads=1)
    ckm = load_ckm(models, config.subcarriers)
    runs = [RunSpec(int(s), m, config.horizon) for s in args.seeds.split(",")
            for m in args.methods.split(",")]
    res = simulate(runs, config, sensor, ckm, record=True, progress=True)
    desired = config.desired_positions(args.steps)[1:]
    q = np.asarray(config.q_goal, float)

    def cost(d: np.ndarray) -> np.ndarray:
        return 0.5 * np.einsum("...i,ij,...j->...", d, q, d)

    seg = args.segment
    for i, run in enumerate(runs):
        y, pos = res.observations[i], res.states[i, 1:, :2]
        belief = res.beliefs[i, 1:, :2]
        print(f"seed {run.seed} {run.method}: J_est {cost(y - desired).sum():.2f} (measurement "
              f"{cost(y - pos).sum():.2f}, tracking {cost(pos - desired).sum():.2f}), mean k "
              f"{res.k[i].mean():.0f}")
        cuts = range(0, args.steps, seg)
        print("  tracking err² per segment", np.round(
            [((pos - desired) ** 2).sum(-1)[j:j + seg].mean() for j in cuts], 2).tolist())
        print("  belief err²   per segment", np.round(
            [((belief - pos) ** 2).sum(-1)[j:j + seg].mean() for j in cuts], 2).tolist())
        print("  x at segment start       ", np.round(pos[list(cuts), 0], 1).tolist())
        print("  median k per segment     ", [int(np.median(res.k[i][j:j + seg])) for j in cuts])


if __name__ == "__main__":
    main()
