"""fgraph.aif.graph: the planning graph's compiled forward pass under every policy against the
transition sums enumerated state by state, its EFE decision, and its rendering."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph.aif import all_policies
from fgraph.aif.graph import DecideByEFE, GraphPlanner, planning_graph
from fgraph.aif.pymdp import evaluate_policies, from_arrays
from fgraph.render import to_dot
from tests.fgraph.test_aif import random_pomdp, tmaze


def test_graph_rollout_against_enumeration_and_efe():
    A, B, C, qs = random_pomdp(20)
    pols = all_policies([2, 3], 2)
    planner = GraphPlanner(A, B, C, qs, 2)
    states = planner.predict(qs, pols)
    for p, pol in enumerate(pols):
        q = [np.array(x) for x in qs]
        for t in range(2):
            q = [np.array([sum(B[f][i, j, pol[t, f]] * q[f][j] for j in range(len(q[f])))
                           for i in range(len(q[f]))]) for f in range(2)]
            for f in range(2):
                np.testing.assert_allclose(states[t][f][p], q[f], rtol=0, atol=1e-12)
    terms, q_pi, _ = planner.plan(qs, pols)
    G, q_ref = evaluate_policies(A, B, C, qs, pols)
    np.testing.assert_allclose(terms.efe, G, atol=1e-10)
    np.testing.assert_allclose(q_pi, q_ref, atol=1e-10)


def test_tmaze_planning_graph_decides_the_cue_and_renders_the_decision():
    A, B, C, D = tmaze()
    graph, schedule = planning_graph(A, B, C, D, horizon=2)
    assert [st.variable for st in schedule if isinstance(st, DecideByEFE)] == ["u0_0", "u1_0"]
    dot = to_dot(graph, schedule)
    line = next(ln for ln in dot.splitlines() if ln.strip().startswith('"u0_0"'))
    # fgraph.render marks a decided variable with a double outline and writes the decision's
    # step number inside it
    step = 1 + next(i for i, st in enumerate(schedule) if isinstance(st, DecideByEFE))
    assert 'peripheries="2"' in line and f"<B>{step}</B>" in line
    # the observation factor of the last slice is drawn, joined to its observation
    assert '"A1_2" -- ' in dot and '"o1_2"' in dot
    assert ("A1_2", "o1_2") in {(f.name, v) for f in graph.factors.values() for v in f.edges}
    _, _, choice = from_arrays(A, B, C, D, horizon=2).plan(D, all_policies([4, 1], 2))
    assert int(choice.action[0]) == 3 and not bool(choice.tied[0])
    with pytest.raises(ValueError, match=r"D\[1\]: the distribution"):
        from_arrays(A, B, C, [D[0], np.array([0.5, 0.6])])


def _example(name):
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[2] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tmaze_closed_loop_success_rates():
    """The issue's criteria on 60 seeded trials (the example prints all 200): every trial
    deterministic, at least 90 % stochastic (alpha = 16), visit the cue then the rewarded arm."""
    tm = _example("tmaze")
    det = tm.run_trials(60, "deterministic", seed=1)
    sto = tm.run_trials(60, "stochastic", alpha=16.0, seed=1)
    assert det["success"] == 1.0 and det["ties"] == 0
    assert sto["success"] >= 0.9
    # without the epistemic term the agent has no reason to visit the cue: it fails often
    assert tm.run_trials(60, "deterministic", seed=1, epistemic=False)["success"] < 0.9
