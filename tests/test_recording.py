"""A recording of a short run, read back: paths, values, a monotone timeline."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ger_abm.engine import simulate
from ger_abm.io.recording import read_scalars, write_recording
from tests.engine_helpers import random_scenario


def test_recording_round_trip(tmp_path: Path) -> None:
    res = simulate(random_scenario(2, n=4, loss=0.1, duration_ms=1_800_000))
    path = write_recording(res, tmp_path / "run.rrd")
    assert path is not None and path.stat().st_size > 0
    data = read_scalars(path)
    names = res.names
    expected = {
        "soc": (res.e_b_kwh - res.e_min_kwh) / (res.e_max_kwh - res.e_min_kwh),  # type: ignore[operator]
        "e_b": res.e_b_kwh, "me_ref": res.me_ref_kwh, "e_ref": res.e_ref_kwh, "p_b": res.p_b_kw, "mp_c": res.mp_c_kw,
        "p_c": res.p_c_kw, "de_ref": res.delta_e_ref_kwh, "m_a": res.m_a, "dp": res.dp_kw,
    }  # fmt: skip
    for i, n in enumerate(names):
        for q, arr in expected.items():
            t, v = data[f"/ger/{n}/{q}"]
            assert arr is not None
            np.testing.assert_array_equal(v, arr[:, i], err_msg=f"{n}/{q}")
            assert np.all(np.diff(t) > 0), f"{n}/{q} timeline not monotone"
    for k, (a, b) in enumerate(res.edges):
        _, v = data[f"/ger/{names[a]}/r/{names[b]}/p"]
        np.testing.assert_array_equal(v, res.edge_kw[:, k])
        _, v = data[f"/ger/{names[b]}/r/{names[a]}/p"]
        np.testing.assert_array_equal(v, -res.edge_kw[:, k])
    _, v = data[f"/ger/{names[0]}/r/grid/p"]
    np.testing.assert_array_equal(v, res.ext_kw[:, 0])  # type: ignore[index]
    t, _ = data[f"/ger/{names[0]}/e_b"]
    np.testing.assert_allclose(t, res.t_ms / 1000 + 180)


def test_graph_and_messages_are_recorded(tmp_path: Path) -> None:
    import rerun.chunk as rc

    sc = random_scenario(5, n=3, loss=0.2, duration_ms=540_000)
    # every edge from its higher index to its lower: the links are named (b, a)
    sc = dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, a=e.b, b=e.a)
                                             for e in sc.edges))  # fmt: skip
    res = simulate(sc)
    assert all(a > b for a, b in res.edges)
    path = write_recording(res, tmp_path / "m.rrd")
    found: dict[str, list[str]] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        found[chunk.entity_path] = chunk.to_record_batch().schema.names
    assert any("GraphNodes:node_ids" in c for c in found.get("/network/graph", []))
    assert any("GraphEdges:edges" in c for c in found.get("/network/graph", []))
    texts = []
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path == "/network/messages":
            texts += [x[0] for x in chunk.to_record_batch().column("TextLog:text").to_pylist()]
    assert len(texts) == res.messages["sent"]
    assert any("lost" in x for x in texts) and any("delay" in x for x in texts)
    # One-way delays per link, at arrival: one scalar per delivered message.
    delays: dict[str, int] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/network/delay/"):
            batch = chunk.to_record_batch()
            col = next((c for c in batch.schema.names if c.endswith("Scalars:scalars")), None)
            if col is None:  # the series' style (static)
                continue
            delays[chunk.entity_path] = delays.get(chunk.entity_path, 0) + batch.num_rows
            assert all(v[0] >= 20 for v in batch.column(col).to_pylist())  # latency 20 ms
    names = res.names
    assert set(delays) == {f"/network/delay/{names[a]}-{names[b]}" for a, b in res.edges}
    assert sum(delays.values()) == res.messages["delivered"]
    assert res.network is not None  # the summary names the links the same way
    assert list(res.network["delay_ms_per_link"]) == [f"{names[a]}-{names[b]}"
                                                      for a, b in res.edges]  # fmt: skip


def test_viewer_url_and_a_closed_port() -> None:
    import socket
    import time

    import pytest

    from ger_abm.io.recording import ViewerUnavailable, parse_viewer_url, reach_viewer

    assert parse_viewer_url("rerun+http://127.0.0.1:9877/proxy") == ("127.0.0.1", 9877)
    assert parse_viewer_url("rerun+http://localhost/proxy") == ("localhost", 9876)
    for bad in ("localhost:9876", "http://127.0.0.1:9876/proxy", "rerun+http://h:99999/proxy",
                "rerun+http://127.0.0.1:9876/"):  # fmt: skip
        with pytest.raises(ValueError):
            parse_viewer_url(bad)
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    t0 = time.monotonic()
    with pytest.raises(ViewerUnavailable, match=f"127.0.0.1:{port}"):
        reach_viewer(f"rerun+http://127.0.0.1:{port}/proxy")
    assert time.monotonic() - t0 < 5  # refused at once, not retried


# ------------------------------------------------------------ the layout a researcher opens


def _views(container: object) -> list[object]:
    """Every view of a blueprint container, depth first."""
    import rerun.blueprint as rrb

    out: list[object] = []
    for c in getattr(container, "contents", ()):
        out.extend(_views(c) if isinstance(c, rrb.Container) else [c])
    return out


def _unbounded(time_range: object) -> bool:
    """A rerun TimeRange (arrow struct of two boundaries) open at both ends."""
    infinite = 3  # the boundary union's type code of "Infinite"
    return all(time_range.field(end).type_codes.to_pylist() == [infinite]  # type: ignore[attr-defined]
               for end in ("start", "end"))  # fmt: skip


def _small_run(n: int = 4, loss: float = 0.1, seed: int = 2):  # type: ignore[no-untyped-def]
    return simulate(random_scenario(seed, n=n, loss=loss, duration_ms=1_800_000))


def test_blueprint_opens_on_the_whole_run_at_its_end() -> None:
    import rerun.blueprint as rrb

    from ger_abm.io.recording import PLAY_S, TIMELINE, blueprint

    res = _small_run()
    bp = blueprint(res)
    tabs = bp.root_container
    assert isinstance(tabs, rrb.Tabs)
    assert [c.name for c in tabs.contents] == ["Overview", "Energy", "Powers", "Messages", "Network"]
    assert tabs.active_tab == 0
    assert blueprint(res, active="Network").root_container.active_tab == 4
    series = [v for v in _views(tabs) if isinstance(v, rrb.TimeSeriesView)]
    assert len(series) >= 12
    for v in series:
        assert _unbounded(v.properties["TimeAxis"].view_range.as_arrow_array()), v.name
        ranges = v.properties["VisibleTimeRanges"].ranges.as_arrow_array()
        assert ranges.field("timeline").to_pylist() == [TIMELINE], v.name
        assert _unbounded(ranges.field("range")), v.name
    panel = bp.time_panel
    assert panel is not None and str(panel.timeline) == TIMELINE
    assert str(panel.play_state).lower().endswith("following")  # the cursor at the end
    assert float(panel.playback_speed) == pytest.approx(res.sim_ms / 1000 / PLAY_S)


def test_aggregates_and_the_large_network_default() -> None:
    import rerun.blueprint as rrb

    from ger_abm.io.recording import FOCUS, PER_GER_MAX, blueprint, focus_gers, read_scalars
    from ger_abm.io.recording import write_recording as wr

    res = simulate(random_scenario(4, n=PER_GER_MAX + 8, p_edge=0.15, duration_ms=540_000))
    tmp = Path(__import__("tempfile").mkdtemp())
    data = read_scalars(wr(res, tmp / "big.rrd"))
    soc = (res.e_b_kwh - res.e_min_kwh) / (res.e_max_kwh - res.e_min_kwh)  # type: ignore[operator]
    for q, x in (("soc", soc), ("de_ref", res.delta_e_ref_kwh), ("p_b", res.p_b_kw)):
        for a, f in (("min", np.min), ("mean", np.mean), ("max", np.max)):
            t, v = data[f"/network/{q}/{a}"]
            np.testing.assert_allclose(v, f(x, axis=1), err_msg=f"{q}/{a}")
            np.testing.assert_allclose(t, res.t_ms / 1000 + 180)
    # The default views name the network's aggregates and at most FOCUS GERs, never all.
    focus = {res.names[i] for i in focus_gers(res)}
    assert len(focus) == FOCUS
    for v in _views(blueprint(res).root_container):
        if not isinstance(v, rrb.TimeSeriesView):
            continue
        exprs = v.contents.query.as_arrow_array().to_pylist() if hasattr(v.contents, "query") \
            else ([v.contents] if isinstance(v.contents, str) else list(v.contents))  # fmt: skip
        gers = {e.split("/")[2] for e in map(str, exprs) if e.startswith("/ger/")}
        assert gers <= focus, (v.name, gers)


def test_u_bus_aggregates_and_band() -> None:
    from ger_abm.io.recording import read_scalars
    from ger_abm.io.recording import write_recording as wr

    res = _small_run(n=3, loss=0.0)
    s = np.arange(1, 11, dtype=np.int64) * 1000
    rng = np.random.default_rng(0)
    end_v = 600 + rng.normal(0, 1, (s.size, 3))
    u = {"t_ms": s, "min_v": end_v - 2, "max_v": end_v + 3, "end_v": end_v, "u_rated_v": 600.0,
         "trace_t_ms": np.arange(3000, 3005, dtype=np.int64) + 1,
         "trace_v": 600 + rng.normal(0, 1, (5, 3)), "trace_p_b_kw": np.zeros((5, 3))}  # fmt: skip
    res = dataclasses.replace(res, u_bus=u)
    data = read_scalars(wr(res, Path(__import__("tempfile").mkdtemp()) / "u.rrd"))
    t, v = data["/network/u_bus/max"]
    per_s = np.isin(np.round(t * 1000).astype(int), s)
    np.testing.assert_allclose(v[per_s], (end_v + 3).max(axis=1))
    np.testing.assert_allclose(v[~per_s], u["trace_v"].max(axis=1))  # type: ignore[union-attr]
    _, lo = data["/network/u_bus/min"]
    np.testing.assert_allclose(lo[per_s], (end_v - 2).min(axis=1))
    for name, k in (("band_lo", 0.99), ("band_hi", 1.01)):
        t, v = data[f"/network/u_bus/{name}"]
        np.testing.assert_allclose(v, 600 * k)
        assert t[0] == 0 and t[-1] >= 10  # across the whole run


def test_network_picture_and_messages_in_flight(tmp_path: Path) -> None:
    import rerun.chunk as rc

    from ger_abm.io.recording import MAP_SCALE, node_positions
    from ger_abm.io.recording import write_recording as wr

    res = _small_run(n=5, loss=0.3, seed=7)
    log = res.message_log
    assert log is not None and (log["delay_ms"] < 0).any() and (log["delay_ms"] >= 0).any()
    xy = node_positions(len(res.names), res.edges)
    np.testing.assert_array_equal(xy, node_positions(len(res.names), res.edges))  # fixed
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy))
    assert d.min() > 0.2 and np.abs(xy).max() == pytest.approx(1.0)
    rows: dict[str, list] = {}
    for chunk in rc.RrdReader(str(wr(res, tmp_path / "n.rrd"))).stream():
        if chunk.entity_path.startswith("/network/map/"):
            b = chunk.to_record_batch()
            if "sim_time" in b.schema.names:
                rows.setdefault(chunk.entity_path, []).append(b.to_pydict())
    assert {"/network/map/nodes", "/network/map/links", "/network/map/messages"} <= set(rows)
    # At each logged time, each drawn message lies on the segment of a link of the network.
    msgs = rows["/network/map/messages"]
    t_ms = np.concatenate([np.array(r["sim_time"], dtype="timedelta64[ns]").astype(np.int64)
                           for r in msgs]) // 1_000_000  # fmt: skip
    pos = [p for r in msgs for p in r["Points2D:positions"]]
    col = [c for r in msgs for c in r["Points2D:colors"]]
    p = xy * np.array([1.0, -1.0]) * MAP_SCALE
    segs = [(p[i], p[j]) for i, j in res.edges]
    red = 0
    for t, pts, cs in zip(t_ms, pos, col, strict=True):
        flying = ((log["sent_ms"] <= t) & (t < log["sent_ms"] + log["delay_ms"])).sum()
        lost = ((log["delay_ms"] < 0) & (log["sent_ms"] <= t)
                & (t < log["sent_ms"] + 1000)).sum()  # fmt: skip
        assert len(pts or []) == flying + lost, t
        if not pts:
            continue
        q = np.array(pts)[:, None]  # (k, 1, 2) against every link (1, m, 2)
        a, b = np.array([s[0] for s in segs])[None], np.array([s[1] for s in segs])[None]
        ab, aq = b - a, q - a
        off = np.abs(ab[..., 0] * aq[..., 1] - ab[..., 1] * aq[..., 0]) / np.linalg.norm(ab, axis=2)
        along = (aq * ab).sum(axis=2) / (ab * ab).sum(axis=2)
        assert np.all(((off < 1e-2) & (along > -1e-5) & (along < 1 + 1e-5)).any(axis=1)), t
        red += sum(c == 0xFF2828FF for c in cs)
    assert red > 0  # lost ones marked
    # While messages are on their way they move from the sender towards the receiver.
    assert len({tuple(np.round(q, 3)) for pts in pos for q in (pts or [])}) > 4 * len(res.edges)


def test_the_scenario_s_map_places_the_gers_in_the_picture_and_the_figure(tmp_path: Path) -> None:
    """GERs with ``position`` are drawn where the scenario puts them (centred and scaled),
    in the recording's graph and in the topology figure; without, the seeded layout."""
    import dataclasses

    import rerun.chunk as rc

    from ger_abm.io.recording import MAP_SCALE, fit_positions, node_positions
    from ger_abm.io.recording import write_recording as wr

    sc = random_scenario(3, n=5, duration_ms=900_000)
    where = [(10.0 * i, 100.0 - 7.0 * i * i) for i in range(5)]
    placed = dataclasses.replace(
        sc, gers=tuple(dataclasses.replace(g, position=p) for g, p in zip(sc.gers, where, strict=True))
    )
    res = simulate(placed)
    np.testing.assert_array_equal(res.positions, np.array(where))
    assert simulate(sc).positions is None

    def graph_xy(rrd: Path) -> np.ndarray:
        for chunk in rc.RrdReader(str(rrd)).stream():
            if chunk.entity_path == "/network/graph":
                b = chunk.to_record_batch().to_pydict()
                if "GraphNodes:positions" in b:
                    return np.array(b["GraphNodes:positions"][0], dtype=float)
        raise AssertionError("no graph nodes")

    expect = fit_positions(np.array(where)) * np.array([MAP_SCALE, -MAP_SCALE])
    np.testing.assert_allclose(graph_xy(wr(res, tmp_path / "placed.rrd")), expect, rtol=1e-6)
    seeded = node_positions(5, res.edges) * np.array([MAP_SCALE, -MAP_SCALE])
    np.testing.assert_allclose(graph_xy(wr(simulate(sc), tmp_path / "seeded.rrd")), seeded,
                               rtol=1e-6)  # fmt: skip

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from viz.tracking import draw_topology

    fig, ax = plt.subplots()
    draw_topology(ax, res)
    (nodes,) = ax.collections  # the GERs, one scatter
    plt.close(fig)
    np.testing.assert_allclose(nodes.get_offsets(), fit_positions(np.array(where)))
