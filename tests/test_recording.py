"""A recording of a short run, read back: paths, values, a monotone timeline."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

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
            col = next(c for c in batch.schema.names if c.endswith("Scalars:scalars"))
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
