"""Network scenario files (TOML) -> :class:`ger_abm.engine.NetworkScenario`.

The file names defaults, the GERs, the topology and how the profiles are made; every
problem is collected and reported at once, naming the field and the value.

Profiles are synthetic and deterministic: drawn from a child stream of the scenario's seed
(``[profiles]``), so that a file stays small and a run is reproducible.  Per GER, the
short-term U-layer variation ``p_u_var`` is a sinusoid of random phase, amplitude
``u_var_amplitude_kw * U(0.5, 1)`` and period ``u_var_period_h``, plus
``N(0, u_var_noise_kw)`` per 15-min slot; per edge,
the medium-time dispatch is ``N(0, edge_level_kw)`` plus a daily sinusoid of amplitude
``edge_amplitude_kw * U(0.5, 1)``; a grid port's dispatch is ``grid_p_ref_kw``.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.device.fleet import DeviceParams
from ger_abm.engine.kernel import MS_PER_MIN
from ger_abm.engine.network import LinkSpec
from ger_abm.engine.protocol import FcsTimings
from ger_abm.engine.spec import EdgeSpec, GerSpec, GridPortSpec, NetworkScenario
from ger_abm.errors import ConfigError, Problems

SLOTS = 96
_GER_KEYS = {
    "name",
    "role",
    "e_min_kwh",
    "e_max_kwh",
    "e_init_kwh",
    "p_bn_kw",
    "eta_ch",
    "eta_dis",
    "e_bd_kwh",
    "p_cn_kw",
    "sigma_kw",
    "tau_s",
    "tracking",
    "grid_p_ref_kw",
    "grid_p_rn_kw",
    "grid_alpha",
}
_EDGE_KEYS = {"p_rn_kw", "alpha", "latency_ms", "jitter", "jitter_ms", "loss"}


def read_toml(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a ConfigError naming the file.

    A file may start from another: ``[case] extends = "other.toml"`` (relative to the file)
    takes the other file's tables and overrides them table by table, key by key; an array
    of tables (``[[ger]]``) given here replaces the other's whole.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError([f"{path}: no such file"]) from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError([f"{path}: {exc}"]) from exc
    base = raw.get("case", {}).get("extends") if isinstance(raw.get("case"), dict) else None
    if base is None:
        return raw
    if not isinstance(base, str):
        raise ConfigError([f"case.extends = {base!r} must be a file name"], str(path))
    parent = (path.parent / base).resolve()
    if parent in _chain or parent == path.resolve():
        raise ConfigError([f"case.extends = {base!r} makes a cycle"], str(path))
    if not parent.is_file():
        raise ConfigError([f"case.extends = {base!r}: {parent}: no such file"], str(path))
    merged = read_toml(parent, (*_chain, path.resolve()))
    for key, value in raw.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    merged["case"].pop("extends", None)
    return merged


def _num(
    p: Problems, table: dict[str, Any], key: str, where: str, default: float | None = None
) -> float:
    v = table.get(key, default)
    if v is None:
        p.add(f"{where}.{key}", "<missing>", "is required")
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, int | float):
        p.add(f"{where}.{key}", v, "must be a number")
        return float("nan")
    return float(v)


def network_from_dict(raw: dict[str, Any], source: str = "<dict>") -> NetworkScenario:
    """Build and validate a network scenario from a parsed TOML document."""
    p = Problems(source)
    case = raw.get("case", {})
    run = raw.get("run", {})
    defaults = raw.get("defaults", {})
    edge_def = raw.get("edge_defaults", {})
    prof = raw.get("profiles", {})
    topo = raw.get("topology", {})
    ger_tables = raw.get("ger", [])
    for key in set(defaults) - (_GER_KEYS - {"name"}):
        p.add(f"defaults.{key}", defaults[key], "is not a known GER field")
    for key in set(edge_def) - _EDGE_KEYS:
        p.add(f"edge_defaults.{key}", edge_def[key], "is not a known edge field")
    if not isinstance(ger_tables, list) or not ger_tables:
        p.add("ger", ger_tables, "must be a non-empty array of tables [[ger]]")
        p.raise_if_any()
    seed = run.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        p.add("run.seed", seed, "must be a non-negative integer")
        seed = 0
    dur_min = _num(p, run, "duration_min", "run")
    sample_ms = run.get("sample_ms", 1_000)
    horizon = run.get("horizon", 24)
    method = run.get("mmpc_method", "exact")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF11E]))
    k = np.arange(SLOTS)
    u_amp = _num(p, prof, "u_var_amplitude_kw", "profiles", 15.0)
    u_noise = _num(p, prof, "u_var_noise_kw", "profiles", 3.0)
    e_level = _num(p, prof, "edge_level_kw", "profiles", 15.0)
    e_amp = _num(p, prof, "edge_amplitude_kw", "profiles", 20.0)
    u_period = _num(p, prof, "u_var_period_h", "profiles", 24.0)
    if not u_period > 0:
        p.add("profiles.u_var_period_h", u_period, "must be > 0")
        u_period = 24.0
    mmpc_period = _num(p, run, "mmpc_period_min", "run", 15.0)
    gers: list[GerSpec] = []
    for i, t in enumerate(ger_tables):
        where = f"ger[{i}]"
        for key in set(t) - _GER_KEYS:
            p.add(f"{where}.{key}", t[key], "is not a known GER field")
        merged = {**defaults, **t}
        u_var = u_amp * rng.uniform(0.5, 1.0) * np.sin(
            2 * np.pi * (k / (4 * u_period) + rng.uniform())
        ) + rng.normal(0.0, max(u_noise, 0.0), SLOTS)
        grid = None
        if "grid_p_ref_kw" in merged:
            grid = GridPortSpec(
                p_ref_kw=np.full(SLOTS, _num(p, merged, "grid_p_ref_kw", where)),
                p_rn_kw=_num(p, merged, "grid_p_rn_kw", where, 200.0),
                alpha=_num(p, merged, "grid_alpha", where, 0.2),
            )
        fields: dict[str, Any] = {}
        for key in (
            "e_min_kwh",
            "e_max_kwh",
            "e_init_kwh",
            "p_bn_kw",
            "eta_ch",
            "eta_dis",
            "e_bd_kwh",
            "p_cn_kw",
            "sigma_kw",
            "tau_s",
        ):
            if key in merged:
                fields[key] = _num(p, merged, key, where)
        gers.append(
            GerSpec(
                name=str(merged.get("name", f"DER{i + 1}")),
                role=str(merged.get("role", "slave")),
                tracking=str(merged.get("tracking", "flc")),
                p_u_var_kw=u_var,
                grid=grid,
                **fields,
            )
        )
    edges: list[EdgeSpec] = []
    pairs = topo.get("edges", [])
    if not isinstance(pairs, list) or not pairs:
        p.add("topology.edges", pairs, "must list at least one [a, b] pair")
        pairs = []
    link = LinkSpec(
        latency_ms=int(edge_def.get("latency_ms", 20)),
        jitter=str(edge_def.get("jitter", "exponential")),
        jitter_ms=float(edge_def.get("jitter_ms", 5.0)),
        loss=float(edge_def.get("loss", 0.0)),
    )
    alpha = _num(p, edge_def, "alpha", "edge_defaults", 0.2)
    p_rn = _num(p, edge_def, "p_rn_kw", "edge_defaults", 160.0)
    for j, pair in enumerate(pairs):
        if not (
            isinstance(pair, list) and len(pair) == 2 and all(isinstance(x, int) for x in pair)
        ):
            p.add(f"topology.edges[{j}]", pair, "must be a pair of GER indices [a, b]")
            continue
        ref = rng.normal(0.0, max(e_level, 0.0)) + e_amp * rng.uniform(0.5, 1.0) * np.sin(
            2 * np.pi * (k / SLOTS + rng.uniform())
        )
        edges.append(
            EdgeSpec(
                a=pair[0],
                b=pair[1],
                p_ref_kw=ref,
                p_rn_kw=p_rn,
                alpha_a=alpha,
                alpha_b=alpha,
                link=link,
            )
        )
    fcs = raw.get("fcs", {})
    timings = FcsTimings(
        offer_deadline_ms=int(fcs.get("offer_deadline_ms", 2_000)),
        accept_deadline_ms=int(fcs.get("accept_deadline_ms", 4_000)),
        exchange_ms=int(fcs.get("exchange_ms", 6_000)),
    )
    device = _device_params(p, raw.get("device", {}))
    mmpc = raw.get("mmpc", {})
    if not isinstance(mmpc, dict):
        p.add("mmpc", mmpc, "must be a table of solver options ([mmpc])")
        mmpc = {}
    p.raise_if_any()
    sc = NetworkScenario(
        name=str(case.get("name", "network")),
        gers=tuple(gers),
        edges=tuple(edges),
        duration_ms=round(dur_min * MS_PER_MIN),
        sample_ms=sample_ms,
        horizon=horizon,
        mmpc_method=method,
        mmpc_period_ms=round(mmpc_period * MS_PER_MIN),
        mmpc_options=dict(mmpc),
        timings=timings,
        seed=seed,
        device=device,
    )
    try:
        sc.validate(known_tracking=("flc", "none"))
    except ConfigError as exc:
        raise ConfigError(
            _in_file_terms(exc.problems, ger_tables, defaults, edge_def), source
        ) from exc
    return sc


_DEVICE_KEYS = {"enabled", "u_bus_v", "j_per_kw", "tau_r_ms", "tau_b_ms", "bandwidth_rad_s",
                "window_ms", "capture_s"}  # fmt: skip


def _device_params(p: Problems, table: dict[str, Any]) -> DeviceParams | None:
    """``[device]``: the device model on (``enabled = true``) and its parameters."""
    if not isinstance(table, dict):
        p.add("device", table, "must be a table")
        return None
    for key in sorted(set(table) - _DEVICE_KEYS):
        p.add(f"device.{key}", table[key], f"is not a known device field {sorted(_DEVICE_KEYS)}")
    enabled = table.get("enabled", bool(table))
    if not isinstance(enabled, bool):
        p.add("device.enabled", enabled, "must be true or false")
        return None
    if not enabled:
        return None
    kw: dict[str, Any] = {}
    for key in ("u_bus_v", "j_per_kw", "tau_r_ms", "tau_b_ms", "bandwidth_rad_s"):
        if key in table:
            kw[key] = _num(p, table, key, "device")
    if "window_ms" in table:
        win = table["window_ms"]
        if isinstance(win, bool) or not isinstance(win, int):
            p.add("device.window_ms", win, "must be an integer")
        else:
            kw["window_ms"] = win
    cap = table.get("capture_s", [])
    windows: list[tuple[int, int]] = []
    if not isinstance(cap, list):
        p.add("device.capture_s", cap, "must be a list of [start, end] pairs, s")
        cap = []
    for j, w in enumerate(cap):
        ok = isinstance(w, list) and len(w) == 2
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w)
        if not ok or not 0 <= w[0] < w[1]:
            p.add(f"device.capture_s[{j}]", w, "must be [start, end] with 0 <= start < end, s")
            continue
        windows.append((round(w[0] * 1000), round(w[1] * 1000)))
    return DeviceParams(capture_ms=tuple(windows), **kw)  # checked with the whole scenario


_GER_FIELD = re.compile(r"^gers\[(\d+)\]\.(\w+) = (.*)$")
_LINK_FIELD = re.compile(r"^edges\[(\d+)\]\.link\.(\w+) = (.*)$")


def _in_file_terms(
    problems: tuple[str, ...],
    ger_tables: list[dict[str, Any]],
    defaults: dict[str, Any],
    edge_def: dict[str, Any],
) -> list[str]:
    """Name the problems as the file does: a value from ``[defaults]`` once, as
    ``defaults.<field>``; the run length as ``run.duration_min``; GERs as ``ger[i]``."""
    out: list[str] = []
    for prob in problems:
        m = _GER_FIELD.match(prob)
        n = _LINK_FIELD.match(prob)
        if m and m.group(2) not in ger_tables[int(m.group(1))] and m.group(2) in defaults:
            prob = f"defaults.{m.group(2)} = {m.group(3)}"
        elif m:
            prob = f"ger[{m.group(1)}].{m.group(2)} = {m.group(3)}"
        elif n and n.group(2) in edge_def:
            prob = f"edge_defaults.{n.group(2)} = {n.group(3)}"
        elif prob.startswith("edges["):
            prob = "topology." + prob.replace(".(a, b) = (", " = [", 1).replace(")", "]", 1)
        elif prob.startswith("mmpc_options."):
            prob = "mmpc." + prob[len("mmpc_options.") :]
        elif prob.startswith("duration_ms = "):
            value, _, why = prob[len("duration_ms = ") :].partition(" ")
            prob = f"run.duration_min = {int(value) / 60_000:g} {why.replace('180000', '3 min (180000 ms)')}"
        if prob not in out:
            out.append(prob)
    return out


def load_network(path: str | Path) -> NetworkScenario:
    """Read and validate a network scenario file."""
    return network_from_dict(read_toml(path), str(path))
