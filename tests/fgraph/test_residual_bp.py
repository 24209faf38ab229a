"""Residual belief propagation (:func:`fgraph.residual_schedule`): which messages a sweep
commits, and the fixed points it reaches, against independent numpy loopy BP and, for
Gaussian loops, the exact posterior means of the dense joint."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from fgraph import (
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Schedule,
    flooding_schedule,
    residual_schedule,
)
from fgraph.core import compile
from fgraph.core.result import NotConverged
from tests.fgraph.test_discrete_loopy import grid, reference_bp
from tests.models.test_point_mass import dense_joint


def _ising(J: float, h: np.ndarray) -> dict:
    return {"h": {"log_p": h}, "J": {"log_table": np.array([[J, -J], [-J, J]])}}


@pytest.mark.parametrize("updates", [1, 4])
def test_residual_bp_reaches_the_loopy_bp_fixed_point(updates):
    rng = np.random.default_rng(5)
    n, J = 3, 0.5
    field = rng.normal(0.0, 0.5, n * n)
    h = np.stack([-field, field], axis=-1)
    g = grid(n, rng)
    ref, ok = reference_bp(n, h, J, damping=0.0)
    assert ok
    program = compile(g, residual_schedule(g, updates=updates, tol=1e-13))
    for res in (program.run(_ising(J, h)), program.run_eager(_ising(J, h))):
        assert res.converged
        got = np.array([res.belief(f"x{i}").probs() for i in range(n * n)])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)


def test_residual_bp_converges_where_undamped_flooding_oscillates():
    # the frustrated grid of test_discrete_loopy: parallel flooding oscillates between two
    # message states; committing the largest residual first reaches the fixed point that
    # damped BP finds
    n, J = 3, -2.5
    h = 1e-3 * np.arange(n * n)[:, None] * np.array([-1.0, 1.0])
    g = grid(n, np.random.default_rng(0))
    with pytest.warns(NotConverged):
        flooding = compile(g, flooding_schedule(g, max_iter=200, tol=1e-10,
                                                parallel=True)).run(_ising(J, h))
    assert not flooding.converged
    with warnings.catch_warnings():
        warnings.simplefilter("error", NotConverged)
        res = compile(g, residual_schedule(g, updates=1, tol=1e-12)).run(_ising(J, h))
    ref, ok = reference_bp(n, h, J, damping=0.5)
    assert ok and res.converged
    got = res.stacked_beliefs([f"x{i}" for i in range(n * n)]).probs()
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)


def _first_sweep(n: int, h: np.ndarray, J: dict[tuple[int, int], float]) -> dict:
    """Every message of the first parallel sweep from uniform messages: the cavity of x_i is
    its field alone, so m_{i→j} ∝ Σ_{x_i} exp(h_i(x_i) + J_ij s(x_i) s(x_j))."""
    out = {}
    for (i, j), c in J.items():
        psi = np.exp(np.array([[c, -c], [-c, c]]))
        for a, b in ((i, j), (j, i)):
            m = psi.T @ np.exp(h[a])
            out[(a, b)] = m / m.sum()
    return out


@pytest.mark.parametrize("updates", [1, 3])
def test_a_sweep_commits_the_largest_changes_per_batch_element(updates):
    rng = np.random.default_rng(11)
    n = 3
    g = grid(n, rng, tied=False)
    edges = [tuple(int(x) for x in name[1:].split("_")) for name in g.factors
             if name.startswith("J")]
    couplings = {e: float(rng.uniform(-1.0, 1.0)) for e in edges}
    fields = rng.normal(0.0, 1.0, (2, n * n))  # two batch elements, different fields
    h = np.stack([-fields, fields], axis=-1)  # (2, V, 2)
    upd = {"h": {"log_p": h}}
    for (i, j), c in couplings.items():
        upd[f"J{i}_{j}"] = {"log_table": np.array([[c, -c], [-c, c]])}
    schedule = residual_schedule(g, updates=updates, max_iter=1, tol=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotConverged)
        res = compile(g, schedule).run(upd)
    for b in range(2):
        expected = _first_sweep(n, h[b], couplings)
        change = {e: np.abs(m - 0.5).max() for e, m in expected.items()}
        chosen = sorted(change, key=change.get, reverse=True)[:updates]
        for i, j in couplings:
            name = f"J{i}_{j}"
            for a, v in ((i, j), (j, i)):
                got = res.message(name, f"x{v}").probs()[b]
                want = expected[(a, v)] if (a, v) in chosen else np.full(2, 0.5)
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_gaussian_residual_bp_gives_the_exact_means_on_a_loop():
    rng = np.random.default_rng(9)
    a, b, c = (GaussianVariable(n, 2) for n in "abc")
    g = FactorGraph("gaussian-loop")
    for v in (a, b, c):
        g.add(GaussianPrior(f"p{v.name}", v, rng.standard_normal(2), np.eye(2)))
    for name, out, inp in (("ab", b, a), ("bc", c, b), ("ca", a, c)):
        g.add(LinearGaussian(name, out, [inp], [0.3 * rng.standard_normal((2, 2))], np.eye(2)))
    post, sl = dense_joint(g, {})
    program = compile(g, residual_schedule(g, updates=2, tol=1e-12))
    for res in (program.run(), program.run_eager()):
        assert res.converged
        for v in "abc":
            np.testing.assert_allclose(res.belief(v).mean, post[sl(v)], rtol=0, atol=1e-9)


def test_bad_residual_settings_are_refused():
    g = grid(2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="updates must be an int >= 1"):
        residual_schedule(g, updates=0)
    with pytest.raises(ValueError, match="residual applies to iterated parallel schedules"):
        Schedule(flooding_schedule(g).steps, max_iter=10, residual=2)
    with pytest.raises(ValueError, match="residual must be an int >= 0"):
        Schedule(flooding_schedule(g).steps, max_iter=10, parallel=True, residual=1.5)
    described = compile(g, residual_schedule(g, updates=3)).describe()
    assert "residual=3" in described
