"""Network scenario files (TOML) -> :class:`ger_abm.engine.NetworkScenario`.

The file names defaults, the GERs, the topology and how the profiles are made; every
problem is collected and reported at once, naming the field and the value as the file does
(``ger[3].sigma_kw``, ``defaults.sigma_kw`` when the value came from ``[defaults]``,
``fcs.exchange_ms``, ``topology.edges[2]``, ``edge_defaults.loss``).  Reading checks what
only the file has: its tables and keys (an unknown key is refused), the types (text or a
bool where a number goes, a float where ms are whole), the values given in minutes or
seconds, and the profiles' parameters; :meth:`NetworkScenario.validate` checks the rest,
given the mapping from its field names to the file's.  Problems of reading are reported
first: the scenario is checked once they are fixed.

Profiles are synthetic and deterministic: drawn from a child stream of the scenario's seed
(``[profiles]``), so that a file stays small and a run is reproducible.  Per GER, the
short-term U-layer variation ``p_u_var`` is a sinusoid of random phase, amplitude
``u_var_amplitude_kw * U(0.5, 1)`` and period ``u_var_period_h``, plus
``N(0, u_var_noise_kw)`` per 15-min slot; per edge,
the medium-time dispatch is ``N(0, edge_level_kw)`` plus a daily sinusoid of amplitude
``edge_amplitude_kw * U(0.5, 1)``; a grid port's dispatch is ``grid_p_ref_kw``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.device.fleet import MAX_CAPTURE_MS, DeviceParams
from ger_abm.engine.faults import FAULT_KINDS, TARGET, FaultSpec
from ger_abm.engine.kernel import MS_PER_MIN
from ger_abm.engine.network import BurstSpec, LinkSpec
from ger_abm.engine.protocol import FcsTimings
from ger_abm.engine.spec import (
    MAX_DURATION_MS,
    EdgeSpec,
    GerSpec,
    GridPortSpec,
    NetworkScenario,
    check_number,
)
from ger_abm.engine.timing import Delay, TimingSpec
from ger_abm.errors import ConfigError, Problem, Problems
from ger_abm.io import profiles
from ger_abm.io.profiles import read_error_params

#: The shipped link presets (``link = "lte"``), with the source of every figure.
PRESETS_FILE = Path(__file__).with_name("link_presets.toml")


def read_toml(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Parse a TOML file; anything that is not a readable UTF-8 TOML file becomes a
    one-line ConfigError naming the file.  A UTF-8 byte order mark is skipped.

    A file may start from another: ``[case] extends = "other.toml"`` (relative to the file)
    takes the other file's tables and overrides them table by table, key by key; an array
    of tables (``[[ger]]``) given here replaces the other's whole.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError([f"{path}: is a directory, not a scenario file"])
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError([f"{path}: no such file"]) from None
    except OSError as exc:
        raise ConfigError([f"{path}: cannot be read ({exc.strerror or exc})"]) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            [
                f"{path}: not UTF-8 text (byte {exc.start} is {data[exc.start]:#04x}): a scenario "
                "file must be a UTF-8 TOML file"
            ]
        ) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"{path}: {' '.join(str(exc).split())}"]) from None
    case = raw.get("case")
    if case is not None and not isinstance(case, dict):
        raise ConfigError([Problem("case", case, "must be a table ([case])")], str(path))
    base = case.get("extends") if case is not None else None
    if base is None:
        return raw
    if not isinstance(base, str) or not base.strip():
        raise ConfigError([Problem("case.extends", base, "must be a file name")], str(path))
    parent = (path.parent / base).resolve()
    if parent in _chain or parent == path.resolve():
        raise ConfigError([Problem("case.extends", base, "makes a cycle")], str(path))
    if not parent.exists():
        raise ConfigError([f"case.extends = {base!r}: {parent}: no such file"], str(path))
    try:
        merged = read_toml(parent, (*_chain, path.resolve()))
    except ConfigError as exc:
        raise ConfigError([f"case.extends = {base!r}: {exc}"], str(path)) from None
    for key, value in raw.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    merged["case"].pop("extends", None)
    return merged


SLOTS = 96
#: The tables of a network scenario file, and the keys each may hold.
_CASE_KEYS = {"name", "kind", "title", "compare_without", "extends"}
_RUN_KEYS = {"duration_min", "sample_ms", "horizon", "mmpc_period_min", "mmpc_method", "seed"}
_FCS_KEYS = {"offer_deadline_ms", "accept_deadline_ms", "exchange_ms"}
_TOPOLOGY_KEYS = {"edges"}
_PROFILE_KEYS = {"u_var_amplitude_kw", "u_var_noise_kw", "edge_level_kw", "edge_amplitude_kw",
                 "u_var_period_h"}  # fmt: skip
_GER_NUMBERS = {
    # file key -> GerSpec attribute (or grid port attribute, "grid.")
    "e_min_kwh": "e_min_kwh",
    "e_max_kwh": "e_max_kwh",
    "e_init_kwh": "e_init_kwh",
    "p_bn_kw": "p_bn_kw",
    "eta_ch": "eta_ch",
    "eta_dis": "eta_dis",
    "e_bd_kwh": "e_bd_kwh",
    "p_cn_kw": "p_cn_kw",
    "sigma_kw": "sigma_kw",
    "tau_s": "tau_s",
    "grid_p_ref_kw": "grid.p_ref_kw",
    "grid_p_rn_kw": "grid.p_rn_kw",
    "grid_alpha": "grid.alpha",
}
_GER_STRINGS = {"name", "role", "tracking"}
#: A GER's profiles from files (ger_abm.io.profiles): (key, sign in p_u_var, source kind).
_U_PROFILES = (("u_profile", 1.0, ""), ("load_profile", -1.0, "load"),
               ("pv_profile", 1.0, "pv"), ("wind_profile", 1.0, "wind"))  # fmt: skip
_GER_KEYS = (_GER_STRINGS | set(_GER_NUMBERS) | {"clock_offset_ms", "clock_drift_ppm", "u_actual",
                                                  "position"}
             | {key for key, _, _ in _U_PROFILES})  # fmt: skip
#: A link's own keys (in [links.<name>], [edge_defaults] and [[edge]]).
_LINK_KEYS = {"latency_ms", "jitter", "jitter_ms", "loss", "burst", "bandwidth_kbps"}
_EDGE_KEYS = {"p_rn_kw", "alpha", "link", *_LINK_KEYS}
_ONE_EDGE_KEYS = {"a", "b", "alpha_a", "alpha_b", "down", "p_ref_kw", *_EDGE_KEYS}
_BURST_KEYS = {"p_enter", "p_exit", "loss_bad"}
_TIMING_KEYS = {"mmpc_compute_ms", "flc_compute_ms"}
_DELAY_KEYS = {"ms", "jitter", "jitter_ms"}
_DEVICE_KEYS = {"enabled", "u_bus_v", "j_per_kw", "tau_r_ms", "tau_b_ms", "bandwidth_rad_s",
                "window_ms", "capture_s", "trip_band_pct"}  # fmt: skip
_TABLES: dict[str, set[str] | None] = {
    "case": _CASE_KEYS,
    "run": _RUN_KEYS,
    "mmpc": None,  # the solver's options, checked by NetworkScenario.validate
    "fcs": _FCS_KEYS,
    "defaults": _GER_KEYS - {"name"},
    "ger": None,
    "topology": _TOPOLOGY_KEYS,
    "edge_defaults": _EDGE_KEYS,
    "profiles": _PROFILE_KEYS,
    "device": _DEVICE_KEYS,
    "edge": None,  # [[edge]]: each checked on its own
    "links": None,  # [links.<name>]: each a link's keys
    "timing": _TIMING_KEYS,
    "forecast_error": None,  # checked by ger_abm.io.profiles.read_error_params
    "simbench": None,  # checked by ger_abm.io.simbench
    "power_flow": None,  # checked by ger_abm.io.simbench
    "fault": None,  # [[fault]]: each checked on its own (_faults)
}
_WHAT = {"defaults": "GER field", "edge_defaults": "edge field", "device": "device field"}
#: The bound of the profiles' amplitudes, kW (their sum stays within the spec's +-1e6 kW).
_MAX_PROFILE_KW = 1e5
_MAX_DURATION_MIN = MAX_DURATION_MS // MS_PER_MIN


class _Reader:
    """Reads values out of the file's tables, recording problems in the file's terms."""

    def __init__(self, p: Problems) -> None:
        self.p = p

    def table(self, raw: dict[str, Any], key: str, of: str = "") -> dict[str, Any]:
        """``raw[key]`` as a table ({} if absent), its unknown keys refused."""
        t = raw.get(key, {})
        if not isinstance(t, dict):
            self.p.add(key, t, f"must be a table{' of ' + of if of else ''} ([{key}])")
            return {}
        known = _TABLES.get(key)
        if known is not None:
            self.unknown(t, key, known, _WHAT.get(key, ""))
        return t

    def unknown(self, t: dict[str, Any], where: str, known: set[str], what: str = "") -> None:
        """Refuse every key of ``t`` not in ``known``, naming it."""
        what = what or f"field of [{where}]"
        for key in sorted(set(t) - known):
            self.p.add(
                f"{where}.{key}",
                t[key],
                f"is not a known {what} (known: {', '.join(sorted(known))})",
            )

    def number(
        self, t: dict[str, Any], key: str, where: str, default: float | None = None
    ) -> float | None:
        """A number (int or float), or None if absent without a default or not a number."""
        v = t.get(key, default)
        if v is None:
            self.p.add(f"{where}.{key}", "<missing>", "is required")
            return None
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.p.add(f"{where}.{key}", v, "must be a number")
            return None
        try:
            return float(v)
        except OverflowError:
            self.p.add(f"{where}.{key}", v, "must be a finite number")
            return None

    def bounded(self, t: dict[str, Any], key: str, where: str, default: float,
                lo: float, hi: float, *, above: bool = False) -> float:  # fmt: skip
        """A number in ``[lo, hi]`` (``(lo, hi]`` if ``above``); ``default`` if it is not."""
        v = self.number(t, key, where, default)
        if v is None:
            return default
        if not check_number(self.p, f"{where}.{key}", t.get(key, default), lo, hi, above=above):
            return default
        return v

    def integer(self, t: dict[str, Any], key: str, where: str, default: int) -> int | None:
        """A TOML integer (a float such as 1.7 or 20.0 is refused), or None."""
        v = t.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.p.add(f"{where}.{key}", v, "must be an integer")
            return None
        return v

    def string(self, t: dict[str, Any], key: str, where: str, default: str) -> str | None:
        v = t.get(key, default)
        if not isinstance(v, str):
            self.p.add(f"{where}.{key}", v, "must be a string")
            return None
        return v


def _minutes_to_ms(r: _Reader, t: dict[str, Any], key: str, default: float | None,
                   multiple_min: int, what: str) -> int:  # fmt: skip
    """``run.<key>`` (minutes) as ms: finite, > 0, at most 366 days, a multiple of
    ``multiple_min`` minutes."""
    v = r.number(t, key, "run", default)
    if v is None:
        return 0
    raw = t.get(key, default)
    if not (math.isfinite(v) and 0 < v <= _MAX_DURATION_MIN):
        r.p.add(
            f"run.{key}",
            raw,
            f"must be a finite number of minutes in (0, {_MAX_DURATION_MIN}] (366 days)",
        )
        return 0
    ms = v * MS_PER_MIN
    if ms != round(ms) or round(ms) % (multiple_min * MS_PER_MIN):
        r.p.add(f"run.{key}", raw, f"must be a multiple of {multiple_min} ({what})")
        return 0
    return round(ms)


def network_from_dict(
    raw: dict[str, Any], source: str = "<dict>", base: Path | None = None
) -> NetworkScenario:
    """Build and validate a network scenario from a parsed TOML document.

    Every problem is named as the file names it: ``ger[3].sigma_kw``, or
    ``defaults.sigma_kw`` when the value came from ``[defaults]``; ``fcs.exchange_ms``;
    ``topology.edges[2]``; ``edge_defaults.loss``; ``run.duration_min``.  The values the
    file gives in other units than the scenario's (minutes, seconds) and the profiles'
    parameters are checked here; the rest by :meth:`NetworkScenario.validate`, given the
    mapping from its field names to the file's.

    Profiles from files (:mod:`ger_abm.io.profiles`) are read relative to ``base``
    (default: the folder of ``source``, the scenario file).
    """
    if isinstance(raw, dict) and "simbench" in raw:
        from ger_abm.io.simbench import expand

        raw = expand(raw, source)
    p = Problems(source)
    r = _Reader(p)
    if not isinstance(raw, dict):
        raise ConfigError([Problem("<document>", raw, "must be a table")], source)
    for key in sorted(set(raw) - set(_TABLES)):
        p.add(key, raw[key], f"is not a known table (known: {', '.join(_TABLES)})")
    case, run, fcs = r.table(raw, "case"), r.table(raw, "run"), r.table(raw, "fcs")
    defaults, edge_def = r.table(raw, "defaults"), r.table(raw, "edge_defaults")
    prof, topo = r.table(raw, "profiles"), r.table(raw, "topology")
    dev_table = r.table(raw, "device")
    mmpc = r.table(raw, "mmpc", "solver options")
    ger_tables = raw.get("ger", [])
    if not isinstance(ger_tables, list) or not ger_tables:
        p.add("ger", ger_tables, "must be a non-empty array of tables [[ger]]")
        ger_tables = []
    kind = case.get("kind", "network")
    if kind != "network":
        p.add("case.kind", kind, "must be 'network' here")
    name = r.string(case, "name", "case", "network")
    r.string(case, "title", "case", "")
    compare = case.get("compare_without", False)
    if not isinstance(compare, bool):
        p.add("case.compare_without", compare, "must be true or false")

    seed = run.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        p.add("run.seed", seed, "must be a non-negative integer")
        seed = 0
    # [run] that is not a table is one problem, not also a missing duration
    run_default = None if isinstance(raw.get("run", {}), dict) else 3.0
    duration_ms = _minutes_to_ms(
        r, run, "duration_min", run_default, 3, "the 3-min tracking period"
    )
    mmpc_period_ms = _minutes_to_ms(
        r, run, "mmpc_period_min", 15.0, 15, "the MMPC's 15-min interval"
    )
    sample_ms = r.integer(run, "sample_ms", "run", 1_000)
    horizon = r.integer(run, "horizon", "run", 24)
    method = r.string(run, "mmpc_method", "run", "exact")

    u_amp = r.bounded(prof, "u_var_amplitude_kw", "profiles", 15.0, 0.0, _MAX_PROFILE_KW)
    u_noise = r.bounded(prof, "u_var_noise_kw", "profiles", 3.0, 0.0, _MAX_PROFILE_KW)
    e_level = r.bounded(prof, "edge_level_kw", "profiles", 15.0, 0.0, _MAX_PROFILE_KW)
    e_amp = r.bounded(prof, "edge_amplitude_kw", "profiles", 20.0, 0.0, _MAX_PROFILE_KW)
    u_period = r.bounded(prof, "u_var_period_h", "profiles", 24.0, 0.0, 366 * 24.0, above=True)

    if base is None:
        base = Path(source).parent if source != "<dict>" else Path.cwd()
    files = _FileProfiles(r, base, duration_ms, horizon, sample_ms)
    errors = read_error_params(p, raw.get("forecast_error", {}))
    typed: dict[int, float] = {}  # GER -> 1 when its p_u_var adds its ports' P_ref

    # The scenario's field names -> the file's.
    names: dict[str, str] = {
        "name": "case.name",
        "sample_ms": "run.sample_ms",
        "horizon": "run.horizon",
        "mmpc_method": "run.mmpc_method",
        "seed": "run.seed",
        "mmpc_options": "mmpc",
        "timings": "fcs",
        "device": "device",
        "timing": "timing",
        "timing.plan_deadline_ms": "mmpc.plan_deadline_ms",
    }
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF11E]))
    k = np.arange(SLOTS)
    gers: list[GerSpec] = []
    # Every [[ger]]'s name, also of a GER dropped for a bad value (the file still has one
    # problem then, not also one per edge that names it).
    index_of: dict[str, int] = {}
    for i, t in enumerate(ger_tables):
        where = f"ger[{i}]"
        names[f"gers[{i}]"] = where
        names[f"gers[{i}].p_u_var_kw"] = "profiles"
        if not isinstance(t, dict):
            p.add(where, t, "must be a table ([[ger]])")
            continue
        r.unknown(t, where, _GER_KEYS, "GER field")
        merged = {**defaults, **t}
        u_var = u_amp * rng.uniform(0.5, 1.0) * np.sin(
            2 * np.pi * (k / (4 * u_period) + rng.uniform())
        ) + rng.normal(0.0, u_noise, SLOTS)
        u_file = files.u_layer(merged, t, where, i, errors, names)
        values: dict[str, Any] = {}
        grid_file = None
        for key, attr in _GER_NUMBERS.items():
            if key not in merged:
                continue
            origin = where if key in t else "defaults"
            names[f"gers[{i}].{attr}"] = f"{origin}.{key}"
            if key == "grid_p_ref_kw" and isinstance(merged[key], dict):
                grid_file = files.forecast(merged[key], f"{origin}.{key}")
                values[attr] = 0.0 if grid_file is not None else None
                continue
            values[attr] = r.number(merged, key, origin)
        for key in ("clock_offset_ms", "clock_drift_ppm"):
            if key in merged:
                origin = where if key in t else "defaults"
                names[f"gers[{i}].{key}"] = f"{origin}.{key}"
                read = r.integer if key == "clock_offset_ms" else r.number
                values[key] = read(merged, key, origin, 0)
        strings: dict[str, Any] = {}
        for key, default in (("name", f"DER{i + 1}"), ("role", "slave"), ("tracking", "flc")):
            origin = where if key in t or key not in merged else "defaults"
            names[f"gers[{i}].{key}"] = f"{origin}.{key}"
            strings[key] = r.string(merged, key, origin, default)
        if strings["name"] is not None:
            index_of[strings["name"]] = i
        names[f"gers[{i}].position"] = f"{where}.position"
        pos = t.get("position")
        if pos is not None:  # [x, y]; the spec checks the numbers
            values["position"] = tuple(pos) if isinstance(pos, list) else pos
        if "grid_p_ref_kw" not in merged:
            for key in ("grid_p_rn_kw", "grid_alpha"):
                if key in t:
                    p.add(f"{where}.{key}", t[key], "needs grid_p_ref_kw (a grid port)")
        if any(v is None for v in (*values.values(), *strings.values())):
            continue
        grid = None
        if u_file is False:
            continue
        dp_source = None
        if isinstance(u_file, tuple):
            u_var, dp_source, is_typed = u_file
            if is_typed:
                typed[len(gers)] = 1.0
        if "grid.p_ref_kw" in values:
            grid_ref = values.pop("grid.p_ref_kw")
            grid = GridPortSpec(
                p_ref_kw=grid_file if grid_file is not None else np.full(SLOTS, grid_ref),
                p_rn_kw=values.pop("grid.p_rn_kw", 200.0),
                alpha=values.pop("grid.alpha", 0.2),
            )
        values.pop("grid.p_rn_kw", None)
        values.pop("grid.alpha", None)
        gers.append(GerSpec(p_u_var_kw=u_var, grid=grid, dp_source=dp_source, **strings, **values))

    presets = _presets(r, raw)
    default_link: dict[str, Any] = {}
    default_parts: list[tuple[dict[str, Any], str]] = []  # an inline link, the own keys
    if "link" in edge_def:
        resolved = _resolve_link(r, edge_def["link"], "edge_defaults.link", presets)
        default_link = dict(resolved)
        if isinstance(edge_def["link"], dict):  # a preset by name is checked as a preset
            default_parts.append((resolved, "edge_defaults.link"))
    own_link = _link_values(r, edge_def, "edge_defaults")
    default_link.update(own_link)
    default_parts.append((own_link, "edge_defaults"))
    alpha = r.number(edge_def, "alpha", "edge_defaults", 0.2)
    p_rn = r.number(edge_def, "p_rn_kw", "edge_defaults", 160.0)
    pairs = topo.get("edges", [])
    if not isinstance(pairs, list):
        p.add("topology.edges", pairs, "must be a list of [a, b] pairs of GER indices")
        pairs = []
    edges: list[EdgeSpec] = []

    def edge_profile() -> np.ndarray:
        return np.asarray(rng.normal(0.0, e_level) + e_amp * rng.uniform(0.5, 1.0) * np.sin(
            2 * np.pi * (k / SLOTS + rng.uniform())))  # fmt: skip

    for j, pair in enumerate(pairs):
        names[f"edges[{j}]"] = f"topology.edges[{j}]"
        names[f"edges[{j}].p_rn_kw"] = "edge_defaults.p_rn_kw"
        names[f"edges[{j}].alpha_a"] = names[f"edges[{j}].alpha_b"] = "edge_defaults.alpha"
        names[f"edges[{j}].link"] = "edge_defaults"
        names[f"edges[{j}].p_ref_kw"] = "profiles"
        ints = isinstance(pair, list) and len(pair) == 2
        if not (ints and all(isinstance(x, int) and not isinstance(x, bool) for x in pair)):
            p.add(f"topology.edges[{j}]", pair, "must be a pair of GER indices [a, b]")
            continue
        ref = edge_profile()
        edges.append(EdgeSpec(a=pair[0], b=pair[1], p_ref_kw=ref, p_rn_kw=p_rn or 0.0,
                              alpha_a=alpha or 0.0, alpha_b=alpha or 0.0,
                              link=_make_link(default_link)))  # fmt: skip
    if not edges:
        # No [topology] edge carries the default link, so the scenario's validation will
        # not see it: check it here, as the presets are (also when every [[edge]] names
        # its own link).
        for values, where in default_parts:
            _make_link(values).validate(p, where)
    # [[edge]]: one edge each, its GERs by name, its own rating, variation and link.
    edge_tables = raw.get("edge", [])
    if not isinstance(edge_tables, list):
        p.add("edge", edge_tables, "must be an array of tables [[edge]]")
        edge_tables = []
    for jj, t in enumerate(edge_tables):
        where = f"edge[{jj}]"
        if not isinstance(t, dict):
            p.add(where, t, "must be a table ([[edge]])")
            continue
        r.unknown(t, where, _ONE_EDGE_KEYS, "edge field")
        ends = []
        for key in ("a", "b"):
            v = t.get(key)
            if not isinstance(v, str) or v not in index_of:
                p.add(f"{where}.{key}", v if key in t else "<missing>",
                      f"must name a GER (known: {', '.join(index_of) or 'none'})")  # fmt: skip
            else:
                ends.append(index_of[v])
        j = len(edges)
        names[f"edges[{j}]"] = where
        names[f"edges[{j}].link"] = where
        names[f"edges[{j}].p_ref_kw"] = "profiles"
        for key, attr in (("p_rn_kw", "p_rn_kw"), ("alpha_a", "alpha_a"), ("alpha_b", "alpha_b")):
            given = key if key in t else ("alpha" if key != "p_rn_kw" and "alpha" in t else "")
            names[f"edges[{j}].{attr}"] = (f"{where}.{given}" if given else
                                           f"edge_defaults.{key.split('_')[0] if key != 'p_rn_kw' else key}")  # fmt: skip
        ref = edge_profile()
        if "p_ref_kw" in t:
            names[f"edges[{j}].p_ref_kw"] = f"{where}.p_ref_kw"
            if isinstance(t["p_ref_kw"], dict):
                got = files.forecast(t["p_ref_kw"], f"{where}.p_ref_kw")
            else:
                v = r.number(t, "p_ref_kw", where)
                got = None if v is None else np.full(SLOTS, v)
            if got is None:
                continue
            ref = got
        e_rn = r.number(t, "p_rn_kw", where, p_rn)
        a_both = r.number(t, "alpha", where, alpha)
        a_a = r.number(t, "alpha_a", where, a_both)
        a_b = r.number(t, "alpha_b", where, a_both)
        if "link" in t:
            link = dict(_resolve_link(r, t["link"], f"{where}.link", presets))
        else:
            link = dict(default_link)
        link.update(_link_values(r, t, where))
        link["down"] = _down(r, t.get("down", []), f"{where}.down")
        if len(ends) < 2 or None in (e_rn, a_a, a_b):
            continue
        edges.append(EdgeSpec(a=ends[0], b=ends[1], p_ref_kw=ref, p_rn_kw=e_rn or 0.0,
                              alpha_a=a_a or 0.0, alpha_b=a_b or 0.0, link=_make_link(link)))  # fmt: skip

    faults = _faults(r, raw.get("fault", []), index_of, edges, gers, names)
    timing = _timing(r, r.table(raw, "timing"), mmpc)
    timings = {key: r.integer(fcs, key, "fcs", getattr(FcsTimings(), key)) for key in _FCS_KEYS}
    device = _device_params(r, dev_table) if "device" in raw else None
    p.raise_if_any()
    assert name is not None and method is not None and sample_ms is not None
    assert horizon is not None
    gers = _balance_typed(gers, edges, typed)
    sc = NetworkScenario(
        name=name,
        gers=tuple(gers),
        edges=tuple(edges),
        duration_ms=duration_ms,
        sample_ms=sample_ms,
        horizon=horizon,
        mmpc_method=method,
        mmpc_period_ms=mmpc_period_ms,
        mmpc_options={k: v for k, v in mmpc.items() if k != "plan_deadline_ms"},
        timings=FcsTimings(**timings),  # type: ignore[arg-type]
        seed=seed,
        device=device,
        timing=timing,
        faults=faults,
    )
    try:
        sc.validate(known_tracking=("flc", "none"), names=names)
    except ConfigError as exc:
        raise ConfigError(exc.records, source) from None
    return sc


class _FileProfiles:
    """The scenario's profiles from files (:mod:`ger_abm.io.profiles`), each read once and
    checked against the run: ``duration + horizon`` of 15-min slots (the MMPC's look-ahead
    after the run's last solve)."""

    def __init__(self, r: _Reader, base: Path, duration_ms: int, horizon: int | None,
                 sample_ms: int | None) -> None:  # fmt: skip
        self.r, self.base = r, base
        self.horizon = horizon if isinstance(horizon, int) and horizon > 0 else 0
        self.need_ms = max(duration_ms, 0) + self.horizon * profiles.SLOT_MS
        self.n_slots = max(-(-self.need_ms // profiles.SLOT_MS), 1)
        self.sample_ms = sample_ms if isinstance(sample_ms, int) and sample_ms > 0 else 1_000
        self.cache = profiles.FileCache()
        dur_h = duration_ms / 3.6e6
        self.need_what = f"duration {dur_h:g} h + the MMPC horizon {self.horizon} x 15 min"

    def read(self, value: Any, where: str) -> tuple[np.ndarray, profiles.Series, profiles.ProfileSpec] | None:
        spec = profiles.read_spec(self.r.p, value, where, self.base)
        if spec is None:
            return None
        series = profiles.load_series(self.r.p, spec, where, self.cache, self.need_ms, self.need_what)
        if series is None:
            return None
        return profiles.forecast(series, self.n_slots, spec.resample_ms), series, spec

    def forecast(self, value: Any, where: str) -> np.ndarray | None:
        got = self.read(value, where)
        return None if got is None else got[0]

    def u_layer(self, merged: dict[str, Any], t: dict[str, Any], where: str, i: int,
                errors: profiles.ErrorParams, names: dict[str, str]
                ) -> tuple[np.ndarray, profiles.UActuals, bool] | bool | None:  # fmt: skip
        """A GER's U-layer from files: (p_u_var before its ports' P_ref, its real-time
        source, whether it has typed sources); None without any; False after a problem."""
        keys = [k for k, _, _ in _U_PROFILES if k in merged]
        if not keys and "u_actual" not in merged:
            return None
        if not keys:
            self.r.p.add(f"{where if 'u_actual' in t else 'defaults'}.u_actual", merged["u_actual"],
                         "needs a forecast: u_profile, load_profile, pv_profile or wind_profile")  # fmt: skip
            return False
        f_total = np.zeros(self.n_slots)
        fine: list[tuple[profiles.Series, float]] = []
        sources: list[tuple[str, np.ndarray, float]] = []
        coarse = True
        ok = True
        for key, sign, kind in _U_PROFILES:
            if key not in merged:
                continue
            origin = where if key in t else "defaults"
            names[f"gers[{i}].p_u_var_kw"] = f"{origin}.{key}"
            got = self.read(merged[key], f"{origin}.{key}")
            if got is None:
                ok = False
                continue
            f, series, spec = got
            f_total += sign * f
            fine.append((series, sign))
            coarse = coarse and _on_slots(series, spec)
            if kind:
                rating = spec.rating_kw or float(np.max(np.abs(f), initial=0.0))
                sources.append((kind, f, rating))
        actual = None
        if "u_actual" in merged:
            origin = where if "u_actual" in t else "defaults"
            got = self.read(merged["u_actual"], f"{origin}.u_actual")
            if got is None:
                return False
            actual = got[1]
        if not ok:
            return False
        on = errors.enabled and bool(sources) and actual is None
        if actual is not None:
            src = profiles.UActuals(self.sample_ms, fine=((actual, 1.0),), forecast_kw=f_total)
        elif coarse:  # the sample means are the forecast: dP is the forecast error alone
            src = profiles.UActuals(self.sample_ms, sources=tuple(sources),
                                    errors=errors if on else None)  # fmt: skip
        else:
            src = profiles.UActuals(self.sample_ms, fine=tuple(fine), forecast_kw=f_total,
                                    sources=tuple(sources), errors=errors if on else None)  # fmt: skip
        return f_total, src, bool(sources)


def _on_slots(series: profiles.Series, spec: profiles.ProfileSpec) -> bool:
    """Whether the series is constant over every 15-min slot (its sample means are its
    forecast)."""
    return spec.resample_ms == profiles.SLOT_MS and bool(
        np.all(np.mod(series.t_ms[1:], profiles.SLOT_MS) == 0)
    )


def _balance_typed(gers: list[GerSpec], edges: list[EdgeSpec], typed: dict[int, float]) -> list[GerSpec]:
    """A GER whose U-layer is given by its sources (load, PV, wind: absolute powers) gets
    ``p_u_var = pv + wind - load + sum of its ports' P_ref into it``: the engine's U-layer
    power ``-sum P_ref + p_u_var`` is then the sources' net power."""
    if not typed:
        return gers
    out = list(gers)
    for i in typed:
        g = gers[i]
        n = np.size(g.p_u_var_kw)
        k = np.arange(n)
        total = np.asarray(g.p_u_var_kw, dtype=float).copy()
        for e in edges:
            if i in (e.a, e.b):
                ref = np.asarray(e.p_ref_kw, dtype=float)
                total += (1.0 if e.a == i else -1.0) * ref[k % ref.size]
        if g.grid is not None:
            ref = np.asarray(g.grid.p_ref_kw, dtype=float)
            total += ref[k % ref.size]
        out[i] = dataclasses.replace(g, p_u_var_kw=total)
    return out


def _presets(r: _Reader, raw: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The link presets: the shipped ones (:data:`PRESETS_FILE`), then the file's own
    ``[links.<name>]`` (a name given here replaces the shipped one), each checked."""
    shipped = tomllib.loads(PRESETS_FILE.read_text()).get("links", {})
    out: dict[str, dict[str, Any]] = {}
    quiet = _Reader(Problems("presets"))
    for name, t in shipped.items():
        out[name] = _link_values(quiet, t, f"links.{name}")
    own = raw.get("links", {})
    if not isinstance(own, dict):
        r.p.add("links", own, "must be a table of link presets ([links.<name>])")
        return out
    for name, t in own.items():
        where = f"links.{name}"
        if not isinstance(t, dict):
            r.p.add(where, t, "must be a table of a link's keys")
            continue
        r.unknown(t, where, _LINK_KEYS, "link field")
        values = _link_values(r, t, where)
        _make_link(values).validate(r.p, where)
        out[name] = values
    return out


def _resolve_link(r: _Reader, v: Any, where: str, presets: dict[str, dict[str, Any]]
                  ) -> dict[str, Any]:  # fmt: skip
    """``link = "lte"`` (a preset) or ``link = { latency_ms = ..., ... }``."""
    if isinstance(v, str):
        if v not in presets:
            r.p.add(where, v, f"is not a link preset (known: {', '.join(sorted(presets))})")
            return {}
        return presets[v]
    if isinstance(v, dict):
        r.unknown(v, where, _LINK_KEYS, "link field")
        return _link_values(r, v, where)
    r.p.add(where, v, "must be a preset's name or a table of a link's keys")
    return {}


def _link_values(r: _Reader, t: dict[str, Any], where: str) -> dict[str, Any]:
    """The link keys ``t`` gives, read and typed (LinkSpec.validate checks their ranges)."""
    out: dict[str, Any] = {}
    if "latency_ms" in t:
        out["latency_ms"] = r.integer(t, "latency_ms", where, 0)
    if "jitter" in t:
        out["jitter"] = r.string(t, "jitter", where, "none")
    for key in ("jitter_ms", "loss", "bandwidth_kbps"):
        if key in t:
            out[key] = r.number(t, key, where)
    if "burst" in t:
        b = t["burst"]
        if not isinstance(b, dict):
            r.p.add(f"{where}.burst", b, "must be a table { p_enter, p_exit, loss_bad }")
        else:
            r.unknown(b, f"{where}.burst", _BURST_KEYS, "burst field")
            vals = [r.number(b, key, f"{where}.burst") for key in ("p_enter", "p_exit", "loss_bad")]
            if None not in vals:
                out["burst"] = BurstSpec(*vals)  # type: ignore[arg-type]
    return {key: v for key, v in out.items() if v is not None}


def _make_link(values: dict[str, Any]) -> LinkSpec:
    return LinkSpec(**values)


def _down(r: _Reader, v: Any, where: str) -> tuple[tuple[int, int], ...]:
    """``down = [[from_s, to_s], ...]``: outages, s -> ms."""
    if not isinstance(v, list):
        r.p.add(where, v, "must be a list of [from_s, to_s] pairs")
        return ()
    out: list[tuple[int, int]] = []
    for j, w in enumerate(v):
        ok = isinstance(w, list) and len(w) == 2
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w)
        ok = ok and all(math.isfinite(x) and 0 <= x <= MAX_DURATION_MS / 1000 for x in w)
        if not ok or not round(w[0] * 1000) < round(w[1] * 1000):
            r.p.add(f"{where}[{j}]", w, "must be [from_s, to_s] with 0 <= from < to <= 366 days")
            continue
        out.append((round(w[0] * 1000), round(w[1] * 1000)))
    return tuple(out)


#: A ``[[fault]]``'s keys: every fault's, then each kind's own.
_FAULT_COMMON = {"kind", "start_min", "end_min"}
_FAULT_KEYS = {
    "ger_offline": {"ger", "hold_ms"},
    "converter": {"ger", "layer", "port", "fallback_kw"},
    "link_flap": {"edge", "mean_up_s", "mean_down_s"},
    "loss_burst": {"edge", "loss"},
    "solver": {"ger", "mode", "budget_ms"},
    "bad_measurement": {"ger", "mode", "bias_kwh"},
}


def _faults(r: _Reader, tables: Any, index_of: dict[str, int], edges: list[EdgeSpec],
            gers: list[GerSpec], names: dict[str, str]) -> tuple[FaultSpec, ...]:  # fmt: skip
    """``[[fault]]``: each fault's kind, window (minutes), target by name (``ger = "DER3"``,
    ``edge = ["DER2", "DER3"]``, ``port = "DER2"`` or ``"grid"``) and parameters (ms, s,
    kW, kWh as their names say); the windows and ranges are checked here in the file's
    units, the rest by :meth:`NetworkScenario.validate` under the file's names."""
    p = r.p
    if not isinstance(tables, list):
        p.add("fault", tables, "must be an array of tables [[fault]]")
        return ()
    pair_index: dict[tuple[int, int], int] = {}
    for k, edge in enumerate(edges):
        pair_index[(edge.a, edge.b)] = pair_index[(edge.b, edge.a)] = k
    out: list[FaultSpec] = []
    for j, t in enumerate(tables):
        w = f"fault[{j}]"
        if not isinstance(t, dict):
            p.add(w, t, "must be a table ([[fault]])")
            continue
        kind = t.get("kind")
        if kind not in FAULT_KINDS:
            p.add(f"{w}.kind", kind if kind is not None else "<missing>",
                  f"must be one of {', '.join(FAULT_KINDS)}")  # fmt: skip
            continue
        r.unknown(t, w, _FAULT_COMMON | _FAULT_KEYS[kind], f"field of a {kind} fault")
        for attr, key in (("start_ms", "start_min"), ("end_ms", "end_min"), ("ger", "ger"),
                          ("edge", "edge"), ("port", "port"), ("layer", "layer"),
                          ("fallback_kw", "fallback_kw"), ("hold_ms", "hold_ms"),
                          ("mean_up_ms", "mean_up_s"), ("mean_down_ms", "mean_down_s"),
                          ("loss", "loss"), ("mode", "mode"), ("budget_ms", "budget_ms"),
                          ("bias_kwh", "bias_kwh")):  # fmt: skip
            names[f"faults[{len(out)}].{attr}"] = f"{w}.{key}"
        kw: dict[str, Any] = {"kind": kind}
        start = r.number(t, "start_min", w)
        end = r.number(t, "end_min", w, math.inf) if "end_min" in t else None
        if start is None or ("end_min" in t and end is None):
            continue
        if not (math.isfinite(start) and 0 <= start <= _MAX_DURATION_MIN):
            p.add(f"{w}.start_min", t["start_min"],
                  f"must be a finite number of minutes in [0, {_MAX_DURATION_MIN}]")  # fmt: skip
            continue
        kw["start_ms"] = round(start * MS_PER_MIN)
        if end is not None:
            if not (math.isfinite(end) and start < end <= _MAX_DURATION_MIN
                    and round(end * MS_PER_MIN) > kw["start_ms"]):  # fmt: skip
                p.add(f"{w}.end_min", t["end_min"],
                      f"must be a finite number of minutes in (start_min = {start:g}, "
                      f"{_MAX_DURATION_MIN}]")  # fmt: skip
                continue
            kw["end_ms"] = round(end * MS_PER_MIN)
        if TARGET[kind] == "ger":
            who = t.get("ger", "<missing>")
            i = _ger_ref(who, index_of, len(gers))
            if i is None:
                p.add(f"{w}.ger", who, "must name a GER of [[ger]] (its name, or its 0-based "
                      "index)")  # fmt: skip
                continue
            kw["ger"] = i
        else:
            pair = t.get("edge", "<missing>")
            ends = [_ger_ref(x, index_of, len(gers)) for x in pair] if (
                isinstance(pair, list) and len(pair) == 2) else [None]  # fmt: skip
            ek = pair_index.get(tuple(ends)) if None not in ends else None  # type: ignore[arg-type]
            if ek is None:
                p.add(f"{w}.edge", pair, "must be a link [a, b] of the topology, by the GERs' "
                      "names or 0-based indices")  # fmt: skip
                continue
            kw["edge"] = ek
        if kind == "converter":
            layer = r.string(t, "layer", w, "R")
            kw["layer"] = layer
            if layer in ("R", "F"):
                port = t.get("port", "<missing>")
                if port == "grid":
                    kw["port"] = -1
                else:
                    nb = _ger_ref(port, index_of, len(gers))
                    ek = pair_index.get((kw["ger"], nb)) if nb is not None else None
                    if ek is None:
                        p.add(f"{w}.port", port, f"must be 'grid' or the name of a neighbour of "
                              f"{gers[kw['ger']].name if kw['ger'] < len(gers) else kw['ger']}")  # fmt: skip
                        continue
                    kw["port"] = ek
            elif layer == "B" and "port" in t:
                p.add(f"{w}.port", t["port"], "is not a field of a B-layer fault (the buffer's)")
            kw["fallback_kw"] = _bounded(r, t, "fallback_kw", w, 0.0, 0.0, 1e6)
        for key in ("hold_ms", "budget_ms"):
            if key in _FAULT_KEYS[kind]:
                kw[key] = r.integer(t, key, w, 1_000 if key == "hold_ms" else 60_000)
        for key, attr in (("mean_up_s", "mean_up_ms"), ("mean_down_s", "mean_down_ms")):
            if key in _FAULT_KEYS[kind]:
                v = _bounded(r, t, key, w, 600.0 if key == "mean_up_s" else 60.0, 1.0, 86_400.0)
                kw[attr] = None if v is None else v * 1000.0
        for key, default, lo, hi in (("loss", 1.0, 0.0, 1.0), ("bias_kwh", 0.0, -1e6, 1e6)):
            if key in _FAULT_KEYS[kind]:
                kw[key] = _bounded(r, t, key, w, default, lo, hi)
        if "mode" in _FAULT_KEYS[kind]:
            kw["mode"] = r.string(t, "mode", w, "fail" if kind == "solver" else "bias")
        if any(v is None for v in kw.values()):
            continue
        out.append(FaultSpec(**kw))
    return tuple(out)


def _bounded(r: _Reader, t: dict[str, Any], key: str, where: str, default: float, lo: float,
             hi: float) -> float | None:  # fmt: skip
    """A number in ``[lo, hi]`` as the file gives it, or None (the problem recorded)."""
    before = len(r.p.items)
    v = r.bounded(t, key, where, default, lo, hi)
    return None if len(r.p.items) > before else v


def _ger_ref(v: Any, index_of: dict[str, int], n: int) -> int | None:
    """A GER named in a file: its name, or its 0-based index."""
    if isinstance(v, str):
        return index_of.get(v)
    if isinstance(v, int) and not isinstance(v, bool) and 0 <= v < n:
        return v
    return None


def _timing(r: _Reader, t: dict[str, Any], mmpc: dict[str, Any]) -> TimingSpec:
    """``[timing]`` compute times (ms, or ``{ ms, jitter, jitter_ms }``) and
    ``[mmpc] plan_deadline_ms`` (taken out of the solver's options)."""
    delays: dict[str, Delay] = {}
    for key in ("mmpc_compute_ms", "flc_compute_ms"):
        if key not in t:
            continue
        v, where = t[key], f"timing.{key}"
        if isinstance(v, dict):
            r.unknown(v, where, _DELAY_KEYS, "compute-time field")
            ms = r.number(v, "ms", where, 0.0)
            jit = r.string(v, "jitter", where, "none")
            jms = r.number(v, "jitter_ms", where, 0.0)
            if None not in (ms, jit, jms):
                delays[key] = Delay(ms, jit, jms)  # type: ignore[arg-type]
        else:
            ms = r.number(t, key, "timing")
            if ms is not None:
                delays[key] = Delay(ms)
    deadline = TimingSpec().plan_deadline_ms
    if "plan_deadline_ms" in mmpc:
        d = r.integer(mmpc, "plan_deadline_ms", "mmpc", deadline)
        deadline = deadline if d is None else d
    return TimingSpec(mmpc_compute=delays.get("mmpc_compute_ms", Delay()),
                      flc_compute=delays.get("flc_compute_ms", Delay()),
                      plan_deadline_ms=deadline)  # fmt: skip


def _device_params(r: _Reader, table: dict[str, Any]) -> DeviceParams | None:
    """``[device]``: the device model on (``enabled = true``) and its parameters (checked
    also when it is off)."""
    p = r.p
    before = len(p.items)
    enabled = table.get("enabled", bool(table))
    if not isinstance(enabled, bool):
        p.add("device.enabled", enabled, "must be true or false")
    kw: dict[str, Any] = {}
    for key in ("u_bus_v", "j_per_kw", "tau_r_ms", "tau_b_ms", "bandwidth_rad_s",
                "trip_band_pct"):  # fmt: skip
        if key in table:
            kw[key] = r.number(table, key, "device")
    if "window_ms" in table:
        kw["window_ms"] = r.integer(table, "window_ms", "device", 150)
    cap = table.get("capture_s", [])
    windows: list[tuple[int, int]] = []
    if not isinstance(cap, list):
        p.add("device.capture_s", cap, "must be a list of [start, end] pairs, s")
        cap = []
    total_ms = 0
    for j, w in enumerate(cap):
        ok = isinstance(w, list) and len(w) == 2
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w)
        ok = ok and all(math.isfinite(x) and 0 <= x <= MAX_DURATION_MS / 1000 for x in w)
        if ok:
            a, b = round(w[0] * 1000), round(w[1] * 1000)
            ok = a < b
        if not ok:
            p.add(f"device.capture_s[{j}]", w,
                  "must be [start, end], s, with 0 <= start < end <= 366 days (1 ms apart)")  # fmt: skip
            continue
        windows.append((a, b))
        total_ms += b - a
    if total_ms > MAX_CAPTURE_MS:
        p.add("device.capture_s", cap, f"must keep at most {MAX_CAPTURE_MS // 1000} s in all")
    if len(p.items) > before or any(v is None for v in kw.values()):
        return None
    params = DeviceParams(capture_ms=tuple(windows), **kw)
    params.validate("device", p)
    return params if enabled is True and len(p.items) == before else None


def load_network(path: str | Path) -> NetworkScenario:
    """Read and validate a network scenario file."""
    return network_from_dict(read_toml(path), str(path))
