"""Graphs the rendering tests draw: a tiny Gaussian one and a T-maze planning graph."""

from __future__ import annotations

import numpy as np

from fgraph import (
    CategoricalPrior,
    Decide,
    DiscreteTransition,
    DiscreteVariable,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
)

LOCATIONS = (0, 1, 2, 3)  # centre, left arm, right arm, cue


def tiny() -> FactorGraph:
    x, y = GaussianVariable("x", 1), GaussianVariable("y", 1)
    g = FactorGraph("tiny")
    g.add(GaussianPrior("prior", x, [0.0], [[1.0]]),
          LinearGaussian("obs", y, [x], [np.eye(1)], np.eye(1)), Evidence("y=", y, [1.0]))
    return g


def tmaze(T: int = 3) -> FactorGraph:
    """A T-maze planner: location s_t (centre, left, right, cue), the action a_t (the target
    location) allowed from s_t (``allowed{t}``: from an arm only staying is possible), the
    move to s_{t+1} = a_t (``move{t}``), a habit prior over actions, and at every slice the
    observation o_t of the location (``see{t}``) with a preference prior on it; o_0 is
    observed."""
    n = len(LOCATIONS)
    eye = np.log(np.clip(np.eye(n), 1e-300, None))
    allowed = np.full((n, n), 1.0 / n)
    allowed[1:3] = np.eye(n)[1:3].clip(1e-12)
    allowed /= allowed.sum(axis=1, keepdims=True)
    start = np.eye(n)[0].clip(1e-12)
    see = np.log(0.9 * np.eye(n) + 0.1 / n)
    g = FactorGraph(f"tmaze_T{T}")
    s0, o0 = DiscreteVariable("s0", LOCATIONS), DiscreteVariable("o0", LOCATIONS)
    g.add(CategoricalPrior("D", s0, np.log(start / start.sum())),
          DiscreteTransition("see0", o0, s0, see), Evidence("o0=", o0, 0))

    def time_slice(g: FactorGraph, t: int, s: DiscreteVariable) -> DiscreteVariable:
        a = DiscreteVariable(f"a{t}", LOCATIONS)
        s_next = DiscreteVariable(f"s{t + 1}", LOCATIONS)
        o = DiscreteVariable(f"o{t + 1}", LOCATIONS)
        g.add(DiscreteTransition(f"allowed{t}", a, s, np.log(allowed)),
              CategoricalPrior(f"habit{t}", a, np.log(np.full(n, 1.0 / n))),
              DiscreteTransition(f"move{t}", s_next, a, eye),
              DiscreteTransition(f"see{t + 1}", o, s_next, see),
              CategoricalPrior(f"C{t + 1}", o, np.log(np.array([0.1, 0.4, 0.1, 0.4]))))
        return s_next

    g.unroll(time_slice, T, s0)
    return g.validate()


def tmaze_passes(T: int = 3) -> list[tuple[str, Schedule]]:
    """Backward from the preferences, then forward deciding each action."""
    backward: list = []
    for t in range(T, 0, -1):
        backward += [Message(f"C{t}", f"o{t}"), Message(f"see{t}", f"s{t}")]
        if t < T:
            backward.append(Message(f"allowed{t}", f"s{t}"))
        backward += [Message(f"move{t - 1}", f"a{t - 1}"), Message(f"habit{t - 1}", f"a{t - 1}")]
    forward: list = [Message("D", "s0"), Message("see0", "s0")]
    for t in range(T):
        forward += [Message(f"allowed{t}", f"a{t}"), Decide(f"a{t}"),
                    Message(f"move{t}", f"s{t + 1}")]
    return [("backward", Schedule(tuple(backward))), ("forward", Schedule(tuple(forward)))]
