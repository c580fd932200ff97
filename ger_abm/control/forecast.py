"""Forecast-error models for the U-layer (section 3.2.1).

The paper takes Gaussian errors for load and wind and a Beta distribution for PV, citing
[34-36], but gives no parameters.  The defaults below are ours, chosen from the usual ranges
of short-term (15 min to 1 h ahead) forecasts; every model draws from a numpy Generator it is
given, never from the global state.

============  =====================================================  =========================
Source        Model                                                  Default parameters
============  =====================================================  =========================
Load          ``actual = forecast + N(0, s)``, ``actual >= 0``       ``s = 3 % of forecast +
                                                                     1 % of rating``
Wind          ``actual = forecast + N(0, s)`` clipped to             ``s = 10 % of forecast +
              ``[0, rating]``                                        3 % of rating``
PV            ``actual / rating ~ Beta(mu k, (1 - mu) k)``,          concentration ``k = 40``:
              ``mu = forecast / rating``; 0 when the forecast is 0   std 7.8 % of rating at mu=0.5
============  =====================================================  =========================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ger_abm.control._checks import FloatArray, check_scalar
from ger_abm.errors import Problems


@dataclass(frozen=True)
class GaussianError:
    """Gaussian forecast error: ``N(0, sigma_rel * |forecast| + sigma_cap * rating)``.

    Attributes:
        sigma_rel: standard deviation as a fraction of the forecast.
        sigma_cap: standard deviation as a fraction of the rating.
        clip_to_rating: whether the actual value is clipped to ``[0, rating]`` (wind) or only
            to ``>= 0`` (load).
    """

    sigma_rel: float = 0.03
    sigma_cap: float = 0.01
    clip_to_rating: bool = False

    def __post_init__(self) -> None:
        p = Problems(type(self).__name__)
        check_scalar(p, "sigma_rel", self.sigma_rel, lo=0.0)
        check_scalar(p, "sigma_cap", self.sigma_cap, lo=0.0)
        p.raise_if_any()

    def sample(
        self, forecast_kw: ArrayLike, rating_kw: ArrayLike, rng: np.random.Generator
    ) -> FloatArray:
        """Draw actual minus forecast, kW, one per forecast value."""
        f = np.asarray(forecast_kw, dtype=float)
        r = np.broadcast_to(np.asarray(rating_kw, dtype=float), f.shape)
        scale = self.sigma_rel * np.abs(f) + self.sigma_cap * r
        from scipy import stats  # (here: scipy.stats takes ~0.9 s to import)

        noise = stats.norm.rvs(size=f.shape, random_state=rng) * scale
        actual = np.maximum(f + noise, 0.0)
        if self.clip_to_rating:
            actual = np.minimum(actual, r)
        return np.asarray(actual - f)


@dataclass(frozen=True)
class BetaPvError:
    """Beta forecast error of PV: the normalised actual output is Beta-distributed around
    the normalised forecast.

    Attributes:
        concentration: ``k = a + b`` of the Beta law; larger is tighter.
    """

    concentration: float = 40.0

    def __post_init__(self) -> None:
        p = Problems(type(self).__name__)
        check_scalar(p, "concentration", self.concentration, lo=0.0, lo_open=True)
        p.raise_if_any()

    def sample(
        self, forecast_kw: ArrayLike, rating_kw: ArrayLike, rng: np.random.Generator
    ) -> FloatArray:
        """Draw actual minus forecast, kW; 0 where the forecast is 0 (night)."""
        f = np.asarray(forecast_kw, dtype=float)
        r = np.broadcast_to(np.asarray(rating_kw, dtype=float), f.shape)
        mu = np.clip(np.divide(f, r, out=np.zeros_like(f), where=r > 0), 1e-3, 1 - 1e-3)
        from scipy import stats

        draw = stats.beta.rvs(
            mu * self.concentration, (1 - mu) * self.concentration, size=f.shape, random_state=rng
        )
        return np.asarray(np.where(f > 0, draw * r - f, 0.0))


@dataclass(frozen=True)
class UErrorModel:
    """The U-layer's three error models together.

    ``dP_U = dP_PV + dP_WT - dP_Load`` (the paper's (5), sign as in SPEC-NOTES).
    """

    load: GaussianError = GaussianError(0.03, 0.01, clip_to_rating=False)
    wind: GaussianError = GaussianError(0.10, 0.03, clip_to_rating=True)
    pv: BetaPvError = BetaPvError(40.0)

    def sample(
        self,
        rng: np.random.Generator,
        *,
        load_kw: ArrayLike,
        pv_kw: ArrayLike,
        wind_kw: ArrayLike,
        load_rating_kw: ArrayLike,
        pv_rating_kw: ArrayLike,
        wind_rating_kw: ArrayLike,
    ) -> FloatArray:
        """Draw the U-layer's variation ``dP_U``, kW, > 0 a surplus.

        The three draws come from child streams of ``rng`` in a fixed order, so adding a
        source does not shift the others' numbers within one call.
        """
        r_load, r_pv, r_wind = rng.spawn(3)
        d_load = self.load.sample(load_kw, load_rating_kw, r_load)
        d_pv = self.pv.sample(pv_kw, pv_rating_kw, r_pv)
        d_wind = self.wind.sample(wind_kw, wind_rating_kw, r_wind)
        return np.asarray(d_pv + d_wind - d_load)
