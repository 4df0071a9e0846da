"""Sum-of-Gaussians model (paper eq. 4): evaluation, fit, choice of N."""
import json
import math

import numpy as np
import pytest

from scenes.errors import ConfigError
from estimators.depth.gaussians import (GaussianSumFit, fit_gaussian_sum, gaussian_sum,
                                        gaussian_sum_derivative, information_criteria)


def _scan(n=200):
    """An up-and-down calibration scan (each depth visited twice)."""
    return np.concatenate([np.linspace(-10, 10, n), np.linspace(10, -10, n)])


def test_gaussian_sum_values_and_derivative():
    a, b, c = [2.0, 1.0], [0.0, 3.0], [1.0, 2.0]
    assert gaussian_sum(0.0, a, b, c) == pytest.approx(2.0 + math.exp(-9 / 4))
    assert gaussian_sum(3.0, a, b, c, offset=0.5) == pytest.approx(0.5 + 2 * math.exp(-9) + 1.0)
    z = np.linspace(-4, 6, 41).reshape(41, 1)
    h = 1e-6
    fd = (gaussian_sum(z + h, a, b, c) - gaussian_sum(z - h, a, b, c)) / (2 * h)
    assert gaussian_sum_derivative(z, a, b, c).shape == z.shape
    np.testing.assert_allclose(gaussian_sum_derivative(z, a, b, c), fd, atol=1e-6)


def test_fit_recovers_three_terms():
    rng = np.random.default_rng(3)
    a, b, c = np.array([1000.0, 500.0, 300.0]), np.array([-3.0, 1.0, 4.0]), np.array([2.0, 1.5, 1.0])
    z = _scan()
    phi = gaussian_sum(z, a, b, c) + rng.normal(0, 5.0, z.size)
    f = fit_gaussian_sum(z, phi, n=3)
    assert f.success and f.n == 3 and f.n_params == 9 and f.n_points == z.size
    np.testing.assert_allclose(f.b, b, atol=0.05)
    np.testing.assert_allclose(f.c, c, rtol=0.03)
    np.testing.assert_allclose(f.a, a, rtol=0.03)
    assert f.rmse == pytest.approx(5.0, rel=0.15)
    np.testing.assert_allclose(f.residuals, phi - f(z))
    assert f.r2 > 0.999
    assert f.x.shape == (9,)


@pytest.mark.parametrize("n_true", [1, 2, 3])
def test_bic_picks_true_n(n_true):
    rng = np.random.default_rng(10 + n_true)
    a = np.array([900.0, 450.0, 250.0])[:n_true]
    b = np.array([0.0, -5.0, 5.0])[:n_true]
    c = np.array([2.5, 1.5, 1.2])[:n_true]
    z = _scan()
    phi = gaussian_sum(z, a, b, c) + rng.normal(0, 4.0, z.size)
    f = fit_gaussian_sum(z, phi, n_max=5)
    assert f.criterion == "bic"
    assert sorted(f.scores) == [1, 2, 3, 4, 5]
    assert f.n == n_true, f.scores
    assert f.scores[n_true] == min(f.scores.values())
    assert f.bic == f.scores[n_true]
    np.testing.assert_allclose(f.b, np.sort(b), atol=0.1)


def test_aicc_criterion_and_offset():
    rng = np.random.default_rng(7)
    z = _scan(150)
    phi = 40.0 + gaussian_sum(z, [300.0], [1.0], [2.0]) + rng.normal(0, 1.0, z.size)
    f = fit_gaussian_sum(z, phi, n_max=3, criterion="AICc", offset=True)
    assert f.criterion == "aicc" and f.n == 1 and f.has_offset
    assert f.offset == pytest.approx(40.0, abs=0.5)
    assert f.a[0] == pytest.approx(300.0, rel=0.01)
    assert f.b[0] == pytest.approx(1.0, abs=0.02)


def test_information_criteria_formula():
    ic = information_criteria(sse=2.0, n_points=20, n_params=3)
    ll = 20 * math.log(0.1)
    assert ic["aic"] == pytest.approx(ll + 6)
    assert ic["aicc"] == pytest.approx(ll + 6 + 24 / 16)
    assert ic["bic"] == pytest.approx(ll + 3 * math.log(20))
    assert information_criteria(1.0, 4, 3)["aicc"] == math.inf


def test_fit_to_dict_roundtrip():
    z = _scan(60)
    f = fit_gaussian_sum(z, gaussian_sum(z, [5.0, 2.0], [-2.0, 4.0], [1.5, 1.0]), n_max=3)
    d = json.loads(json.dumps(f.to_dict()))
    g = GaussianSumFit.from_dict(d)
    np.testing.assert_allclose(g(z), f(z))
    assert g.n == f.n and g.criterion == f.criterion and g.scores == pytest.approx(f.scores)


def test_bad_input():
    z = np.linspace(0, 1, 20)
    with pytest.raises(ConfigError, match="data.z"):
        fit_gaussian_sum(z, np.ones(19))
    phi = np.exp(-z ** 2)
    phi[4] = np.nan
    with pytest.raises(ConfigError, match=r"phi\[4\]"):
        fit_gaussian_sum(z, phi)
    with pytest.raises(ConfigError, match="criterion"):
        fit_gaussian_sum(z, np.exp(-z ** 2), criterion="r2")
    with pytest.raises(ConfigError, match="n"):
        fit_gaussian_sum(z, np.exp(-z ** 2), n=0)
    with pytest.raises(ConfigError, match="samples"):
        fit_gaussian_sum(z[:3], np.exp(-z[:3] ** 2), n=1)
    with pytest.raises(ConfigError, match="one depth"):
        fit_gaussian_sum(np.zeros(10), np.arange(10.0))
    with pytest.raises(ConfigError, match="widths"):
        gaussian_sum(0.0, [1.0], [0.0], [0.0])
