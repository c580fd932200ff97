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


# ------------------------------------------------------------ the run's events


def _text_logs(path: Path) -> dict[str, list[tuple[int, str, str]]]:
    """Every TextLog row of a recording: ``{entity: [(t_ms, level, text), ...]}``."""
    import rerun.chunk as rc

    out: dict[str, list[tuple[int, str, str]]] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        b = chunk.to_record_batch()
        if "TextLog:text" not in b.schema.names:
            continue
        t = b.column("sim_time").to_numpy().astype("timedelta64[ms]").astype(np.int64)
        lv = b.column("TextLog:level").to_pylist() if "TextLog:level" in b.schema.names \
            else [None] * b.num_rows  # fmt: skip
        rows = out.setdefault(chunk.entity_path, [])
        for ti, level, text in zip(t, lv, b.column("TextLog:text").to_pylist(), strict=True):
            rows.append((int(ti), level[0] if level else "", text[0]))
    return out


def _with_events(res):  # type: ignore[no-untyped-def]
    """``res`` with a fault of G1 (and the response), a protection episode of G2, a link
    flap and an invariant violation, out of time order."""
    a, b = res.names[res.edges[0][0]], res.names[res.edges[0][1]]
    ev = (
        {"t_ms": 900_000, "end_ms": 960_000, "kind": "protection", "ger": "G2", "edge": None,
         "fault": None, "text": "B-layer limited P_B at E_max"},
        {"t_ms": 400_000, "end_ms": 700_000, "kind": "fault", "ger": "G1", "edge": None,
         "fault": 0, "text": "G1 offline"},
        {"t_ms": 400_000, "end_ms": None, "kind": "response", "ger": "G1", "edge": None,
         "fault": 0, "text": "set-points held"},
        {"t_ms": 500_000, "end_ms": 520_000, "kind": "fault", "ger": None, "edge": f"{a}-{b}",
         "fault": 1, "text": "link down"},
        {"t_ms": 1_000_000, "end_ms": None, "kind": "invariant", "ger": None, "edge": None,
         "fault": None, "text": "energy residual 0.2 kWh"},
        {"t_ms": 1_500_000, "end_ms": None, "kind": "protection", "ger": "G2", "edge": None,
         "fault": None, "text": "B-layer limited P_B at P_BN"},
    )  # fmt: skip
    return dataclasses.replace(res, event_log=ev), f"{a}-{b}"


def test_events_are_text_logs_on_the_timeline(tmp_path: Path) -> None:
    res, link = _with_events(_small_run())
    logs = _text_logs(write_recording(res, tmp_path / "ev.rrd"))
    assert logs["/network/events"] == [
        (400_000, "WARN", "G1: G1 offline (until 700.000 s)"),
        (400_000, "INFO", "G1: set-points held"),
        (500_000, "WARN", f"link {link}: link down (until 520.000 s)"),
        (900_000, "INFO", "G2: B-layer limited P_B at E_max (until 960.000 s)"),
        (1_000_000, "WARN", "network: energy residual 0.2 kWh"),
        (1_500_000, "INFO", "G2: B-layer limited P_B at P_BN"),
    ]
    assert logs["/ger/G1/events"] == [(400_000, "WARN", "G1 offline (until 700.000 s)"),
                                      (400_000, "INFO", "set-points held")]  # fmt: skip
    assert logs["/ger/G2/events"] == [(900_000, "INFO", "B-layer limited P_B at E_max (until "
                                       "960.000 s)"),
                                      (1_500_000, "INFO", "B-layer limited P_B at P_BN")]  # fmt: skip
    assert not {"/ger/G0/events", "/ger/G3/events"} & set(logs)
    # Without events: no event log, no marker series, the same tabs.
    plain = write_recording(_small_run(), tmp_path / "plain.rrd")
    assert not [p for p in _text_logs(plain) if p.endswith("/events")]
    assert not [p for p in read_scalars(plain) if "event" in p or "fault" in p]


def test_events_are_marked_in_the_time_series(tmp_path: Path) -> None:
    res, link = _with_events(_small_run())
    data = read_scalars(write_recording(res, tmp_path / "ev.rrd"))
    end_s = res.sim_ms / 1000
    # 1 while a fault or protection episode of the GER is open (open at the end: to the end).
    t, v = data["/ger/G1/fault_active"]
    np.testing.assert_array_equal(t, [0, 400, 700, end_s])
    np.testing.assert_array_equal(v, [0, 1, 0, 0])
    t, v = data["/ger/G2/fault_active"]
    np.testing.assert_array_equal(t, [0, 900, 960, 1500, end_s])
    np.testing.assert_array_equal(v, [0, 1, 0, 1, 1])
    t, v = data[f"/network/fault_active/{link}"]
    np.testing.assert_array_equal(t, [0, 500, 520, end_s])
    np.testing.assert_array_equal(v, [0, 1, 0, 0])
    t, v = data["/network/faults_open"]
    np.testing.assert_array_equal(t, [0, 400, 500, 520, 700, 900, 960, 1500, end_s])
    np.testing.assert_array_equal(v, [0, 1, 2, 1, 0, 1, 0, 1, 1])
    assert "/ger/G0/fault_active" not in data and "/ger/G3/fault_active" not in data
    # Each event a marker on its GER's SOC line, by kind.
    soc_t, soc = data["/ger/G2/soc"]
    t, v = data["/ger/G2/soc_events/protection"]
    np.testing.assert_array_equal(t, [900, 1500])
    np.testing.assert_allclose(v, np.interp(t, soc_t, soc))
    for kind in ("fault", "response"):
        t, v = data[f"/ger/G1/soc_events/{kind}"]
        np.testing.assert_array_equal(t, [400])
        np.testing.assert_allclose(v, np.interp(t, *data["/ger/G1/soc"]))
    assert not [p for p in data if p.startswith("/ger/G2/soc_events/") and "protection" not in p]


def test_the_events_tab_and_the_logs_beside_their_ger(tmp_path: Path) -> None:
    import rerun.blueprint as rrb

    from ger_abm.io.recording import PER_GER_MAX, blueprint, focus_gers

    def origins(c: object) -> set[str]:
        return {str(v.origin) for v in _views(c) if isinstance(v, rrb.TextLogView)}

    base = _small_run()
    focus = base.names[focus_gers(base)[0]]
    res, _ = _with_events(base)
    trip = {"t_ms": 60_000, "end_ms": None, "kind": "trip", "ger": focus, "edge": None,
            "fault": None, "text": "u_bus left its band"}  # fmt: skip
    res = dataclasses.replace(res, event_log=(*res.event_log, trip))
    tabs = blueprint(res).root_container.contents
    assert [c.name for c in tabs] == ["Overview", "Energy", "Powers", "Messages", "Network",
                                      "Events"]  # fmt: skip
    assert [c.name for c in blueprint(base).root_container.contents][-1] == "Network"
    events = tabs[-1]
    assert origins(events) == {"/network/events"} | {f"/ger/{n}/events"
                                                     for n in ("G1", "G2", focus)}  # fmt: skip
    series = [v for v in _views(events) if isinstance(v, rrb.TimeSeriesView)]
    exprs = {str(e) for v in series
             for e in ([v.contents] if isinstance(v.contents, str) else v.contents)}  # fmt: skip
    assert {"/ger/G1/fault_active", "/ger/G2/fault_active", "/ger/G2/soc_events/**"} <= exprs
    assert f"/ger/{focus}/events" in origins(tabs[1])  # beside its E_B panel in Energy
    assert blueprint(res, active="Events").root_container.active_tab == 5
    # A large network: the network's log and the count of episodes open, no GER's view.
    big = simulate(random_scenario(4, n=PER_GER_MAX + 8, p_edge=0.15, duration_ms=540_000))
    big = dataclasses.replace(big, event_log=res.event_log)
    tabs = blueprint(big).root_container.contents
    assert not [o for t in tabs for o in origins(t) if o.startswith("/ger/")]
    views = _views(tabs[-1])
    assert origins(tabs[-1]) == {"/network/events"} and len(views) == 2
    logs = _text_logs(write_recording(big, tmp_path / "big.rrd"))
    assert len(logs["/network/events"]) == len(big.event_log)


def _random_log(seed: int, n: int, count: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    src = rng.integers(0, n, count)
    dst = (src + rng.integers(1, n, count)) % n
    delay = rng.integers(0, 90, count)
    status = rng.choice(np.array(["delivered", "lost", "down", "in_flight"]), count,
                        p=[0.85, 0.07, 0.04, 0.04])  # fmt: skip
    delay[status != "delivered"] = -1
    return {"kind": rng.choice(np.array(["pc", "offer", "accept", "plan"]), count),
            "src": src, "dst": dst, "sent_ms": np.sort(rng.integers(0, 3_600_000, count)),
            "delay_ms": delay, "status": status}  # fmt: skip


def _calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """What the recording's scalar series would send, captured (no recording stream)."""
    import ger_abm.io.recording as R

    calls: list[tuple[str, np.ndarray, np.ndarray]] = []
    monkeypatch.setattr(R, "_series", lambda rec, path, t, v: calls.append((path, t, v)))
    monkeypatch.setattr(R, "_style", lambda *a, **k: None)
    monkeypatch.setattr(R.rr, "log", lambda *a, **k: None)
    return calls


def _old_delay_and_loss(names, edges, log, end_s):  # type: ignore[no-untyped-def]
    """The per-link masks the grouping replaced (links x messages), as they were."""
    out = []
    ok = log["delay_ms"] >= 0
    lo, hi = np.minimum(log["src"], log["dst"]), np.maximum(log["src"], log["dst"])
    arrive = log["sent_ms"] + log["delay_ms"]
    for a, b in edges:
        mine = ok & (lo == min(a, b)) & (hi == max(a, b))
        if mine.any():
            order = np.argsort(arrive[mine], kind="stable")
            out.append((f"network/delay/{names[a]}-{names[b]}", arrive[mine][order] / 1000.0,
                        log["delay_ms"][mine][order].astype(float)))  # fmt: skip
    if ok.any():
        order = np.argsort(arrive[ok], kind="stable")
        out.append(("network/delay_all", arrive[ok][order] / 1000.0,
                    log["delay_ms"][ok][order].astype(float)))  # fmt: skip
    bad = (log["delay_ms"] < 0) & (log["status"] != "in_flight")
    for path, mine in [(f"network/lost/{names[a]}-{names[b]}",
                        bad & (lo == min(a, b)) & (hi == max(a, b))) for a, b in edges] + [
                       ("network/lost/all", bad)]:  # fmt: skip
        if not mine.any() and path != "network/lost/all":
            continue
        t = np.sort(log["sent_ms"][mine], kind="stable") / 1000.0
        c = np.arange(t.size + 2, dtype=float)
        c[-1] = t.size
        out.append((path, np.concatenate([[0.0], t, [max(end_s, t[-1] if t.size else 0.0)]]), c))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_links_delay_and_loss_series_are_those_of_a_mask_per_link(
        seed: int, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    import ger_abm.io.recording as R

    n = 30
    names = tuple(f"G{i}" for i in range(n))
    edges = (*((i, (i + 1) % n) for i in range(n)), (3, 17), (20, 4), (9, 0))
    log = _random_log(seed, n, 5_000)
    log["dst"] = np.where(np.arange(5_000) % 7 == 0, (log["src"] + 13) % n, log["dst"])
    calls = _calls(monkeypatch)
    R._delay_series(None, names, edges, log)  # type: ignore[arg-type]
    R._loss_series(None, names, edges, log, 3_600.0)  # type: ignore[arg-type]
    want = _old_delay_and_loss(names, edges, log, 3_600.0)
    assert [c[0] for c in calls] == [w[0] for w in want]
    for (_, t, v), (_, wt, wv) in zip(calls, want, strict=True):
        assert np.array_equal(t, wt) and np.array_equal(v, wv)


def test_the_links_loss_series_hold_no_mask_per_link(monkeypatch: pytest.MonkeyPatch) -> None:
    """2,000 links and 200,000 messages: a mask per link would be 400 MB at once."""
    import tracemalloc

    import ger_abm.io.recording as R

    n = 2_000
    names = tuple(f"G{i}" for i in range(n))
    edges = tuple((i, (i + 1) % n) for i in range(n))
    log = _random_log(3, n, 200_000)
    log["dst"] = (log["src"] + 1) % n  # every message on a ring link
    _calls(monkeypatch)
    tracemalloc.start()
    R._loss_series(None, names, edges, log, 3_600.0)  # type: ignore[arg-type]
    R._delay_series(None, names, edges, log)  # type: ignore[arg-type]
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 40e6, peak


def test_the_message_lines_are_those_row_by_row() -> None:
    from ger_abm.io.recording import message_lines

    log = _random_log(4, 12, 3_000)
    names = tuple(f"DER{i}" for i in range(12))
    why = {"lost": "lost", "down": "dropped: link down", "in_flight": "in flight at the end"}
    order = np.argsort(log["sent_ms"], kind="stable")
    want = [f"{log['sent_ms'][j] / 1000:.3f} s  "
            f"{log['kind'][j]} {names[log['src'][j]]} -> {names[log['dst'][j]]}: "
            + (f"delay {log['delay_ms'][j]} ms" if log["delay_ms"][j] >= 0
               else why.get(str(log["status"][j]), "lost"))
            for j in order]  # fmt: skip
    assert message_lines(log, names, order) == want
    assert message_lines(log, names, order[:0]) == []


def test_messages_in_flight_give_up_exactly_where_they_would_take_too_many_points(
        monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    import ger_abm.io.recording as R

    drawn: list[int] = []

    class Columns:
        def partition(self, counts: np.ndarray) -> Columns:
            drawn.append(int(np.sum(counts)))
            return self

    monkeypatch.setattr(R.rr.Points2D, "columns", staticmethod(lambda **k: Columns()))
    monkeypatch.setattr(R.rr, "send_columns", lambda *a, **k: None)
    log = _random_log(5, 6, 400)
    log["sent_ms"] = log["sent_ms"] // 60  # a minute's messages, some in flight at its end
    xy = np.random.default_rng(0).random((6, 2))
    monkeypatch.setattr(R, "MAX_FLIGHT_POINTS", 10**9)
    assert R._messages_in_flight(None, log, xy, 60_000)  # type: ignore[arg-type]
    total = drawn.pop()
    assert total > 400  # more points than messages: the early checks are not the only ones
    for limit in (10, 399, 400, total // 2, total - 1, total, total + 1):
        monkeypatch.setattr(R, "MAX_FLIGHT_POINTS", limit)
        assert R._messages_in_flight(None, log, xy, 60_000) == (total <= limit), limit  # type: ignore[arg-type]


def test_the_message_log_goes_in_chunks_every_line_once_in_order(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    import ger_abm.io.recording as R

    res = _small_run()
    log = res.message_log
    assert log is not None and log["kind"].size > 3 * 7
    monkeypatch.setattr(R, "TEXT_CHUNK", 7)
    rows = _text_logs(write_recording(res, tmp_path / "r.rrd"))["/network/messages"]
    order = np.argsort(log["sent_ms"], kind="stable")
    assert sorted(text for _, _, text in rows) == sorted(R.message_lines(log, res.names, order))
    # (each at its send time: read back from seconds, to the ms below at worst)
    got = np.sort([t for t, _, _ in rows])
    assert np.all((np.sort(log["sent_ms"]) - got >= 0) & (np.sort(log["sent_ms"]) - got <= 1))
