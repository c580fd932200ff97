"""A GER network on a SimBench feeder (needs the data extra: ``pip install "ger-abm[data]"``).

A network scenario with a ``[simbench]`` table gets its GERs, edges and profiles from a
SimBench grid (default ``1-MV-rural--0-sw``: 97 buses, 96 loads, 102 generators)::

    [simbench]
    code = "1-MV-rural--0-sw"
    gers = 8                      # N GERs, one of them the master
    start = "2016-06-21 00:00"    # where in the SimBench year (2016, 15-min) the run starts

**Where the GERs go (the rule).**  The MV feeder with its switches as SimBench sets them is a
tree rooted at the HV/MV transformers' busbar.  Each bus weighs its installed power (the
loads' ``p_mw`` plus the generators' ``p_mw``).  The tree is cut into N connected parts of
about equal weight, bottom-up: walking from the leaves to the busbar, a subtree whose uncut
weight reaches a threshold becomes a part; at the busbar, which is not cut, while what is
left reaches the threshold its heaviest uncut feeder becomes a part (a second variant; the
first leaves the busbar whole); what remains is the master's.  Of the variants and
thresholds (1,000 steps up to the total) that make N parts, the one whose largest part is
the lightest.  The GER of a part sits at the part's root (its bus nearest the
transformer) and is named ``B<bus>``; the part left at the busbar (all the transformers' busbars) is the **master**, with
the grid port (the transformers' side).  Each GER's U-layer is the loads and generators of
its part; an R-port link joins the GER of each part to the GER of the part its root hangs
from (the feeder's path), so the GERs form a tree with the master at its root.

**Profiles.**  The SimBench year of 15-min profiles (``simbench.get_absolute_values``) summed
over each part: its load, its PV (SimBench's PV plants and the LV grids' aggregated
renewables, ``lv_RES``), its wind, and its other generation (biomass, hydro), in kW, as
profile files (:mod:`ger_abm.io.profiles`) of a Parquet table the builder writes into the
cache.  The U-layer forecast is the 15-min value; the medium-time dispatch P_ref of the edge
into a part's parent is the hourly mean of the power the part's subtree exports (its
generation less its load: ``resample = "1h"``), the master's grid port the hourly mean of
what the whole feeder imports.  The real-time actuals are the forecast plus the forecast-
error models (Gaussian load and wind, Beta PV; ``[forecast_error]``); other generation
has none.

**Ratings** (``[simbench]``, each a number): a GER's buffer ``p_bn_kw = buffer_share x``
the largest |15-min power - hourly mean| of its U-layer over the year (default 1.0, at least
10 kW); ``e_max_kwh = buffer_hours x p_bn_kw`` (default 1 h), ``e_min_kwh = 10 %``,
``e_init_kwh = 50 %`` of it, the FLC's ``e_bd_kwh = 75 %`` of it and ``p_cn_kw = p_bn_kw``; a
port's rating ``port_margin x`` the largest hourly flow of the year on it (default 1.5).
The other GER fields come from ``[defaults]`` as usual.

**Cache.**  SimBench's loader takes a few seconds; the grid (pickled) and its profiles
(Parquet) are kept under ``$GER_ABM_CACHE`` (default ``$XDG_CACHE_HOME/ger-abm`` or
``~/.cache/ger-abm``), per code and simbench version, and each layout's part profiles
beside them.  A file there that cannot be read is rebuilt.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import math
import os
import pickle
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ger_abm.errors import ConfigError, Problems

NEED_EXTRA = 'the SimBench feeder needs the data extra: pip install "ger-abm[data]"'
DEFAULT_CODE = "1-MV-rural--0-sw"
KEYS = {"code", "gers", "start", "buffer_share", "buffer_hours", "port_margin"}
YEAR_START = "2016-01-01 00:00"


def available() -> bool:
    """Whether simbench (and so pandapower) can be imported."""
    return importlib.util.find_spec("simbench") is not None and (
        importlib.util.find_spec("pandapower") is not None
    )


def require() -> None:
    """A one-line ConfigError (exit 2) naming the extra when it is not installed."""
    if not available():
        raise ConfigError([NEED_EXTRA])


@dataclass(frozen=True)
class Settings:
    """``[simbench]``."""

    code: str = DEFAULT_CODE
    gers: int = 8
    start: str = "2016-06-21 00:00"
    buffer_share: float = 1.0
    buffer_hours: float = 1.0
    port_margin: float = 1.5


def read_settings(p: Problems, t: Any) -> Settings | None:
    if not isinstance(t, dict):
        p.add("simbench", t, "must be a table ([simbench])")
        return None
    before = len(p.items)
    for key in sorted(set(t) - KEYS):
        p.add(f"simbench.{key}", t[key],
              f"is not a known field of [simbench] (known: {', '.join(sorted(KEYS))})")  # fmt: skip
    out: dict[str, Any] = {}
    code = t.get("code", DEFAULT_CODE)
    if not isinstance(code, str) or not code.strip():
        p.add("simbench.code", code, "must be a SimBench code such as '1-MV-rural--0-sw'")
    else:
        out["code"] = code
    n = t.get("gers", 8)
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 40:
        p.add("simbench.gers", n, "must be an integer in [2, 40]")
    else:
        out["gers"] = n
    start = t.get("start", Settings.start)
    import pandas as pd

    try:
        ts = pd.Timestamp(start)
        ok = not pd.isna(ts) and pd.Timestamp(YEAR_START) <= ts < pd.Timestamp("2017-01-01")
    except (ValueError, TypeError):
        ok = False
    if not ok:
        p.add("simbench.start", start, "must be a date and time in 2016, SimBench's year")
    else:
        out["start"] = str(ts)
    for key, lo, hi in (("buffer_share", 0.0, 100.0), ("buffer_hours", 0.0, 1000.0),
                        ("port_margin", 1.0, 100.0)):  # fmt: skip
        if key in t:
            v = t[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                (math.isfinite(v) and lo < v <= hi) or (key == "port_margin" and v == lo)
            ):
                p.add(f"simbench.{key}", v, f"must be a number in ({lo:g}, {hi:g}]")
            else:
                out[key] = float(v)
    return Settings(**out) if len(p.items) == before else None


POWER_FLOW_KEYS = {"enabled", "reference"}


def read_power_flow(p: Problems, t: Any) -> dict[str, bool]:
    """``[power_flow]``: ``enabled`` (default true), ``reference`` (default false: also
    solve each step with SimBench's own values and no GER, for comparison)."""
    out = {"enabled": True, "reference": False}
    if not isinstance(t, dict):
        p.add("power_flow", t, "must be a table ([power_flow])")
        return out
    for key in sorted(set(t) - POWER_FLOW_KEYS):
        p.add(f"power_flow.{key}", t[key],
              f"is not a known field of [power_flow] (known: {', '.join(sorted(POWER_FLOW_KEYS))})")  # fmt: skip
    for key in sorted(POWER_FLOW_KEYS & set(t)):
        if not isinstance(t[key], bool):
            p.add(f"power_flow.{key}", t[key], "must be true or false")
        else:
            out[key] = t[key]
    return out



# ------------------------------------------------------------------ the grid, cached


def cache_dir() -> Path:
    env = os.environ.get("GER_ABM_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ger-abm"


def _atomic_write(path: Path, write: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


_TABLES = ("bus", "line", "switch", "trafo", "load", "sgen")


class Grid:
    """A SimBench grid and its year of absolute profiles (MW, Mvar; row k = 15-min step k
    from 2016-01-01 00:00).

    Attributes:
        tables: the grid's tables (``bus``, ``line``, ``switch``, ``trafo``, ``load``,
            ``sgen``: plain DataFrames, for the layout and the profiles, read without
            importing pandapower).
        net: the pandapower net (for the power flow), read from the cache when first asked.
    """

    def __init__(self, tables: Any, load_p: np.ndarray, load_q: np.ndarray, sgen_p: np.ndarray,
                 code: str, net: Any = None, net_file: Path | None = None) -> None:  # fmt: skip
        self.tables, self.load_p, self.load_q, self.sgen_p, self.code = tables, load_p, load_q, sgen_p, code
        self._net, self._net_file = net, net_file

    @property
    def net(self) -> Any:
        if self._net is None:
            assert self._net_file is not None
            with self._net_file.open("rb") as fh:
                self._net = pickle.load(fh)
        return self._net


def _simbench_version() -> str:
    from importlib.metadata import version

    return version("simbench")


@functools.lru_cache(maxsize=2)
def load_grid(code: str) -> Grid:
    """The grid ``code``, from the cache when it is there (else SimBench's loader, then
    cached); kept in the process for the power-flow check (which copies the net)."""
    require()
    import pandas as pd

    folder = cache_dir() / f"simbench-{code}-{_simbench_version()}"
    net_file, prof_file = folder / "net.pickle", folder / "profiles.parquet"
    tables_file = folder / "tables.pickle"
    try:
        with tables_file.open("rb") as fh:
            tables = SimpleNamespace(**pickle.load(fh))
        prof = pd.read_parquet(prof_file)
        n_l, n_s = len(tables.load), len(tables.sgen)
        cols = prof.columns
        if not net_file.is_file() or len(cols) != 2 * n_l + n_s:
            raise ValueError("an incomplete cache")
        return Grid(tables, prof[cols[:n_l]].to_numpy(), prof[cols[n_l:2 * n_l]].to_numpy(),
                    prof[cols[2 * n_l:]].to_numpy(), code, net_file=net_file)  # fmt: skip
    except Exception:  # absent or unreadable: rebuild it
        pass
    import simbench as sb

    try:
        net = sb.get_simbench_net(code)
    except Exception as exc:
        raise ConfigError([f"simbench.code = {code!r} could not be loaded by simbench "
                           f"({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"]) from None  # fmt: skip
    av = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    lp = av[("load", "p_mw")].reindex(columns=net.load.index).to_numpy(dtype=float)
    lq = av[("load", "q_mvar")].reindex(columns=net.load.index).to_numpy(dtype=float)
    sp = av[("sgen", "p_mw")].reindex(columns=net.sgen.index).to_numpy(dtype=float)
    net.profiles = {}  # kept as arrays below; the net stays small
    table = pd.DataFrame(np.hstack([lp, lq, sp]), columns=[
        *(f"load_p_{i}" for i in net.load.index), *(f"load_q_{i}" for i in net.load.index),
        *(f"sgen_p_{i}" for i in net.sgen.index)])  # fmt: skip
    plain = {name: pd.DataFrame(net[name]).copy() for name in _TABLES}
    try:
        _atomic_write(prof_file, lambda f: table.to_parquet(f))
        _atomic_write(net_file, lambda f: f.write_bytes(pickle.dumps(net)))
        _atomic_write(tables_file, lambda f: f.write_bytes(pickle.dumps(plain)))
    except OSError:
        pass  # no cache: the next build loads it again
    return Grid(SimpleNamespace(**plain), lp, lq, sp, code, net=net)


# ------------------------------------------------------------------ the layout


@dataclass(frozen=True)
class Layout:
    """Where the GERs are: ``ger_bus[g]`` GER g's bus (g = 0 the master), ``part[bus]`` the
    GER whose part holds the bus, ``parent[g]`` the GER g's part hangs from (-1: the
    master)."""

    ger_bus: tuple[int, ...]
    part: dict[int, int]
    parent: tuple[int, ...]

    @property
    def names(self) -> list[str]:
        return [f"B{b}" for b in self.ger_bus]


def layout(net: Any, n: int) -> Layout:
    """The rule of the module's docstring: N connected parts of about equal installed
    power, bottom-up from the leaves, the master at the transformers' busbar."""
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(int(b) for b in net.bus.index)
    for _, ln in net.line[net.line.in_service].iterrows():
        g.add_edge(int(ln.from_bus), int(ln.to_bus), kind="l", idx=ln.name)
    for _, sw in net.switch.iterrows():  # open switches cut; a closed bus-bus switch joins
        if sw.et == "l" and not sw.closed:
            a, b = _line_ends(net, sw)
            if g.has_edge(a, b):
                g.remove_edge(a, b)
        elif sw.et == "b" and sw.closed:
            g.add_edge(int(sw.bus), int(sw.element), kind="b")
    lv = [int(b) for b in net.trafo.lv_bus]
    root = lv[0]
    at_trafo = set(lv)  # the transformers' busbars stay with the master
    tree_nodes = nx.node_connected_component(g, root)
    tree = nx.bfs_tree(g.subgraph(tree_nodes), root)
    weight = {b: 0.0 for b in tree_nodes}
    for _, ld in net.load.iterrows():
        if int(ld.bus) in weight:
            weight[int(ld.bus)] += abs(float(ld.p_mw))
    for _, sg in net.sgen.iterrows():
        if int(sg.bus) in weight:
            weight[int(sg.bus)] += abs(float(sg.p_mw))
    order = list(nx.dfs_postorder_nodes(tree, root))
    children = {b: list(tree.successors(b)) for b in tree_nodes}

    def cut(threshold: float, split: bool) -> tuple[list[int], float]:
        """The subtrees cut at ``threshold`` (``split``: also at the busbar) and the
        largest part's weight."""
        acc: dict[int, float] = {}
        roots: list[int] = []
        largest = 0.0
        for b in order:
            w = weight[b] + sum(acc[c] for c in children[b])
            if b not in at_trafo and w >= threshold:
                roots.append(b)
                largest = max(largest, w)
                w = 0.0
            acc[b] = w
        # the busbars cannot be cut: while what is left there reaches the threshold, its
        # heaviest uncut feeder becomes a part of its own
        left = acc[root]
        for c in [] if not split else sorted((c for c in children[root] if c not in at_trafo and acc[c] > 0),
                        key=lambda c: (-acc[c], c)):  # fmt: skip
            if left < threshold:
                break
            roots.append(c)
            largest = max(largest, acc[c])
            left -= acc[c]
        return roots, max(largest, left)

    total = sum(weight.values())
    best: list[int] = []
    best_largest = math.inf
    for split in (False, True):
        for threshold in np.linspace(0.0, total, 1001)[1:]:  # the first of the best: fixed
            roots, largest = cut(float(threshold), split)
            if len(roots) == n - 1 and largest < best_largest - 1e-12:
                best, best_largest = roots, largest
    if len(best) != n - 1:
        raise ConfigError([f"simbench.gers = {n} cannot be cut from the feeder into parts of "
                           f"about equal installed power: choose fewer"])  # fmt: skip
    cut_set = set(best)
    ger_bus = [root, *sorted(best, key=lambda b: nx.shortest_path_length(tree, root, b) * 10_000 + b)]
    index = {b: i for i, b in enumerate(ger_bus)}
    part: dict[int, int] = {}
    parent = [-1] * n
    for b in nx.dfs_preorder_nodes(tree, root):
        if b == root:
            part[b] = 0
            continue
        up = next(iter(tree.predecessors(b)))
        if b in cut_set:
            part[b] = index[b]
            parent[index[b]] = part[up]
        else:
            part[b] = part[up]
    return Layout(tuple(ger_bus), part, tuple(parent))


def _line_ends(net: Any, sw: Any) -> tuple[int, int]:
    ln = net.line.loc[sw.element]
    return int(ln.from_bus), int(ln.to_bus)


# ------------------------------------------------------------------ the scenario


def _kind(sgen: Any) -> str:
    prof = str(sgen.profile)
    if prof.startswith("PV") or str(sgen.type) == "lv_RES":
        return "pv"
    if prof.startswith("WP") or "Wind" in str(sgen.type):
        return "wind"
    return "other"


def part_profiles(grid: Grid, lay: Layout) -> dict[str, np.ndarray]:
    """Per GER, its part's load, PV, wind and other generation (kW, the year at 15 min),
    its subtree's export (generation - load), and the feeder's import at the grid port."""
    net = grid.tables
    n = len(lay.ger_bus)
    names = lay.names
    T = grid.load_p.shape[0]
    out: dict[str, np.ndarray] = {}
    own = np.zeros((n, T))
    for g in range(n):
        for kind in ("load", "pv", "wind", "other"):
            out[f"{names[g]}_{kind}"] = np.zeros(T)
    for j, (_, ld) in enumerate(net.load.iterrows()):
        gl = lay.part.get(int(ld.bus))
        if gl is not None:
            out[f"{names[gl]}_load"] += 1000.0 * grid.load_p[:, j]
    for j, (_, sg) in enumerate(net.sgen.iterrows()):
        gs = lay.part.get(int(sg.bus))
        if gs is not None:
            out[f"{names[gs]}_{_kind(sg)}"] += 1000.0 * grid.sgen_p[:, j]
    for g in range(n):
        own[g] = sum(out[f"{names[g]}_{k}"] for k in ("pv", "wind", "other")) - out[f"{names[g]}_load"]
    sub = own.copy()
    for g in sorted(range(n), key=lambda g: -_depth(lay, g)):  # leaves first
        if lay.parent[g] >= 0:
            sub[lay.parent[g]] += sub[g]
    for g in range(n):
        out[f"{names[g]}_export"] = sub[g]
    out["grid_import"] = -sub[0]
    return out


def _depth(lay: Layout, g: int) -> int:
    d = 0
    while lay.parent[g] >= 0:
        g = lay.parent[g]
        d += 1
    return d


def _hourly_max(x: np.ndarray) -> float:
    h = x[: x.size // 4 * 4].reshape(-1, 4).mean(axis=1)
    return float(np.max(np.abs(h)))


def _deviation_max(x: np.ndarray) -> float:
    y = x[: x.size // 4 * 4].reshape(-1, 4)
    return float(np.max(np.abs(y - y.mean(axis=1, keepdims=True))))


def build(settings: Settings) -> tuple[Layout, Path, dict[str, Any]]:
    """The layout, the Parquet table of the parts' profiles (cached), and the generated
    ``[[ger]]`` and ``[[edge]]`` tables with their ratings."""
    import pandas as pd

    grid = load_grid(settings.code)
    lay = layout(grid.tables, settings.gers)
    folder = cache_dir() / f"simbench-{settings.code}-{_simbench_version()}"
    key = hashlib.sha256("-".join(map(str, lay.ger_bus)).encode()).hexdigest()[:12]
    table = folder / f"parts-{settings.gers}-{key}.parquet"
    meta = folder / f"parts-{settings.gers}-{key}.json"
    prof: dict[str, np.ndarray] | None = None
    try:
        if json.loads(meta.read_text()).get("ger_bus") == list(lay.ger_bus) and table.exists():
            df = pd.read_parquet(table)
            prof = {str(c): df[c].to_numpy(dtype=float) for c in df.columns if c != "time"}
    except (OSError, ValueError):
        prof = None
    if prof is None:
        prof = part_profiles(grid, lay)
        df = pd.DataFrame({"time": pd.date_range(YEAR_START, periods=grid.load_p.shape[0],
                                                  freq="15min"), **prof})  # fmt: skip
        try:
            _atomic_write(table, lambda f: df.to_parquet(f))
            _atomic_write(meta, lambda f: f.write_text(json.dumps({"ger_bus": list(lay.ger_bus)})))
        except OSError:  # no cache: write it beside in a temporary folder for this run
            table = Path(tempfile.mkdtemp(prefix="ger-abm-simbench-")) / table.name
            df.to_parquet(table)
    names = lay.names
    gers: list[dict[str, Any]] = []

    def src(col: str, **kw: Any) -> dict[str, Any]:
        return {"file": str(table), "column": col, "unit": "kW", "start": settings.start, **kw}

    for g, name in enumerate(names):
        u = prof[f"{name}_pv"] + prof[f"{name}_wind"] + prof[f"{name}_other"] - prof[f"{name}_load"]
        p_bn = max(10.0, settings.buffer_share * _deviation_max(u))
        e_max = settings.buffer_hours * p_bn
        t: dict[str, Any] = {
            "name": name, "role": "master" if g == 0 else "slave",
            "p_bn_kw": round(p_bn, 3), "p_cn_kw": round(p_bn, 3),
            "e_max_kwh": round(e_max, 3), "e_min_kwh": round(0.1 * e_max, 3),
            "e_init_kwh": round(0.5 * e_max, 3), "e_bd_kwh": round(0.75 * e_max, 3),
        }  # fmt: skip
        for kind in ("load", "pv", "wind"):
            if np.any(prof[f"{name}_{kind}"] != 0):
                rating = float(np.max(np.abs(prof[f"{name}_{kind}"])))
                t[f"{kind}_profile"] = src(f"{name}_{kind}", rating_kw=max(rating, 1e-3))
        if np.any(prof[f"{name}_other"] != 0):
            t["u_profile"] = src(f"{name}_other")
        if not any(k in t for k in ("load_profile", "pv_profile", "wind_profile")):
            t["load_profile"] = src(f"{name}_load")  # an empty part: zeros, still typed
        if g == 0:
            t["grid_p_ref_kw"] = src("grid_import", resample="1h")
            t["grid_p_rn_kw"] = round(max(10.0, settings.port_margin * _hourly_max(prof["grid_import"])), 3)
        gers.append(t)
    edges: list[dict[str, Any]] = []
    for g in range(1, len(names)):
        a = names[lay.parent[g]]
        col = f"{names[g]}_export"
        edges.append({"a": a, "b": names[g], "p_ref_kw": src(col, resample="1h"),
                      "p_rn_kw": round(max(10.0, settings.port_margin * _hourly_max(prof[col])), 3)})  # fmt: skip
    return lay, table, {"ger": gers, "edge": edges}


def expand(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """``raw`` with the ``[[ger]]`` and ``[[edge]]`` tables of its ``[simbench]`` feeder;
    a one-line ConfigError when the extra is not installed or the table is bad."""
    p = Problems(source)
    settings = read_settings(p, raw.get("simbench"))
    read_power_flow(p, raw.get("power_flow", {}))
    for key in ("ger", "edge", "topology"):
        if key in raw:
            p.add(key, "<tables>", "is made from [simbench]'s feeder; leave it out")
    p.raise_if_any()
    assert settings is not None
    try:
        require()
    except ConfigError as exc:
        raise ConfigError(exc.records, source) from None
    _, _, tables = build(settings)
    out = dict(raw)
    out.update(tables)
    return out
