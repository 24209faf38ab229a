"""The point-mass AIF example: planned controls vs the joint-Gaussian posterior, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import GaussianPrior, LinearGaussian
from fgraph_models import point_mass as pm


def dense_joint(graph, overrides):
    """Joint precision J and information h of a graph of Gaussian priors and linear-Gaussian
    factors, assembled densely (the brute-force oracle)."""
    names = list(graph.variables)
    dims = [graph.variables[n].dim for n in names]
    start = dict(zip(names, np.cumsum([0, *dims[:-1]])))
    n = sum(dims)
    J, h = np.zeros((n, n)), np.zeros(n)

    def sl(v):
        return slice(start[v], start[v] + graph.variables[v].dim)

    for f in graph.factors.values():
        p = f.with_params(**overrides.get(f.name, {})) if f.name in overrides else f.prepared
        if isinstance(f, GaussianPrior):
            msg = p.message
            W = msg.prec if hasattr(msg, "prec") else np.linalg.inv(msg.cov)
            e = msg.eta if hasattr(msg, "eta") else W @ msg.mean
            J[sl(f.edges[0]), sl(f.edges[0])] += W
            h[sl(f.edges[0])] += e
        elif isinstance(f, LinearGaussian):
            blocks = [np.eye(graph.variables[f.edges[0]].dim)] + [-A for A in p.matrices]
            M = np.zeros((blocks[0].shape[0], n))
            for v, blk in zip(f.edges, blocks):
                M[:, sl(v)] = blk
            Qi = np.linalg.inv(p.noise_cov)
            J += M.T @ Qi @ M
            h += M.T @ Qi @ p.offset
        else:
            raise AssertionError(type(f))
    return np.linalg.solve(J, h), sl


@pytest.mark.parametrize("T", [1, 4, 10])
def test_planned_controls_are_the_joint_posterior_means(T):
    mean, cov, goal = np.array([0.2, -0.1]), np.diag([1e-3, 2e-3]), 1.0
    plan = pm.plan(mean, cov, goal, T=T)
    graph = pm.build_graph(T)
    overrides = {"belief": {"mean": mean, "cov": cov}}
    for t in range(1, T + 1):
        overrides[f"goal{t}"] = {"mean": [goal]}
    post, sl = dense_joint(graph, overrides)
    expected = np.array([post[sl(f"u{t}")][0] for t in range(T)])
    np.testing.assert_allclose(plan.u, expected, rtol=0, atol=1e-9)


def test_batched_plans_equal_looped_plans():
    means = np.array([[0.0, 0.0], [0.5, 0.1], [-1.0, 0.3]])
    goals = np.array([1.0, -0.5, 2.0])
    batch = pm.plan(means, np.eye(2) * 1e-3, goals, T=6)
    for i in range(3):
        one = pm.plan(means[i], np.eye(2) * 1e-3, goals[i], T=6)
        np.testing.assert_allclose(batch.u[i], one.u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.predicted[i], one.predicted, rtol=0, atol=1e-12)


def test_closed_loop_reaches_the_goal_reproducibly():
    a = pm.simulate(80, start=0.0, goal=1.0, seed=3)
    b = pm.simulate(80, start=0.0, goal=1.0, seed=3)
    np.testing.assert_array_equal(a["position"], b["position"])
    assert abs(a["position"][-20:].mean() - 1.0) < 0.1
    assert abs(a["position"][0] - 0.0) < 1e-12


def test_bad_input():
    with pytest.raises(ValueError, match=r"point_mass.plan: cov"):
        pm.plan(np.zeros(2), -np.eye(2), 1.0)
    with pytest.raises(ValueError, match=r"point_mass.plan: T"):
        pm.plan(np.zeros(2), np.eye(2), 1.0, T=0)
    with pytest.raises(ValueError, match=r"PointMassConfig: dt"):
        pm.PointMassConfig(dt=-1.0)
