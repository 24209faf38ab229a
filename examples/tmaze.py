"""pymdp's T-maze as a closed-loop active-inference agent on fgraph.aif.

Locations: 0 centre, 1 left arm, 2 right arm, 3 cue; the reward condition (left or right
rewarded, probability 0.98) is hidden and revealed only at the cue. Preferences +3 / -3 for
reward / loss, horizon 2, gamma = 16. Every one of the ``--trials`` seeded trials runs in one
batch (the trials are the agents' batch dimension): plan, act, observe, infer, plan, act.
A trial succeeds when the agent goes to the cue first and then to the rewarded arm.

    PYTHONPATH=. python3 examples/tmaze.py --trials 200
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from fgraph.aif import (
    action_marginals,
    all_policies,
    policy_posterior,
    predict_states,
    select_action,
)
from fgraph.aif.inference import infer_states
from fgraph.aif.pymdp import evaluate_policies

CUE, CENTRE = 3, 0


def tmaze_arrays(reward_prob: float = 0.98) -> tuple[list, list, list, list]:
    """A, B, C, D of pymdp's T-maze (the arrays of ``pymdp.legacy.envs.TMazeEnv``)."""
    A_loc = np.zeros((4, 4, 2))
    A_rew = np.zeros((3, 4, 2))  # 0 no outcome, 1 reward, 2 loss
    A_cue = np.zeros((2, 4, 2))
    for loc in range(4):
        for cond in range(2):
            A_loc[loc, loc, cond] = 1.0
            if loc in (0, 3):
                A_rew[0, loc, cond] = 1.0
            else:
                good = loc == cond + 1
                A_rew[1, loc, cond] = reward_prob if good else 1 - reward_prob
                A_rew[2, loc, cond] = 1 - reward_prob if good else reward_prob
            if loc == 3:
                A_cue[cond, loc, cond] = 1.0
            else:
                A_cue[:, loc, cond] = 0.5
    B_loc = np.zeros((4, 4, 4))
    for u in range(4):
        B_loc[u, :, u] = 1.0  # go to location u from anywhere
    B_cond = np.eye(2)[:, :, None]
    C = [np.zeros(4), np.array([0.0, 3.0, -3.0]), np.zeros(2)]
    D = [np.eye(4)[CENTRE], np.full(2, 0.5)]
    return [A_loc, A_rew, A_cue], [B_loc, B_cond], C, D


def run_trials(trials: int, mode: str, alpha: float = 16.0, seed: int = 0,
               epistemic: bool = True) -> dict:
    """Closed-loop runs of ``trials`` agents; returns the success rate, how often the cue came
    first and how many ties deterministic selection met. ``epistemic=False`` plans by
    utility alone (the state information gain left out)."""
    A, B, C, D = tmaze_arrays()
    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    cond = rng.integers(2, size=trials)
    loc = np.full(trials, CENTRE)
    policies = all_policies([4, 1], 2)
    prior = [np.broadcast_to(d, (trials, d.size)) for d in D]
    actions, ties = [], 0
    for _step in range(2):
        obs = [_sample(A_m, loc, cond, rng) for A_m in A]
        qs = infer_states(A, obs, prior)
        terms, _ = evaluate_policies(A, B, C, qs, policies, gamma=16.0, terms=True)
        G = terms.efe if epistemic else -terms.utility
        q_pi = policy_posterior(G, 16.0)
        marg = action_marginals(q_pi, policies, [4, 1])
        key, sub = jax.random.split(key)
        choice = select_action(marg, mode, alpha=alpha, key=sub)
        ties += int(np.asarray(choice.tied[:, 0]).sum())
        act = np.asarray(choice.action)
        actions.append(act[:, 0])
        loc = act[:, 0].copy()
        prior = predict_states(B, qs, act)
    first, second = actions
    success = (first == CUE) & (second == cond + 1)
    return {"success": float(success.mean()), "cue_first": float((first == CUE).mean()),
            "ties": ties, "trials": trials}


def _sample(A_m: np.ndarray, loc: np.ndarray, cond: np.ndarray, rng: np.random.Generator
            ) -> np.ndarray:
    p = A_m[:, loc, cond].T  # (trials, o)
    return (rng.random(len(loc))[:, None] > np.cumsum(p, axis=1)).sum(1)


def planning_graph_dot() -> str:
    """The T-maze's planning graph (one step, the EFE decision), as DOT."""
    from fgraph.aif.graph import planning_graph
    from fgraph.render import to_dot
    A, B, C, D = tmaze_arrays()
    graph, schedule = planning_graph(A, B, C, D, horizon=2)
    return to_dot(graph, schedule)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dot", help="write the planning graph's DOT here")
    args = ap.parse_args()
    for mode in ("deterministic", "stochastic"):
        r = run_trials(args.trials, mode, seed=args.seed)
        print(f"{mode:13s}: cue then rewarded arm in {r['success']:.1%} of {r['trials']} trials "
              f"(cue first {r['cue_first']:.1%}; ties met {r['ties']})")
    if args.dot:
        with open(args.dot, "w") as fh:
            fh.write(planning_graph_dot())
        print(f"planning graph written to {args.dot}")


if __name__ == "__main__":
    main()
