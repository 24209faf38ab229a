"""Analytic sensor: CRLB against a brute-force Fisher information, geometry, blockage, sampling."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgraph_models.isac.sensors import RowStreams, Sensor, make_sensor
from fgraph_models.isac.sensors.analytic import (
    SPEED_OF_LIGHT,
    AnalyticSensor,
    AnalyticSensorModel,
)

K = (50, 100, 150, 200, 250, 300, 350, 400)


def _fisher_brute_force(model: AnalyticSensorModel, distance: float, cosine: float, k: int):
    """FIM of (d, u) from the noiseless array × subcarrier signal, by finite differences.

    s[m, n] = a · exp(−j2π f_n d / c) · exp(jπ m u), complex noise of variance 1/ρ per entry;
    the nuisance phase of a is handled by projecting out ∂s/∂φ = j s.
    """
    rho = model.snr_per_subcarrier(np.array([distance]))[0]
    m = np.arange(model.n_antennas) - (model.n_antennas - 1) / 2
    f = (np.arange(k) - (k - 1) / 2) * model.subcarrier_spacing_hz

    def signal(d, u):
        return np.exp(-2j * np.pi * f[None, :] * d / SPEED_OF_LIGHT) * np.exp(
            1j * np.pi * m[:, None] * u)

    h_d, h_u = 1e-4, 1e-7
    ds = (signal(distance + h_d, cosine) - signal(distance - h_d, cosine)) / (2 * h_d)
    du = (signal(distance, cosine + h_u) - signal(distance, cosine - h_u)) / (2 * h_u)
    dphi = 1j * signal(distance, cosine)
    grads = [ds.ravel(), du.ravel(), dphi.ravel()]
    fim = np.array([[2 * rho * np.real(np.vdot(a, b)) for b in grads] for a in grads])
    return np.linalg.inv(fim)[:2, :2]  # CRLB of (d, u) with the phase as nuisance


@pytest.mark.parametrize("k", [50, 200])
def test_crlb_matches_brute_force_fisher_information(k):
    model = AnalyticSensorModel()
    distance, cosine = 60.0, 0.4
    crlb = _fisher_brute_force(model, distance, cosine, k)
    var_d, var_u = model.crlb_range_angle(np.array([distance]), np.array([k]))
    np.testing.assert_allclose(var_d[0], crlb[0, 0], rtol=1e-5)
    np.testing.assert_allclose(var_u[0], crlb[1, 1], rtol=1e-5)
    assert abs(crlb[0, 1]) < 1e-6 * np.sqrt(crlb[0, 0] * crlb[1, 1])  # centred: decoupled


def test_snr_link_budget_by_hand():
    model = AnalyticSensorModel()
    # 23 dBm − 10 log10(400) − FSPL(100 m, 3 GHz) − (−174 + 10 log10(250 kHz))
    fspl = 20 * np.log10(4 * np.pi * 100.0 * 3e9 / SPEED_OF_LIGHT)
    snr_db = 23 - 10 * np.log10(400) - fspl + 174 - 10 * np.log10(250e3)
    np.testing.assert_allclose(model.snr_per_subcarrier(np.array([100.0]))[0],
                               10 ** (snr_db / 10), rtol=1e-12)


def test_covariance_is_the_jacobian_map_of_the_range_angle_crlb():
    model = AnalyticSensorModel(buildings=(), implementation_loss_db=0.0, street_x=None)
    pos = np.array([[10.0, -3.0]])
    bx, by, bz = model.bs_position

    def range_cosine(p):
        d = np.sqrt((p[0] - bx) ** 2 + (p[1] - by) ** 2 + (model.me_height - bz) ** 2)
        return np.array([d, (p[0] - bx) / d])

    h = 1e-6
    jac = np.column_stack([(range_cosine(pos[0] + h * e) - range_cosine(pos[0] - h * e)) / (2 * h)
                           for e in np.eye(2)])
    d = range_cosine(pos[0])[0]
    var_d, var_u = model.crlb_range_angle(np.array([d]), np.array([200]))
    fisher = jac.T @ np.diag([1 / var_d[0], 1 / var_u[0]]) @ jac
    np.testing.assert_allclose(model.covariance(pos, np.array([200]))[0],
                               np.linalg.inv(fisher), rtol=1e-6)


def test_loss_factors_scale_the_crlb():
    base = AnalyticSensorModel(buildings=(), implementation_loss_db=0.0, street_y=None)
    lossy = AnalyticSensorModel(buildings=(), implementation_loss_db=30.0, street_y=None)
    pos, k = np.array([[0.0, 0.0]]), np.array([100])
    np.testing.assert_allclose(lossy.covariance(pos, k), 1e3 * base.covariance(pos, k), rtol=1e-12)


def test_street_prior_is_added_in_information_form():
    free = AnalyticSensorModel(street_x=None)
    bounded = AnalyticSensorModel()
    pos = np.array([[40.0, 9.0], [0.0, -2.0]])  # ill-conditioned near the array line; benign
    k = np.array([50, 200])
    prior = np.diag(12.0 / np.array([120.0, 9.57 + 8.61]) ** 2)
    expected = np.linalg.inv(np.linalg.inv(free.covariance(pos, k)) + prior)
    np.testing.assert_allclose(bounded.covariance(pos, k), expected, rtol=1e-9)
    assert bounded.covariance(pos, k)[0, 1, 1] < (9.57 + 8.61) ** 2 / 12


def test_blockage_zero_in_los_large_behind_and_inside_buildings():
    model = AnalyticSensorModel()
    clear = model.blockage(np.array([[-20.0, 0.0], [0.0, -5.0]]))
    np.testing.assert_array_equal(clear, 0.0)
    shadow = model.blockage(np.array([[30.0, 8.0]]))  # behind building_4 as seen from the BS
    assert shadow[0] > 0.9
    indoors = model.blockage(np.array([[0.0, 20.0]]))
    assert indoors[0] > 0.99
    where = np.array([[30.0, 8.0]])
    nlos = AnalyticSensor(model).variances(where, [200])
    no_prior = AnalyticSensorModel(street_x=None)
    nlos = AnalyticSensor(no_prior).variances(where, [200])
    los = AnalyticSensor(AnalyticSensorModel(buildings=(), street_x=None)).variances(where, [200])
    np.testing.assert_allclose(nlos / los, 10 ** (model.nlos_loss_db * shadow[0] / 10), rtol=1e-9)


def test_variances_decrease_with_k_and_span_the_intended_regime():
    sensor = AnalyticSensor()
    x = np.linspace(-50, 50, 101)
    pos = np.column_stack([x, np.zeros_like(x)])
    var = np.stack([sensor.variances(pos, np.full(len(x), k)) for k in K])  # (|K|, n, 2)
    assert np.all(np.diff(var, axis=0) < 0)
    assert 1e-4 < var.min() < 0.01 and 1.0 < var.max() < 50.0
    mean_200 = var[K.index(200)].mean()
    assert 0.1 < mean_200 < 0.4  # the calibration target ~0.2 m² per axis (see the docs)


def test_measure_shapes_diagonal_and_full():
    pos = np.array([[0.0, 0.0], [20.0, -4.0], [-45.0, 2.0]])
    k = np.array([50, 200, 400])
    diag = AnalyticSensor()
    y, cov = diag.measure(pos, k, np.random.default_rng(0))
    assert y.shape == (3, 2) and cov.shape == (3, 2, 2)
    np.testing.assert_array_equal(cov[:, 0, 1], 0.0)
    full = AnalyticSensor(diagonal=False)
    _, cov_full = full.measure(pos, k, np.random.default_rng(0))
    np.testing.assert_allclose(np.diagonal(cov_full, axis1=1, axis2=2),
                               np.diagonal(cov, axis1=1, axis2=2), rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov_full) > 0)
    assert isinstance(diag, Sensor)


@pytest.mark.parametrize("diagonal", [True, False])
def test_samples_have_the_reported_mean_and_covariance(diagonal):
    sensor = AnalyticSensor(diagonal=diagonal)
    n = 20000
    pos = np.tile([[25.0, -2.0]], (n, 1))
    y, cov = sensor.measure(pos, np.full(n, 100), np.random.default_rng(1))
    sigma = cov[0]
    err = y - pos
    # mean within 5 standard errors; covariance entries within 5 standard errors
    se_mean = np.sqrt(np.diag(sigma) / n)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * se_mean)
    emp = np.cov(err.T)
    se_cov = np.sqrt((sigma**2 + np.outer(np.diag(sigma), np.diag(sigma))) / n)
    assert np.all(np.abs(emp - sigma) < 5 * se_cov)


def test_row_streams_make_each_run_independent_of_its_batch():
    sensor = AnalyticSensor()
    pos = np.array([[0.0, 0.0], [10.0, 1.0]])
    k = np.array([100, 300])
    streams = RowStreams([np.random.default_rng([s, 1]) for s in (3, 4)])
    together, _ = sensor.measure(pos, k, streams)
    alone = sensor.measure(pos[1:], k[1:], RowStreams([np.random.default_rng([4, 1])]))[0]
    np.testing.assert_array_equal(together[1:], alone)


def test_same_seed_same_numbers():
    sensor = AnalyticSensor()
    pos, k = np.array([[0.0, 0.0]]), np.array([200])
    a = sensor.measure(pos, k, np.random.default_rng(7))[0]
    b = sensor.measure(pos, k, np.random.default_rng(7))[0]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("positions", "k", "match"),
    [
        ([[0.0, 0.0]], [75], "k = 75"),
        ([[0.0, 0.0]], [50, 100], "k must have shape"),
        ([[0.0, 0.0, 0.0]], [50], "positions must have shape"),
        ([[np.nan, 0.0]], [50], "positions contain NaN"),
        ([[0.0, 12.0]], [50], "ambiguity line"),
    ],
)
def test_bad_input_names_the_argument(positions, k, match):
    with pytest.raises(ValueError, match=match):
        AnalyticSensor().measure(positions, k, np.random.default_rng(0))


def test_bad_rng_and_registry():
    with pytest.raises(ValueError, match="rng"):
        AnalyticSensor().measure([[0.0, 0.0]], [50], rng=0)
    assert isinstance(make_sensor("analytic"), AnalyticSensor)
    with pytest.raises(ValueError, match="unknown sensor 'nope'"):
        make_sensor("nope")
    with pytest.raises(ValueError, match="leading dimension"):
        RowStreams([np.random.default_rng(0)]).standard_normal((2, 2))


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-60, 60), y=st.floats(-8.6, 9.5), k=st.sampled_from(K))
def test_covariance_is_symmetric_positive_definite_across_the_street(x, y, k):
    cov = AnalyticSensor(diagonal=False).covariance([[x, y]], [k])[0]
    np.testing.assert_array_equal(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.all(np.diag(cov) < (9.57 + 8.61) ** 2 / 12)  # the street prior's cap
