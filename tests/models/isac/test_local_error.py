"""Local sensor error (bias, spread, RMSE over noise draws) and Spearman's ρ, against closed
forms, Monte Carlo tolerances and scipy's independent implementation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fgraph_models.isac.sensors.local_error import local_errors, rank_correlation


class BiasedSensor:
    """y = l + b(l) + σ·ε with a position-dependent bias b(l) = (0.1 lx, −0.5), Σ = s² I."""

    sigma, reported = 0.3, 0.7

    def measure(self, positions, k, rng):
        positions = np.asarray(positions)
        bias = np.column_stack([0.1 * positions[:, 0], np.full(len(positions), -0.5)])
        y = positions + bias + self.sigma * rng.standard_normal(positions.shape)
        return y, np.tile(self.reported ** 2 * np.eye(2), (len(positions), 1, 1))


def test_local_errors_match_the_closed_form_within_monte_carlo_error():
    pos = np.array([[0.0, 0.0], [10.0, 2.0], [-20.0, 1.0]])
    draws = 4000
    out = local_errors(BiasedSensor(), pos, 200, draws, np.random.default_rng(3))
    bias = np.column_stack([0.1 * pos[:, 0], np.full(3, -0.5)])
    s = BiasedSensor.sigma
    se = s / np.sqrt(draws)  # standard error of a mean over draws, per axis
    np.testing.assert_allclose(out.bias, bias, atol=5 * se)
    # E‖err‖² = ‖b‖² + 2σ²; E‖err − mean‖² = 2σ² (1 − 1/draws)
    np.testing.assert_allclose(out.rmse, np.sqrt((bias ** 2).sum(1) + 2 * s ** 2), rtol=0.02)
    np.testing.assert_allclose(out.spread, np.sqrt(2) * s, rtol=0.03)
    np.testing.assert_allclose(out.sigma, BiasedSensor.reported, rtol=1e-12)


class DrawsSensor(BiasedSensor):
    """The same sensor with ``measure_draws`` (as the ray-traced one): it must be preferred."""

    def __init__(self):
        self.calls = []

    def measure_draws(self, positions, k, rng, draws):
        self.calls.append((len(positions), draws, np.array(k)))
        y, _ = self.measure(np.repeat(positions, draws, axis=0), np.repeat(k, draws), rng)
        return y.reshape(len(positions), draws, 2), np.full((len(positions), draws, 2),
                                                            self.reported ** 2)


def test_measure_draws_is_used_when_the_sensor_has_it():
    sensor = DrawsSensor()
    out = local_errors(sensor, np.zeros((4, 2)), np.array([50, 100, 150, 200]), 5,
                       np.random.default_rng(0))
    assert len(sensor.calls) == 1 and sensor.calls[0][:2] == (4, 5)
    np.testing.assert_array_equal(sensor.calls[0][2], [50, 100, 150, 200])
    assert out.rmse.shape == (4,) and out.bias.shape == (4, 2)


@pytest.mark.parametrize(("positions", "draws", "match"), [
    (np.zeros((3,)), 2, "shape"), (np.zeros((0, 2)), 2, "shape"), (np.zeros((2, 2)), 0, "draws"),
])
def test_bad_input_is_named(positions, draws, match):
    with pytest.raises(ValueError, match=match):
        local_errors(BiasedSensor(), positions, 200, draws, np.random.default_rng(0))


def test_rank_correlation_by_hand_and_against_scipy():
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # ranks (1, 2, 3) and (2, 3, 1): ρ = 1 − 6·Σd²/(n(n²−1)) = 1 − 6·6/24 = −0.5
    assert rank_correlation([1, 2, 3], [2, 3, 1]) == pytest.approx(-0.5)
    rng = np.random.default_rng(5)
    k = rng.choice([200, 250, 300], size=200)  # many ties, as chosen k are
    err = rng.random(200) + 0.001 * k
    assert rank_correlation(k, err) == pytest.approx(stats.spearmanr(k, err).statistic,
                                                     rel=1e-12)
    assert rank_correlation(np.full(5, 200), np.arange(5)) is None
    with pytest.raises(ValueError, match="length"):
        rank_correlation([1, 2], [1, 2])


def test_k_trace_points_are_evenly_spread_steps_of_the_run():
    from fgraph_models.isac.experiments.pipeline.stages import k_trace_points

    steps = k_trace_points(1000, 201)
    assert steps[0] == 1 and steps[-1] == 1000 and len(steps) == 201
    assert set(np.diff(steps)) <= {4, 5, 6}  # evenly spaced, rounded
    np.testing.assert_array_equal(k_trace_points(4, 5), [1, 2, 3, 4])  # no more than N
