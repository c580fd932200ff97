"""Forecast-error models: seeded, in their support, with the documented spread."""

from __future__ import annotations

import numpy as np
import pytest

from ger_abm.control import BetaPvError, GaussianError, UErrorModel
from ger_abm.errors import ConfigError


def test_gaussian_spread_and_determinism() -> None:
    m = GaussianError(sigma_rel=0.05, sigma_cap=0.0)
    f = np.full(200_000, 100.0)
    e1 = m.sample(f, 200.0, np.random.default_rng(1))
    e2 = m.sample(f, 200.0, np.random.default_rng(1))
    np.testing.assert_array_equal(e1, e2)
    assert abs(e1.mean()) < 0.05
    assert e1.std() == pytest.approx(5.0, rel=0.01)


def test_wind_is_clipped_to_rating() -> None:
    m = GaussianError(0.5, 0.0, clip_to_rating=True)
    f = np.full(10_000, 90.0)
    actual = f + m.sample(f, 100.0, np.random.default_rng(2))
    assert actual.min() >= 0.0 and actual.max() <= 100.0


def test_pv_beta_support_mean_and_night() -> None:
    m = BetaPvError(40.0)
    f = np.full(100_000, 50.0)
    e = m.sample(f, 100.0, np.random.default_rng(3))
    actual = f + e
    assert actual.min() >= 0.0 and actual.max() <= 100.0
    assert abs(e.mean()) < 0.1
    assert e.std() == pytest.approx(100 * np.sqrt(0.25 / 41), rel=0.02)
    assert np.all(m.sample(np.zeros(5), 100.0, np.random.default_rng(4)) == 0.0)


def test_u_layer_sign() -> None:
    # Only the load varies: dP_U = -dP_Load.
    u = UErrorModel(load=GaussianError(0.1, 0.0), wind=GaussianError(0, 0), pv=BetaPvError())
    rng = np.random.default_rng(5)
    d = u.sample(
        rng,
        load_kw=np.full(3, 100.0),
        pv_kw=np.zeros(3),
        wind_kw=np.zeros(3),
        load_rating_kw=200.0,
        pv_rating_kw=100.0,
        wind_rating_kw=100.0,
    )
    r_load = np.random.default_rng(5).spawn(3)[0]
    expected = -GaussianError(0.1, 0.0).sample(np.full(3, 100.0), 200.0, r_load)
    np.testing.assert_allclose(d, expected)


def test_bad_parameters() -> None:
    with pytest.raises(ConfigError, match=r"sigma_rel = -0\.1"):
        GaussianError(-0.1)
    with pytest.raises(ConfigError, match=r"concentration = 0\.0"):
        BetaPvError(0.0)
