"""A 3 x 3 grid world with a goal preference, planned by expected free energy on fgraph.aif.

One state factor (the cell, 9 states), five actions (stay, up, down, left, right; walls keep
the agent in place), one observation modality that reports the cell correctly with
probability 0.9 (else a uniformly random other cell), and a goal preference: the
log-preference of seeing a cell is minus its Manhattan distance to the goal (bottom right).
The agent starts top left and plans over 3 steps (125 policies) with the planning graph
compiled by fgraph.core (``GraphPlanner``), acting, observing and inferring in a closed loop
for ``--trials`` seeded episodes. Moving right and moving down often tie (both shorten the
distance): the ties are counted and reported, and selection then takes the lower index.

    PYTHONPATH=. python3 examples/grid_world.py [--trials 50] [--dot grid.dot]
"""

from __future__ import annotations

import argparse

import numpy as np

from fgraph.aif import all_policies, predict_states
from fgraph.aif.inference import infer_states
from fgraph.aif.pymdp import from_arrays
from fgraph.render import to_dot

SIDE = 3
MOVES = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]  # stay, up, down, left, right
START, GOAL = 0, SIDE * SIDE - 1


def grid_arrays(accuracy: float = 0.9) -> tuple[list, list, list, list]:
    n = SIDE * SIDE
    A = np.full((n, n), (1 - accuracy) / (n - 1))
    np.fill_diagonal(A, accuracy)
    B = np.zeros((n, n, len(MOVES)))
    for s in range(n):
        r, c = divmod(s, SIDE)
        for u, (dr, dc) in enumerate(MOVES):
            rr, cc = r + dr, c + dc
            nxt = rr * SIDE + cc if 0 <= rr < SIDE and 0 <= cc < SIDE else s
            B[nxt, s, u] = 1.0
    gr, gc = divmod(GOAL, SIDE)
    C = np.array([-float(abs(r - gr) + abs(c - gc)) for r, c in map(lambda s: divmod(s, SIDE),
                                                                       range(n))])
    return [A], [B], [C], [np.eye(n)[START]]


def run(trials: int, steps: int = 6, horizon: int = 3, seed: int = 0) -> dict:
    A, B, C, D = grid_arrays()
    planner = from_arrays(A, B, C, D, horizon=horizon)
    policies = all_policies([len(MOVES)], horizon)
    rng = np.random.default_rng(seed)
    cell = np.full(trials, START)
    qs = [np.broadcast_to(D[0], (trials, D[0].size))]
    arrived = np.full(trials, -1)
    tied_total = 0
    for t in range(steps):
        obs = (rng.random(trials)[:, None] > np.cumsum(A[0][:, cell].T, axis=1)).sum(1)
        qs = infer_states(A, [obs], qs)
        actions = np.empty(trials, dtype=int)
        ties = 0
        for i in range(trials):  # the planner's batch runs over the policies
            _, _, choice = planner.plan([np.asarray(qs[0][i])], policies)
            actions[i] = int(choice.action[0])
            ties += int(choice.tied[0])
        tied_total += ties
        cell = np.argmax(B[0][:, cell, actions], axis=0)
        qs = predict_states(B, qs, actions[:, None])
        arrived[(cell == GOAL) & (arrived < 0)] = t + 1
    return {"reached": float((arrived > 0).mean()),
            "median_steps": float(np.median(arrived[arrived > 0])) if (arrived > 0).any()
            else float("nan"), "ties": tied_total, "graph": planner.graph,
            "schedule": planner.schedule}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dot", help="write the planning graph's DOT here")
    args = ap.parse_args()
    r = run(args.trials, seed=args.seed)
    print(f"goal reached within 6 steps in {r['reached']:.0%} of {args.trials} episodes "
          f"(median {r['median_steps']:.0f} steps; the shortest path is 4; ties met "
          f"{r['ties']})")
    if args.dot:
        with open(args.dot, "w") as fh:
            fh.write(to_dot(r["graph"], r["schedule"]))
        print(f"planning graph written to {args.dot}")


if __name__ == "__main__":
    main()
