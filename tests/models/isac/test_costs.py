"""Cost terms of Sec. II-C against hand-computed values; the run ledger."""

import numpy as np

from fgraph_models.isac.model.costs import (
    CostLedger,
    control_cost,
    estimation_cost,
    mean_std,
    sensing_cost,
)


def test_cost_terms_by_hand():
    R = np.diag([0.1, 0.2])
    assert control_cost(np.array([1.0, 2.0]), R) == 0.5 * (0.1 * 1 + 0.2 * 4)
    Q = np.array([[0.5, 0.1], [0.1, 0.5]])
    # d = (1, -2): dᵀ Q d = 0.5 + 4·0.5 − 2·2·0.1 = 2.1
    np.testing.assert_allclose(estimation_cost(np.array([1.0, -1.0]), np.array([0.0, 1.0]), Q),
                               0.5 * 2.1, rtol=1e-15)
    np.testing.assert_allclose(sensing_cost(np.array([50, 400]), 1e-6), [0.00125, 0.08])


def test_cost_terms_are_batched():
    u = np.arange(12.0).reshape(2, 3, 2)
    out = control_cost(u, np.eye(2))
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out, 0.5 * (u**2).sum(-1))


def test_ledger_sums_and_averages():
    led = CostLedger(2)
    Q, R = np.eye(2), np.eye(2)
    led.add_step(np.array([[1.0, 0], [0, 0]]), np.array([[1.0, 1], [0, 0]]), np.zeros(2),
                 np.array([100, 200]), np.array([1.0, 3.0]), Q, R, 1e-4)
    led.add_step(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2),
                 np.array([100, 100]), np.array([3.0, 5.0]), Q, R, 1e-4)
    out = led.per_run()
    np.testing.assert_allclose(out["J_ctrl"], [0.5, 0.0])
    np.testing.assert_allclose(out["J_est"], [1.0, 0.0])
    np.testing.assert_allclose(out["J_sens"], [0.5 + 0.5, 2.0 + 0.5])
    np.testing.assert_allclose(out["J"], out["J_est"] + out["J_ctrl"] + out["J_sens"])
    np.testing.assert_allclose(out["efe"], [2.0, 4.0])
    assert mean_std(np.array([1.0, 3.0])) == {"mean": 2.0, "std": 1.0}
