"""Analytic CKM: the same map as the analytic sensor; shared output checks; registry."""

import numpy as np
import pytest

from fgraph_models.isac.model.ckm import AnalyticCkm, check_ckm_output, make_ckm
from fgraph_models.isac.sensors.analytic import AnalyticSensor


def test_analytic_ckm_is_the_sensor_map():
    sensor = AnalyticSensor()
    ckm = AnalyticCkm(sensor)
    pos = np.array([[-40.0, 0.0], [0.0, 3.0], [45.0, -6.0]])
    k = np.array([50, 250, 400])
    var = ckm(pos, k)
    assert var.shape == (3, 2)
    _, cov = sensor.measure(pos, k, np.random.default_rng(0))
    np.testing.assert_array_equal(var, np.diagonal(cov, axis1=1, axis2=2))
    np.testing.assert_array_equal(AnalyticCkm()(pos, k), var)  # default model = default sensor


def test_ckm_fields_reach_the_model():
    pos, k = np.array([[0.0, 0.0]]), np.array([100])
    louder = AnalyticCkm(implementation_loss_db=35.0, street_x=None)(pos, k)
    np.testing.assert_allclose(AnalyticCkm(street_x=None)(pos, k) / louder, 10.0, rtol=1e-12)
    with pytest.raises(ValueError, match="not both"):
        AnalyticCkm(AnalyticSensor(), implementation_loss_db=1.0)


def test_ckm_rejects_k_outside_support():
    with pytest.raises(ValueError, match="outside the support"):
        AnalyticCkm()(np.zeros((1, 2)), np.array([60]))


@pytest.mark.parametrize(
    ("value", "match"),
    [(np.ones((3, 2)), "shape"), (np.array([[1.0, np.nan], [1, 1]]), "NaN"),
     (np.array([[1.0, -1.0], [1, 1]]), "non-positive"), (np.zeros((2, 2)), "non-positive")],
)
def test_check_ckm_output(value, match):
    with pytest.raises(ValueError, match=match):
        check_ckm_output(value, 2, "my_ckm")
    np.testing.assert_array_equal(check_ckm_output(np.ones((2, 2)), 2), np.ones((2, 2)))


def test_make_ckm():
    assert isinstance(make_ckm("analytic"), AnalyticCkm)
    with pytest.raises(ValueError, match="unknown CKM 'bogus'"):
        make_ckm("bogus")


def test_make_learned_reaches_the_learned_loader(tmp_path):
    pytest.importorskip("fgraph_models.isac.learning.callbacks")
    with pytest.raises(ValueError, match="missing"):  # the message names the folder
        make_ckm("learned", models_dir=tmp_path / "missing")
