"""Profiles from files: a table in a CSV or Parquet file as a scenario's time series.

Any profile of a network scenario (a GER's U-layer forecast and its real-time actuals, an
edge's or a grid port's P_ref) may be given as an inline table::

    profile = { file = "loads.parquet", column = "DER3", unit = "kW", resample = "15min" }

Keys (``file`` and ``column`` are required):

``file``
    a ``.csv`` or ``.parquet`` file, relative to the scenario file (or absolute).
``column``
    the column that holds the values.
``unit``
    ``"W"``, ``"kW"`` (default) or ``"MW"``.
``time``
    the column of the rows' times: datetimes (Parquet timestamps, or text pandas reads as
    dates, ISO 8601 best) or numbers of seconds.  Default: a column named ``time`` if there
    is one.  Or instead:
``step``
    a fixed step between the rows (``"15min"``, ``"1h"``, ``"1s"``), the first row at 0.
``start``
    where in the file the run starts: a date and time (``"2016-06-01 00:00"`` or a TOML
    datetime) for a datetime column, a number of seconds otherwise.  Default: the first row.
``resample``
    the forecast's resolution, a multiple of 15 min (default ``"15min"``): the MMPC sees the
    mean over each window of this length, held over its 15-min slots.
``scale``
    a factor on every value (default 1; ``-1`` turns a consumption into a surplus).
``cyclic``
    ``true``: the file's rows from ``start`` are one cycle (a typical day, a multiple of
    15 min long) that repeats; default ``false``: the file must cover the run and the MMPC's
    look-ahead after it (``duration + horizon x 15 min``).
``rating_kw``
    the source's rating for the forecast-error models (default: the largest |value| the run
    uses).

Each row's value holds from its time to the next row's (the last row for the median step):
a forecast slot is the time-weighted mean of the rows over it, a real-time sample the mean
over its ``sample_ms``.  pandas reads the file and parses the times; the means are exact
integrals of that step function (numpy), so a 1-min file gives 15-min means without a
resampling bias and a 1-h file is held over its four slots.

Every problem is a :class:`~ger_abm.errors.Problem` in the file's own terms
(``ger[2].load_profile.column = 'L9' is not a column of loads.csv ...``): missing file, not
CSV/Parquet, missing column, non-numeric or missing values (NaN), unknown unit, a time
column that does not increase, a file too short for the run.

The real-time actuals of a U-layer: the profile at the sample period plus, for the sources
whose kind is known (load, PV, wind), the forecast-error models of
:mod:`ger_abm.control.forecast` (Gaussian load and wind, Beta PV), one draw per source and
15-min slot from the GER's own seed sequence, a child of the run's seed: the same seed gives
the same bits; a GER added or removed leaves the others' draws alone.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.control.forecast import BetaPvError, GaussianError, UErrorModel
from ger_abm.errors import Problems

#: kW per unit of the file.
UNITS = {"W": 1e-3, "kW": 1.0, "MW": 1e3}
PROFILE_KEYS = {"file", "column", "unit", "time", "step", "start", "resample", "scale",
                "cyclic", "rating_kw"}  # fmt: skip
SLOT_MS = 900_000
#: The bound of a profile's values, kW (the engine's).
MAX_KW = 1e6


@dataclass(frozen=True, eq=False)
class Series:
    """A file's column as a step function of time since the run's start.

    Attributes:
        t_ms: (n,) float, each row's start, ms since the run's start (the first <= 0).
        end_ms: the last row's end, ms.
        values_kw: (n,) kW.
        cycle_ms: the cycle's length (a cyclic profile), or 0.
        label: the file's name (for messages).
    """

    t_ms: np.ndarray
    end_ms: float
    values_kw: np.ndarray
    cycle_ms: int = 0
    label: str = ""

    def means(self, edges_ms: np.ndarray) -> FloatArray:
        """The time-weighted mean over each window ``[edges[j], edges[j + 1])``, kW."""
        t = np.append(self.t_ms, self.end_ms)
        widths = np.diff(t)
        integral = np.concatenate([[0.0], np.cumsum(self.values_kw * widths)])
        e = np.asarray(edges_ms, dtype=float)
        f = np.interp(e, t, integral)
        return np.asarray(np.diff(f) / np.diff(e))


@dataclass(frozen=True)
class ProfileSpec:
    """One ``{ file = ..., column = ... }`` table, read and resolved."""

    path: Path
    column: str
    unit: str = "kW"
    file: str = ""
    time: str | None = None
    step_ms: float | None = None
    start: Any = None
    resample_ms: int = SLOT_MS
    scale: float = 1.0
    cyclic: bool = False
    rating_kw: float | None = None


class FileCache:
    """The tables read during one scenario's loading (several profiles read one file)."""

    def __init__(self) -> None:
        self.frames: dict[Path, Any] = {}
        self.failed: dict[Path, str] = {}
        self.times: dict[tuple[Path, str], tuple[np.ndarray, Any]] = {}  # parsed, per column

    def frame(self, path: Path) -> tuple[Any, str]:
        """(DataFrame or None, why it could not be read)."""
        if path in self.frames:
            return self.frames[path], ""
        if path in self.failed:
            return None, self.failed[path]
        import pandas as pd

        why = ""
        df = None
        suffix = path.suffix.lower()
        try:
            if suffix in (".parquet", ".pq"):
                df = pd.read_parquet(path)
            elif suffix == ".csv":
                df = pd.read_csv(path, float_precision="round_trip")  # exact, as written
            else:
                why = "must be a .csv or .parquet file"
        except FileNotFoundError:
            why = f"no such file ({path})"
        except IsADirectoryError:
            why = f"is a directory, not a file ({path})"
        except Exception as exc:  # pandas and pyarrow raise many kinds on a bad file
            text = " ".join(str(exc).split())[:200]
            why = f"cannot be read as {suffix[1:] or 'a table'} ({type(exc).__name__}: {text})"
        if df is None:
            self.failed[path] = why
        else:
            self.frames[path] = df
        return df, why


def _duration_ms(value: Any) -> float | None:
    """A pandas duration (``"15min"``, ``"1h"``) as ms, or None if it is not one."""
    import pandas as pd

    if not isinstance(value, str):
        return None
    try:
        td = pd.Timedelta(value)
    except (ValueError, TypeError):
        return None
    if td is pd.NaT:
        return None
    return float(td.total_seconds() * 1000.0)


def read_spec(p: Problems, value: Any, where: str, base: Path) -> ProfileSpec | None:
    """The inline table ``value`` (the file's ``where``) as a :class:`ProfileSpec`, or None
    after recording its problems."""
    if not isinstance(value, dict):
        p.add(where, value, "must be a profile table { file = ..., column = ... }")
        return None
    before = len(p.items)
    for key in sorted(set(value) - PROFILE_KEYS):
        p.add(f"{where}.{key}", value[key],
              f"is not a known profile field (known: {', '.join(sorted(PROFILE_KEYS))})")  # fmt: skip
    file = value.get("file")
    if not isinstance(file, str) or not file.strip():
        p.add(f"{where}.file", file if "file" in value else "<missing>", "must name a file")
    column = value.get("column")
    if not isinstance(column, str) or not column:
        p.add(f"{where}.column", column if "column" in value else "<missing>",
              "must name a column of the file")  # fmt: skip
    unit = value.get("unit", "kW")
    if unit not in UNITS:
        p.add(f"{where}.unit", unit, f"is not a known unit (known: {', '.join(UNITS)})")
    time = value.get("time")
    if time is not None and (not isinstance(time, str) or not time):
        p.add(f"{where}.time", time, "must name the file's time column")
    step_ms = None
    if "step" in value:
        step_ms = _duration_ms(value["step"])
        if step_ms is None or not step_ms > 0:
            p.add(f"{where}.step", value["step"], "must be a positive duration such as '15min'")
        if time is not None:
            p.add(f"{where}.step", value["step"], "goes with no time column: give one of them")
    resample_ms = SLOT_MS
    if "resample" in value:
        r = _duration_ms(value["resample"])
        if r is None or r <= 0 or r % SLOT_MS:
            p.add(f"{where}.resample", value["resample"],
                  "must be a duration that is a multiple of 15 min ('15min', '1h')")  # fmt: skip
        else:
            resample_ms = int(r)
    scale = value.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not math.isfinite(scale) \
            or abs(scale) > 1e6:  # fmt: skip
        p.add(f"{where}.scale", scale, "must be a finite number within +-1e6")
    cyclic = value.get("cyclic", False)
    if not isinstance(cyclic, bool):
        p.add(f"{where}.cyclic", cyclic, "must be true or false")
    rating = value.get("rating_kw")
    if rating is not None and (isinstance(rating, bool) or not isinstance(rating, int | float)
                               or not 0 < rating <= MAX_KW):  # fmt: skip
        p.add(f"{where}.rating_kw", rating, f"must be a number in (0, {MAX_KW:g}]")
    start = value.get("start")
    if (start is not None and not isinstance(start, str | int | float | dt.datetime | dt.date)) \
            or isinstance(start, bool):  # fmt: skip
        p.add(f"{where}.start", start, "must be a date and time, or a number of seconds")
    if len(p.items) > before:
        return None
    assert isinstance(file, str) and isinstance(column, str)
    path = Path(file).expanduser()
    if not path.is_absolute():
        path = base / path
    return ProfileSpec(path=path, column=column, unit=str(unit), file=file, time=time, step_ms=step_ms,
                       start=start, resample_ms=resample_ms, scale=float(scale),
                       cyclic=bool(cyclic), rating_kw=None if rating is None else float(rating))  # fmt: skip


def _fmt_h(ms: float) -> str:
    return f"{ms / 3.6e6:g} h"


def load_series(p: Problems, spec: ProfileSpec, where: str, cache: FileCache,
                need_ms: int, need_what: str) -> Series | None:  # fmt: skip
    """The file's column as a :class:`Series` from the run's start, checked: the file, the
    column, its values, the times, and that it covers ``need_ms`` (unless cyclic)."""
    import pandas as pd

    df, why = cache.frame(spec.path)
    name = spec.path.name
    if df is None:
        p.add(f"{where}.file", str(_given(spec)), why)
        return None
    if spec.column not in df.columns:
        cols = [str(c) for c in df.columns]
        shown = ", ".join(cols[:12]) + (", ..." if len(cols) > 12 else "")
        p.add(f"{where}.column", spec.column, f"is not a column of {name} (columns: {shown})")
        return None
    raw = df[spec.column]
    values = pd.to_numeric(raw, errors="coerce")
    bad_text = values.isna() & raw.notna()
    if bad_text.any():
        row = int(np.flatnonzero(bad_text.to_numpy())[0])
        p.add(f"{where}.column", spec.column,
              f"has values in {name} that are not numbers (row {row}: {raw.iloc[row]!r})")  # fmt: skip
        return None
    v = values.to_numpy(dtype=float)
    if v.size == 0:
        p.add(f"{where}.column", spec.column, f"has no rows in {name}")
        return None
    nan = ~np.isfinite(v)
    if nan.any():
        p.add(f"{where}.column", spec.column,
              f"has {int(nan.sum())} missing or infinite value(s) (NaN) in {name}, the first "
              f"at row {int(np.flatnonzero(nan)[0])}")  # fmt: skip
        return None
    kw = v * UNITS[spec.unit] * spec.scale
    if np.max(np.abs(kw)) > MAX_KW:
        p.add(f"{where}.column", spec.column, f"has values beyond +-{MAX_KW:g} kW in {name}")
        return None
    # the rows' times, ms since the file's origin (datetimes: since the start)
    if spec.step_ms is not None:
        t = np.arange(v.size, dtype=float) * spec.step_ms
        is_dates = False
        t_field = f"{where}.step"
    else:
        tcol = spec.time or ("time" if "time" in df.columns else None)
        if tcol is None:
            p.add(f"{where}.time", "<missing>",
                  f"is required: {name} has no column 'time'; name its time column "
                  "(time = ...) or give a fixed step (step = '15min')")  # fmt: skip
            return None
        t_field = f"{where}.time"
        if tcol not in df.columns:
            p.add(t_field, tcol, f"is not a column of {name}")
            return None
        col = df[tcol]
        is_dates = not pd.api.types.is_numeric_dtype(col)
        if is_dates and (spec.path, tcol) in cache.times:
            t, origin = cache.times[(spec.path, tcol)]
        elif is_dates:
            try:
                times = col if pd.api.types.is_datetime64_any_dtype(col) else pd.to_datetime(col)
            except (ValueError, TypeError) as exc:
                p.add(t_field, tcol, f"cannot be read as times in {name} ({' '.join(str(exc).split())[:120]})")
                return None
            if times.isna().any():
                row = int(np.flatnonzero(times.isna().to_numpy())[0])
                p.add(t_field, tcol, f"has a missing time in {name} at row {row}")
                return None
            if getattr(times.dt, "tz", None) is not None:
                times = times.dt.tz_convert("UTC").dt.tz_localize(None)
            origin = times.iloc[0]
            t = (times - origin).dt.total_seconds().to_numpy() * 1000.0
            cache.times[(spec.path, tcol)] = (t, origin)
        else:
            t = pd.to_numeric(col).to_numpy(dtype=float) * 1000.0
            origin = None
            if not np.all(np.isfinite(t)):
                p.add(t_field, tcol, f"has missing times in {name}")
                return None
    steps = np.diff(t)
    if steps.size and not np.all(steps > 0):
        row = int(np.flatnonzero(~(steps > 0))[0]) + 1
        p.add(t_field, spec.time or "time",
              f"must increase from row to row in {name}: row {row} is not after row {row - 1}")  # fmt: skip
        return None
    last = spec.step_ms if spec.step_ms is not None else (float(np.median(steps)) if steps.size else SLOT_MS)
    end = float(t[-1] + last)
    # the run's start in the file
    t0 = 0.0 if spec.step_ms is not None or is_dates else float(t[0])
    if spec.start is not None:
        s = spec.start
        if is_dates:
            try:
                t0 = (pd.Timestamp(s) - origin).total_seconds() * 1000.0
            except (ValueError, TypeError):
                p.add(f"{where}.start", s, "must be a date and time such as '2016-06-01 00:00'")
                return None
        elif isinstance(s, int | float) and not isinstance(s, bool):
            t0 = float(s) * 1000.0
        else:
            p.add(f"{where}.start", s, "must be a number of seconds (the file's times are numbers)")
            return None
        if not t[0] <= t0 < end:
            p.add(f"{where}.start", s, f"lies outside {name}'s times")
            return None
    t = t - t0
    end -= t0
    cycle = 0
    if spec.cyclic:
        cycle = round(end)
        if cycle < SLOT_MS or cycle % SLOT_MS or t[0] > 0:
            p.add(f"{where}.cyclic", True,
                  f"needs rows from the start over a multiple of 15 min; {name} covers "
                  f"{_fmt_h(end)} from it")  # fmt: skip
            return None
    elif end < need_ms or t[0] > 0:
        p.add(f"{where}.file", str(_given(spec)),
              f"is too short for the run: it covers {_fmt_h(max(end, 0.0))} from its start; the "
              f"run needs {_fmt_h(need_ms)} ({need_what})")  # fmt: skip
        return None
    # keep the rows that overlap the run: smaller integrals, exact means
    keep_to = cycle if cycle else need_ms
    nxt = np.append(t[1:], end)
    keep = (nxt > 0) & (t < keep_to)
    return Series(t_ms=t[keep], end_ms=float(nxt[keep][-1]), values_kw=kw[keep], cycle_ms=cycle,
                  label=name)  # fmt: skip


def _given(spec: ProfileSpec) -> str:
    """The file as the scenario names it."""
    return spec.file or str(spec.path)


def forecast(series: Series, n_slots: int, resample_ms: int = SLOT_MS) -> FloatArray:
    """The 15-min forecast over ``n_slots`` slots from the run's start: the mean over each
    ``resample_ms`` window, held over its slots (a cyclic series repeated)."""
    span = series.cycle_ms or n_slots * SLOT_MS
    n_win = -(-span // resample_ms)
    edges = np.minimum(np.arange(n_win + 1, dtype=float) * resample_ms, span)
    win = series.means(edges)
    k = np.arange(n_slots)
    if series.cycle_ms:
        k = k % (series.cycle_ms // SLOT_MS)
    return np.asarray(win[(k * SLOT_MS) // resample_ms])


def samples(series: Series, first: int, count: int, sample_ms: int) -> FloatArray:
    """The means over ``count`` sample periods from sample ``first`` (cyclic if the series
    is)."""
    idx = np.arange(first, first + count + 1, dtype=float) * sample_ms
    if series.cycle_ms:
        start = (first * sample_ms) // series.cycle_ms * series.cycle_ms
        idx = idx - start
        if idx[-1] > series.cycle_ms:  # a block over the cycle's end
            lo = series.means(np.clip(idx, None, series.cycle_ms))
            hi = series.means(np.clip(idx - series.cycle_ms, 0, None))
            w = np.diff(np.clip(idx, None, series.cycle_ms))
            return np.asarray((lo * w + hi * (sample_ms - w)) / sample_ms)
    return series.means(idx)


# ------------------------------------------------------------------ real-time actuals

KINDS = ("load", "pv", "wind")


@dataclass(frozen=True)
class ErrorParams:
    """``[forecast_error]``: the forecast-error models' parameters (control/forecast.py's
    defaults), on or off."""

    enabled: bool = True
    load_sigma_rel: float = 0.03
    load_sigma_cap: float = 0.01
    wind_sigma_rel: float = 0.10
    wind_sigma_cap: float = 0.03
    pv_concentration: float = 40.0

    def model(self) -> UErrorModel:
        return UErrorModel(
            load=GaussianError(self.load_sigma_rel, self.load_sigma_cap, clip_to_rating=False),
            wind=GaussianError(self.wind_sigma_rel, self.wind_sigma_cap, clip_to_rating=True),
            pv=BetaPvError(self.pv_concentration),
        )


ERROR_KEYS = {"enabled", "load_sigma_rel", "load_sigma_cap", "wind_sigma_rel",
              "wind_sigma_cap", "pv_concentration"}  # fmt: skip


def read_error_params(p: Problems, t: Any) -> ErrorParams:
    """``[forecast_error]`` (absent: the defaults, on)."""
    if not isinstance(t, dict):
        p.add("forecast_error", t, "must be a table ([forecast_error])")
        return ErrorParams()
    for key in sorted(set(t) - ERROR_KEYS):
        p.add(f"forecast_error.{key}", t[key],
              f"is not a known field of [forecast_error] (known: {', '.join(sorted(ERROR_KEYS))})")  # fmt: skip
    out: dict[str, Any] = {}
    en = t.get("enabled", True)
    if not isinstance(en, bool):
        p.add("forecast_error.enabled", en, "must be true or false")
    else:
        out["enabled"] = en
    for key in sorted(ERROR_KEYS - {"enabled"}):
        if key not in t:
            continue
        v = t[key]
        lo_open = key == "pv_concentration"
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        ok = ok and (v > 0 if lo_open else v >= 0) and v <= 1e4
        if not ok:
            p.add(f"forecast_error.{key}", v,
                  f"must be a finite number in {'(0' if lo_open else '[0'}, 10000]")  # fmt: skip
        else:
            out[key] = float(v)
    return ErrorParams(**out)


@dataclass(frozen=True, eq=False)
class UActuals:
    """A GER's real-time U-layer deviation from its forecast, dP per sample, kW: the
    engine's ``GerSpec.dp_source``.

    ``actual(t) = profile at the sample period (the file's actuals if given, else the
    forecast sources') + the forecast error of each typed source in t's 15-min slot``;
    ``dP(t) = actual(t) - forecast(slot of t)``.

    Attributes:
        sample_ms: the sample period.
        fine: the series whose sample means are the actuals (+1 each), or those minus
            the forecast (-1 each): ``(series, sign)``; empty when the actuals are the
            forecast held over each slot.
        forecast_kw: the forecast p_u_var's own part from files, per slot (subtracted
            when ``fine`` holds the file's actuals).
        sources: per typed source ``(kind, forecast per slot, rating)``.
        errors: the error models, or None (off).
    """

    sample_ms: int
    fine: tuple[tuple[Series, float], ...] = ()
    forecast_kw: np.ndarray | None = None
    sources: tuple[tuple[str, np.ndarray, float], ...] = ()
    errors: ErrorParams | None = None
    _drawn: dict[tuple[Any, ...], np.ndarray] = field(default_factory=dict, repr=False)
    _last: list[Any] = field(default_factory=list, repr=False)

    def slot_errors(self, seed: np.random.SeedSequence) -> np.ndarray:
        """Per slot, the U-layer's forecast error dP_U = dP_PV + dP_WT - dP_Load, kW:
        :meth:`UErrorModel.sample` over every slot at once, from the GER's own child of
        ``seed`` (so every block of the run, and a second run with the same seed, sees the
        same draws)."""
        if self._last and self._last[0] is seed:  # the engine passes one object a GER
            return np.asarray(self._last[1])
        key = (tuple(np.atleast_1d(seed.entropy)), tuple(seed.spawn_key))  # type: ignore[arg-type]
        if key not in self._drawn:
            n = max(s[1].size for s in self.sources)
            arrays: dict[str, np.ndarray] = {}
            ratings: dict[str, float] = {}
            for kind in KINDS:
                arrays[kind] = np.zeros(n)
                ratings[kind] = 0.0
            for kind, f, rating in self.sources:
                arrays[kind] = arrays[kind] + f
                ratings[kind] = ratings[kind] + rating
            assert self.errors is not None
            child = np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, 0xF0CA57))
            rng = np.random.default_rng(child)
            self._drawn[key] = self.errors.model().sample(
                rng, load_kw=arrays["load"], pv_kw=arrays["pv"], wind_kw=arrays["wind"],
                load_rating_kw=ratings["load"], pv_rating_kw=ratings["pv"],
                wind_rating_kw=ratings["wind"],
            )  # fmt: skip
        self._last[:] = [seed, self._drawn[key]]
        return self._drawn[key]

    def __call__(self, seed: np.random.SeedSequence, first: int, count: int) -> FloatArray:
        on = self.errors is not None and self.errors.enabled and bool(self.sources)
        if not self.fine and self.forecast_kw is None:  # the forecast held: its errors alone
            a, b = first * self.sample_ms // SLOT_MS, ((first + count) * self.sample_ms - 1) // SLOT_MS
            if not on:
                return np.zeros(count)
            if a == b:  # a block inside one slot (3-min blocks always are)
                err = self.slot_errors(seed)
                return np.full(count, err[a % err.size])
        out = np.zeros(count)
        slot = (np.arange(first, first + count) * self.sample_ms) // SLOT_MS
        for series, sign in self.fine:
            out += sign * samples(series, first, count, self.sample_ms)
        if self.forecast_kw is not None:
            out -= self.forecast_kw[slot % self.forecast_kw.size]
        if self.errors is not None and self.errors.enabled and self.sources:
            err = self.slot_errors(seed)
            out += err[slot % err.size]
        return out
