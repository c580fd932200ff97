"""The SimBench feeder and its power-flow check (ger_abm.io.simbench, ger_abm.io.power_flow).

The tests of the feeder need the data extra (``pip install "ger-abm[data]"``) and are
skipped with that reason without it; the one-line refusal without the extra runs always.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ger_abm.cli import main
from ger_abm.io import simbench

ROOT = Path(__file__).resolve().parents[1]
DAY = ROOT / "scenarios" / "simbench_day.toml"
WEEK = ROOT / "scenarios" / "simbench_week.toml"
needs_extra = pytest.mark.skipif(
    not simbench.available(), reason='needs the data extra: pip install "ger-abm[data]"'
)


def cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return code, out.getvalue(), err.getvalue()


def test_without_the_extra_one_line_names_it(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(simbench, "available", lambda: False)
    for args in (("validate", str(DAY)), ("run", str(DAY), "--out", str(tmp_path / "o"))):
        code, out, err = cli(*args)
        assert code == 2 and out == "", (code, out, err)
        assert err.splitlines() == [f'error: {DAY}: the SimBench feeder needs the data extra: '
                                    'pip install "ger-abm[data]"']  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_a_bad_simbench_table_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(DAY.read_text().replace("gers = 8", "gers = 1"))
    code, _, err = cli("validate", str(f))
    assert code == 2 and "simbench.gers = 1 must be an integer in [2, 40]" in err
    f.write_text(DAY.read_text() + '\n[[ger]]\nname = "X"\n')
    code, _, err = cli("validate", str(f))
    assert code == 2 and "ger = '<tables>' is made from [simbench]'s feeder" in err


@pytest.fixture(scope="module", autouse=True)
def own_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The tests' SimBench cache is their own (the user's is left alone)."""
    folder = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GER_ABM_CACHE", str(folder))
        simbench.load_grid.cache_clear()
        yield folder
        simbench.load_grid.cache_clear()


@pytest.fixture(scope="module")
def grid(own_cache: Path) -> simbench.Grid:
    if not simbench.available():
        pytest.skip('needs the data extra: pip install "ger-abm[data]"')
    return simbench.load_grid(simbench.DEFAULT_CODE)


@needs_extra
def test_the_cached_grid_is_simbenchs(grid: simbench.Grid, own_cache: Path) -> None:
    """The second load reads the cache (the pickled net, the Parquet profiles): the same."""
    again = simbench.load_grid.__wrapped__(simbench.DEFAULT_CODE)
    assert any(own_cache.rglob("net.pickle")) and any(own_cache.rglob("profiles.parquet"))
    for name in ("load_p", "load_q", "sgen_p"):
        assert np.array_equal(getattr(again, name), getattr(grid, name))
    assert again.load_p.shape == (35_136, 96) and again.sgen_p.shape == (35_136, 102)
    assert again.net.bus.equals(grid.net.bus) and again.net.line.equals(grid.net.line)


@needs_extra
def test_the_layout_rule(grid: simbench.Grid) -> None:
    """N connected parts, every MV bus in one, the master at the transformers' busbars,
    each part hanging from its parent along the feeder, of about equal installed power."""
    import networkx as nx

    net = grid.net
    lay = simbench.layout(net, 8)
    assert len(lay.ger_bus) == 8 and lay.ger_bus[0] == int(net.trafo.lv_bus.iloc[0])
    assert all(lay.part[int(b)] == 0 for b in net.trafo.lv_bus)
    mv = set(int(b) for b in net.bus.index[net.bus.vn_kv < 100])
    assert set(lay.part) == mv
    assert lay.parent[0] == -1 and all(0 <= lay.parent[g] < 8 for g in range(1, 8))
    closed = net.line.index.difference(net.switch.element[(net.switch.et == "l") & ~net.switch.closed])
    g = nx.Graph()
    g.add_edges_from(zip(net.line.from_bus[closed], net.line.to_bus[closed], strict=True))
    g.add_edge(2, 3)  # the busbars' coupler
    weight = np.zeros(8)
    for part in range(8):
        buses = [b for b, p in lay.part.items() if p == part]
        assert nx.is_connected(g.subgraph(buses)), part
        weight[part] = net.load.p_mw[net.load.bus.isin(buses)].sum() + \
            net.sgen.p_mw[net.sgen.bus.isin(buses)].sum()  # fmt: skip
        if part:  # the part's root hangs from a bus of its parent's part
            up = [n for n in g.neighbors(lay.ger_bus[part]) if lay.part[n] != part]
            assert [lay.part[n] for n in up] == [lay.parent[part]]
    # as equal as the rule makes them (the largest part 10.8 MW, the mean 5.4 MW); the
    # bottom-up cut alone left the busbar 17 MW
    assert weight.max() < 2.1 * weight.mean() and weight.min() > 0
    assert simbench.layout(net, 8) == lay  # the same every time


@needs_extra
def test_part_profiles_add_up_to_the_feeder(grid: simbench.Grid) -> None:
    lay = simbench.layout(grid.net, 5)
    prof = simbench.part_profiles(grid, lay)
    names = lay.names
    load = sum(prof[f"{n}_load"] for n in names)
    gen = sum(prof[f"{n}_{k}"] for n in names for k in ("pv", "wind", "other"))
    mv_load = grid.net.load.bus.isin(list(lay.part)).to_numpy()
    mv_sgen = grid.net.sgen.bus.isin(list(lay.part)).to_numpy()
    assert np.allclose(load, 1000 * grid.load_p[:, mv_load].sum(axis=1))
    assert np.allclose(gen, 1000 * grid.sgen_p[:, mv_sgen].sum(axis=1))
    assert np.allclose(prof["grid_import"], load - gen)  # the master's subtree is the feeder
    night = slice(0, 8)  # 1 January, 00:00-02:00: no PV
    assert all(np.all(prof[f"{n}_pv"][night] == 0) for n in names)


@needs_extra
def test_ports_that_carry_the_parts_net_power_give_simbenchs_own_power_flow(grid: simbench.Grid) -> None:
    """A run whose every GER's ports exchange its part's net SimBench power: the check
    must see SimBench's grid as it is, step by step (the injections' bookkeeping)."""
    import copy

    import pandapower as pp

    from ger_abm.io import power_flow

    raw = {"simbench": {"gers": 6, "start": "2016-03-01 12:00"}}
    lay = simbench.layout(grid.net, 6)
    prof = simbench.part_profiles(grid, lay)
    k0 = 60 * 96 + 48
    steps = 3
    edges = tuple((lay.parent[g], g) for g in range(1, 6))
    rows = np.repeat(np.arange(k0, k0 + steps), 5)  # five 3-min intervals a step
    res = SimpleNamespace(
        names=tuple(lay.names), edges=edges, t_ms=np.arange(rows.size) * 180_000,
        edge_kw=np.stack([prof[f"{lay.names[b]}_export"][rows] for _, b in edges], axis=1),
        ext_kw=np.stack([prof["grid_import"][rows]] + [np.zeros(rows.size)] * 5, axis=1),
    )  # fmt: skip
    summary, arr = power_flow.check(raw, res)
    assert summary["steps"] == steps and summary["not_converged"] == 0
    net = copy.deepcopy(grid.net)
    mv = net.bus.index[net.bus.vn_kv < 100]
    for s in range(steps):
        net.load["p_mw"] = grid.load_p[k0 + s]
        net.load["q_mvar"] = grid.load_q[k0 + s]
        net.sgen["p_mw"] = grid.sgen_p[k0 + s]
        pp.runpp(net, numba=False, max_iteration=30)
        assert arr["vm_min_pu"][s] == pytest.approx(net.res_bus.vm_pu[mv].min(), abs=1e-6)
        assert arr["vm_max_pu"][s] == pytest.approx(net.res_bus.vm_pu[mv].max(), abs=1e-6)
        assert arr["worst_line_loading_pct"][s] == pytest.approx(net.res_line.loading_percent.max(), abs=1e-4)


@needs_extra
def test_the_day_runs_with_the_power_flow_in_its_summary(tmp_path: Path) -> None:
    """``ger-abm run scenarios/simbench_day.toml`` (two hours of it here: --until 2h)."""
    out = tmp_path / "day"
    code, stdout, err = cli("run", str(DAY), "--out", str(out), "--until", "2h", "--no-progress")
    assert code == 0, err
    assert "power flow at 8 steps of 15 min: MV bus voltages" in stdout
    s = json.loads((out / "summary.json").read_text())
    pf = s["power_flow"]
    assert pf["steps"] == 8 and pf["not_converged"] == 0
    per = pf["per_step"]
    assert per["t_start_min"] == list(range(0, 120, 15))
    assert all(0.9 < lo <= hi < 1.1 for lo, hi in zip(per["vm_min_pu"], per["vm_max_pu"], strict=True))
    assert pf["vm_min_pu"] == min(per["vm_min_pu"]) and pf["vm_max_pu"] == max(per["vm_max_pu"])
    assert pf["worst_line_loading_pct"] == max(per["worst_line_loading_pct"]) > 0
    ref = pf["reference"]  # the day solves SimBench's own grid beside it
    assert ref["not_converged"] == 0 and "without GERs (SimBench's own values)" in stdout
    assert abs(ref["vm_max_pu"] - pf["vm_max_pu"]) < 0.01 and ref["worst_line_loading_pct"] > 0
    assert (out / "fig_power_flow.png").stat().st_size > 10_000
    assert len((out / "power_flow.csv").read_text().splitlines()) == 9
    assert s["energy_residual_kwh"] < 1e-6


@needs_extra
def test_the_week_extends_the_day() -> None:
    from ger_abm.io.network_toml import load_network

    sc = load_network(WEEK)
    assert sc.duration_ms == 7 * 86_400_000 and len(sc.gers) == 8
    assert [g.role for g in sc.gers].count("master") == 1
    assert all(g.dp_source is not None for g in sc.gers)  # the forecast errors


@needs_extra
def test_the_power_flow_can_be_off(tmp_path: Path) -> None:
    f = tmp_path / "off.toml"
    f.write_text(f'[case]\nextends = "{DAY}"\n[power_flow]\nenabled = false\n')
    code, stdout, err = cli("run", str(f), "--out", str(tmp_path / "o"), "--until", "30min",
                            "--no-progress")  # fmt: skip
    assert code == 0, err
    assert "power_flow" not in json.loads((tmp_path / "o" / "summary.json").read_text())
    assert not (tmp_path / "o" / "power_flow.csv").exists() and "power flow" not in stdout
    f.write_text(f'[case]\nextends = "{DAY}"\n[power_flow]\nreference = "yes"\n')
    code, _, err = cli("validate", str(f))
    assert code == 2 and "power_flow.reference = 'yes' must be true or false" in err
