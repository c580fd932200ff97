"""The recorder: columns with reporters, one row per interval; a new column is one entry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.engine import GridModel
from ger_abm.engine.recorder import COLUMNS, Column, MessageLog, Recorder
from tests.engine_helpers import random_scenario


def test_a_user_column_is_recorded_without_touching_the_engine() -> None:
    soc = Column("soc", "ger", "1", "end", "state of charge at the interval's end",
                 lambda m, _: (m.fleet.e_b - m.fleet.e_min) / (m.fleet.e_max - m.fleet.e_min))  # fmt: skip
    sc = random_scenario(3, n=4, duration_ms=900_000)
    res = GridModel(sc, columns=(*COLUMNS, soc)).run()
    arrays = res.arrays()
    assert list(arrays)[: len(COLUMNS)] == [c.name for c in COLUMNS]
    e_min, e_max = res.e_min_kwh, res.e_max_kwh
    assert e_min is not None and e_max is not None
    np.testing.assert_array_equal(arrays["soc"], (res.e_b_kwh - e_min) / (e_max - e_min))
    assert arrays["soc"].shape == (5, 4)


def test_columns_are_described() -> None:
    names = [c.name for c in COLUMNS]
    assert len(set(names)) == len(names)
    for c in COLUMNS:
        assert c.per in ("ger", "edge", "interval") and c.at in ("start", "tracking", "end"), c
        assert c.unit and c.what, c


def test_rows_take_start_then_end_columns_and_copy_them() -> None:
    class M:
        value = np.array([1.0, 2.0])

    cols = (Column("a", "ger", "1", "start", "a", lambda m, _: m.value),
            Column("b", "ger", "1", "end", "b", lambda _, mean: mean["b"]))  # fmt: skip
    rec = Recorder(cols)
    rec.end(M(), {"b": np.zeros(2)})  # no open interval: nothing
    rec.begin(M())
    M.value[0] = 9.0  # the row keeps what was taken
    rec.end(M(), {"b": np.ones(2)})
    out = rec.stacked()
    np.testing.assert_array_equal(out["a"], [[1.0, 2.0]])
    np.testing.assert_array_equal(out["b"], [[1.0, 1.0]])


def test_message_log_arrays() -> None:
    from ger_abm.engine.network import Message

    log = MessageLog()
    log.observe(Message("pc", 0, 1, 5, 0, 1.0), 20)
    log.observe(Message("offer", 1, 0, 30, 0, 1.0), None)
    a = log.arrays()
    assert list(a["kind"]) == ["pc", "offer"] and list(a["delay_ms"]) == [20, -1]


def test_message_report_counts_per_kind_and_delay_quantiles() -> None:
    from ger_abm.engine.network import Message
    from ger_abm.engine.recorder import message_report

    log = MessageLog()
    for d in range(1, 101):  # 100 delivered pc on link 0-1, delays 1..100 ms
        log.observe(Message("pc", d % 2, 1 - d % 2, 0, 0, 0.0), d, "delivered")
    log.observe(Message("offer", 1, 2, 0, 0, 0.0), None, "lost")
    log.observe(Message("offer", 2, 1, 0, 0, 0.0), None, "down")
    to_offline = Message("offer", 0, 2, 0, 0, 0.0)  # arrives when its receiver is offline
    log.observe(to_offline, 7, "in_flight")
    log.observe(to_offline, 7, "offline")
    rep = message_report(log.arrays(), ("A", "B", "C"), {"offer": 3})
    assert rep["per_kind"]["pc"] == {"sent": 100, "delivered": 100, "lost": 0, "dropped_down": 0,
                                     "dropped_offline": 0, "in_flight": 0, "late": 0}  # fmt: skip
    assert rep["per_kind"]["offer"] == {"sent": 3, "delivered": 0, "lost": 1, "dropped_down": 1,
                                        "dropped_offline": 1, "in_flight": 0, "late": 3}  # fmt: skip
    assert log.arrays()["delay_ms"][-1] == -1  # not delivered: no delay
    q = rep["delay_ms_per_link"]["A-B"]
    assert q == rep["delay_ms"] and list(rep["delay_ms_per_link"]) == ["A-B"]
    assert (q["p50"], q["max"], q["count"]) == (50.5, 100.0, 100)
    assert q["p95"] == np.quantile(np.arange(1, 101), 0.95)


def test_a_message_in_flight_is_not_delivered_until_it_arrives() -> None:
    """The log and the report count a message delivered when it arrives: until then (and
    at a run's end) it is in flight, has no delay and is in no delay quantile."""
    from ger_abm.engine.kernel import Kernel
    from ger_abm.engine.network import LinkSpec, Message, MessageNetwork
    from ger_abm.engine.recorder import message_report

    k = Kernel()
    net = MessageNetwork(k, [(0, 1)], [LinkSpec(latency_ms=100, jitter="none")],
                         [np.random.default_rng(0)])  # fmt: skip
    got: list[Message] = []
    net.handlers[1] = got.append
    log = MessageLog()
    net.observers.append(log.observe)
    for t in (0, 10):
        net.send(Message("pc", 0, 1, t, 0, 0.0))
    k.run(50)
    rep = message_report(log.arrays(), ("A", "B"))
    assert rep["per_kind"]["pc"] == {"sent": 2, "delivered": 0, "lost": 0, "dropped_down": 0,
                                     "dropped_offline": 0, "in_flight": 2, "late": 0}  # fmt: skip
    assert rep["delay_ms"] == {} and rep["delay_ms_per_link"] == {}
    assert list(log.arrays()["delay_ms"]) == [-1, -1]
    assert net.totals()["delivered"] == 0 and net.totals()["in_flight"] == 2
    assert net.totals()["delay_ms_total"] == 0
    k.run(105)  # the first has arrived
    a = log.arrays()
    assert list(a["status"]) == ["delivered", "in_flight"] and list(a["delay_ms"]) == [100, -1]
    rep = message_report(a, ("A", "B"))
    assert (rep["per_kind"]["pc"]["delivered"], rep["per_kind"]["pc"]["in_flight"]) == (1, 1)
    assert rep["delay_ms"]["count"] == 1 and len(got) == 1
    k.run(1_000)
    assert list(log.arrays()["status"]) == ["delivered", "delivered"]
    assert net.totals() == {"sent": 2, "delivered": 2, "lost": 0, "dropped_down": 0,
                            "dropped_offline": 0, "delay_ms_total": 200,
                            "in_flight": 0}  # fmt: skip


def test_the_networks_log_writes_the_rows_observe_writes() -> None:
    """A network's ``log`` (the model's: the row kept with the message in flight) and the
    same log as an observer (its row searched at delivery) write the same rows: loss, a
    down link, an offline receiver, a message in flight at the end, the same message
    object sent twice with the same delay."""
    from ger_abm.engine.kernel import Kernel
    from ger_abm.engine.network import LinkSpec, Message, MessageNetwork

    def run(as_log: bool) -> dict[str, np.ndarray]:
        k = Kernel()
        specs = [LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=0.3),
                 LinkSpec(latency_ms=10, jitter="none", down=((300, 400),))]  # fmt: skip
        net = MessageNetwork(k, [(0, 1), (1, 2)], specs,
                             [np.random.default_rng(s) for s in (1, 2)])  # fmt: skip
        offline = np.zeros(3, dtype=bool)
        net.offline = offline
        for i in range(3):
            net.handlers[i] = lambda m: None
        log = MessageLog()
        if as_log:
            net.log = log
        else:
            net.observers.append(log.observe)
        twice = Message("pc", 1, 2, 0, 0, 1.0)
        net.send(twice)
        net.send(twice)
        for t in range(0, 1_000, 25):
            k.run(t + 1) if t else None
            offline[2] = 500 <= t < 600
            net.send(Message("pc" if t % 50 else "offer", 0, 1, k.now_ms, 0, 1.0))
            net.send(Message("accept", 1, 2, k.now_ms, 0, 1.0))
            net.send(Message("pc", 2, 1, k.now_ms, 0, 1.0))
        k.run(1_010)
        net.send(Message("accept", 1, 2, k.now_ms, 0, 1.0))  # in flight at the end
        return log.arrays()

    a, b = run(True), run(False)
    assert set(a["status"]) == {"delivered", "lost", "down", "offline", "in_flight"}
    for f in MessageLog.FIELDS:
        assert a[f].tolist() == b[f].tolist(), f


def test_a_message_completes_its_row_in_the_log_it_was_sent_under() -> None:
    """A log set while messages are in flight: theirs complete the old log's rows (the
    new one has no row for them, and nothing is written to the wrong one)."""
    from ger_abm.engine.kernel import Kernel
    from ger_abm.engine.network import LinkSpec, Message, MessageNetwork

    k = Kernel()
    net = MessageNetwork(k, [(0, 1)], [LinkSpec(latency_ms=10, jitter="none")],
                         [np.random.default_rng(0)])  # fmt: skip
    net.handlers[1] = lambda m: None
    old, new = MessageLog(), MessageLog()
    net.log = old
    for t in range(3):
        net.send(Message("pc", 0, 1, 0, t, 0.0))
    net.log = new
    net.send(Message("pc", 0, 1, 0, 9, 0.0))
    k.run(100)
    assert list(old.arrays()["status"]) == ["delivered"] * 3
    assert list(old.arrays()["delay_ms"]) == [10] * 3
    assert list(new.arrays()["status"]) == ["delivered"] and len(new) == 1


def test_delays_per_link_are_named_as_the_edges_are() -> None:
    """``<a>-<b>`` of the edge (a, b), in the edges' order, whichever way the messages
    went: as edge_kw and timeseries.csv name the link."""
    from ger_abm.engine.network import Message
    from ger_abm.engine.recorder import message_report

    log = MessageLog()
    for d, (src, dst) in enumerate([(0, 1), (1, 0), (2, 0), (0, 2), (2, 0)], start=1):
        log.observe(Message("pc", src, dst, 0, 0, 0.0), 10 * d, "delivered")
    rep = message_report(log.arrays(), ("A", "B", "C"), edges=[(2, 0), (1, 2), (1, 0)])
    links = rep["delay_ms_per_link"]
    assert list(links) == ["C-A", "B-A"]  # B-C carried nothing
    assert (links["C-A"]["count"], links["C-A"]["max"]) == (3, 50.0)
    assert (links["B-A"]["count"], links["B-A"]["max"]) == (2, 20.0)


def _naive_per_link(log: dict[str, np.ndarray], names: tuple[str, ...],
                    edges: list[tuple[int, int]]) -> dict[str, dict[str, float]]:  # fmt: skip
    """The reference: each link's delays picked by a mask over every message."""
    from ger_abm.engine.recorder import _quantiles

    ok = log["status"] == "delivered"
    lo, hi = np.minimum(log["src"], log["dst"])[ok], np.maximum(log["src"], log["dst"])[ok]
    out = {}
    for a, b in edges:
        mine = (lo == min(a, b)) & (hi == max(a, b))
        if mine.any():
            out[f"{names[a]}-{names[b]}"] = _quantiles(log["delay_ms"][ok][mine])
    return out


def test_per_link_delays_grouped_once_equal_the_masked_reference() -> None:
    """Delays grouped by a sort (work ~ messages) against a mask per link (~ links x
    messages): the same quantiles, the same links, in the edges' order."""

    rng = np.random.default_rng(3)
    n, m, k = 40, 70, 5000
    edges = [(int(a), int(b)) for a, b in zip(rng.integers(0, n, m), rng.integers(0, n, m),
                                               strict=True) if a != b]  # fmt: skip
    pick = rng.integers(0, len(edges), k)
    flip = rng.random(k) < 0.5
    status = rng.choice(np.array(["delivered", "lost", "down"]), k, p=[0.8, 0.15, 0.05])
    log = _log_on(edges, pick, flip, status, rng)
    names = tuple(f"G{i}" for i in range(n))
    _per_link_as_naive(log, names, edges)


def _log_on(edges: list[tuple[int, int]], pick: np.ndarray, flip: np.ndarray,
            status: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:  # fmt: skip
    """A log of ``pc`` messages on ``edges[pick]`` (``flip``: from the edge's second end),
    with ``status``, delivered ones after 1-499 ms."""
    k = pick.size
    src = np.array([edges[i][1] if f else edges[i][0] for i, f in zip(pick, flip, strict=True)],
                   dtype=np.int64)  # fmt: skip
    dst = np.array([edges[i][0] if f else edges[i][1] for i, f in zip(pick, flip, strict=True)],
                   dtype=np.int64)  # fmt: skip
    return {"kind": np.full(k, "pc"), "src": src, "dst": dst, "sent_ms": np.arange(k),
            "delay_ms": np.where(status == "delivered", rng.integers(1, 500, k), -1),
            "status": status}  # fmt: skip


def _per_link_as_naive(log: dict[str, np.ndarray], names: tuple[str, ...],
                       edges: list[tuple[int, int]]) -> None:  # fmt: skip
    from ger_abm.engine.recorder import message_report

    got = message_report(log, names, edges=edges)["delay_ms_per_link"]
    want = _naive_per_link(log, names, edges)
    assert list(got) == list(want) and got == want


class _ListLog:
    """The message log as it was, in Python lists: the reference of the typed one."""

    def __init__(self) -> None:
        self.log: dict[str, list] = {k: [] for k in MessageLog.FIELDS}
        self._in_flight: dict[tuple[int, int | None], list[int]] = {}

    def observe(self, msg, delay, status="delivered"):  # type: ignore[no-untyped-def]
        log = self.log
        if status == "delivered":
            rows = self._in_flight.get((id(msg), delay))
            if rows:
                row = rows.pop(0)
                if not rows:
                    del self._in_flight[(id(msg), delay)]
                log["delay_ms"][row] = delay
                log["status"][row] = "delivered"
                return
        elif status == "in_flight":
            self._in_flight.setdefault((id(msg), delay), []).append(len(log["kind"]))
            delay = None
        for k, v in zip(("kind", "src", "dst", "sent_ms"), (msg.kind, msg.src, msg.dst, msg.sent_ms),
                        strict=True):  # fmt: skip
            log[k].append(v)
        log["delay_ms"].append(-1 if delay is None else delay)
        log["status"].append(status)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.array(self.log[k], dtype=np.int64) for k in ("src", "dst", "sent_ms", "delay_ms")}
        return {"kind": np.array(self.log["kind"], dtype=str), **out,
                "status": np.array(self.log["status"], dtype=str)}  # fmt: skip


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["pc", "offer", "accept", "plan", "my_kind"]),
                          st.integers(0, 5), st.integers(0, 5), st.integers(0, 10**9),
                          st.sampled_from(["in_flight", "lost", "down", "delivered"]),
                          st.integers(0, 5_000), st.booleans()),
                max_size=60))  # fmt: skip
def test_the_typed_message_log_equals_the_list_one(ops: list) -> None:
    """Differential: sends in flight (some delivered later, some twice over the same
    message object), losses, drops and direct deliveries give the same arrays, dtypes
    included, as the list-based log; and about 36 bytes a message."""
    from ger_abm.engine.network import Message

    typed, ref = MessageLog(), _ListLog()
    pending = []
    for kind, src, dst, t, status, delay, deliver in ops:
        msg = Message(kind, src, dst, t, 0, 0.0)
        d = delay if status in ("in_flight", "delivered") else None
        for log in (typed, ref):
            log.observe(msg, d, status)
        if status == "in_flight" and deliver:
            pending.append((msg, d))
    for msg, d in pending:
        for log in (typed, ref):
            log.observe(msg, d, "delivered")
    a, b = typed.arrays(), ref.arrays()
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert a[k].dtype == b[k].dtype, k
    assert typed.nbytes() == 36 * len(typed)


def test_one_message_in_flight_thrice_fills_its_rows_in_order() -> None:
    """The same message object in flight three times with the same delay (and once with
    another): its arrivals complete its rows oldest first, as the list-based log does."""
    from ger_abm.engine.network import Message

    typed, ref = MessageLog(), _ListLog()
    msg, other = Message("pc", 0, 1, 5, 0, 0.0), Message("offer", 1, 0, 6, 0, 0.0)
    steps = [(msg, 20, "in_flight"), (other, 3, "in_flight"), (msg, 20, "in_flight"),
             (msg, 7, "in_flight"), (msg, 20, "in_flight"), (msg, 20, "delivered"),
             (other, 3, "delivered"), (msg, 20, "delivered"), (msg, 7, "delivered"),
             (msg, 20, "delivered"), (msg, 20, "delivered")]  # fmt: skip
    for m, d, status in steps:
        for log in (typed, ref):
            log.observe(m, d, status)
        a, b = typed.arrays(), ref.arrays()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert list(typed.arrays()["status"]) == ["delivered"] * 5 + ["delivered"]
    assert not typed._in_flight


def test_per_kind_counts_are_the_naive_ones() -> None:
    """message_report's per-kind counts (kinds gathered a chunk at a time, each status's
    mask once) are the counts of a loop over the rows, kinds in sorted order."""
    from ger_abm.engine.recorder import _CHUNK, message_report

    rng = np.random.default_rng(4)
    k = 2 * _CHUNK + 17
    kinds = np.array(["pc", "offer", "accept", "plan", "zz"])[rng.integers(0, 5, k)]
    kinds[-1] = "late_kind"  # only in the last chunk
    statuses = np.array(["delivered", "lost", "down", "offline", "in_flight"])
    status = statuses[rng.integers(0, 5, k)]
    log = {"kind": kinds, "src": rng.integers(0, 3, k), "dst": rng.integers(0, 3, k),
           "sent_ms": np.arange(k), "delay_ms": np.where(status == "delivered", 5, -1),
           "status": status}  # fmt: skip
    got = message_report(log, ("A", "B", "C"), late={"pc": 3})["per_kind"]
    names = {"delivered": "delivered", "lost": "lost", "down": "dropped_down",
             "offline": "dropped_offline", "in_flight": "in_flight"}  # fmt: skip
    want: dict[str, dict[str, int]] = {}
    for kind, s in zip(kinds.tolist(), status.tolist(), strict=True):
        row = want.setdefault(kind, {"sent": 0, **dict.fromkeys(names.values(), 0), "late": 0})
        row["sent"] += 1
        row[names[s]] += 1
    want["pc"]["late"] = 3
    assert list(got) == sorted(want) and got == want
    empty = {c: np.array([], dtype=str if c in ("kind", "status") else np.int64) for c in log}
    assert message_report(empty, ("A",))["per_kind"] == {}


@pytest.mark.parametrize("k", [0, 1, 2, 500])
def test_links_grouped_as_np_unique_groups_them(k: int) -> None:
    """message_report's grouping of a sorted key (first of each run of equal keys) is
    np.unique's with return_index, and the per-link report that of the naive one."""
    from ger_abm.engine.recorder import message_report

    rng = np.random.default_rng(k)
    n = 6
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3)]
    pick = rng.integers(0, len(edges), k)
    flip = rng.random(k) < 0.5
    status = np.array(["delivered", "lost"])[(rng.random(k) < 0.2).astype(int)]
    log = _log_on(edges, pick, flip, status, rng)
    src, dst = log["src"], log["dst"]
    names = tuple(f"G{i}" for i in range(n))
    _per_link_as_naive(log, names, edges)
    # without edges: the links by their key, as np.unique orders them
    ok = status == "delivered"
    key = np.minimum(src, dst)[ok] * n + np.maximum(src, dst)[ok]
    assert list(message_report(log, names)["delay_ms_per_link"]) == [
        f"G{int(u) // n}-G{int(u) % n}" for u in np.unique(key)]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 12), st.integers(0, 400))
def test_by_link_groups_each_link_s_messages_in_their_order(seed: int, n: int, count: int) -> None:
    from ger_abm.engine.recorder import by_link

    rng = np.random.default_rng(seed)
    src = rng.integers(0, n, count)
    dst = (src + rng.integers(1, n, count)) % n  # never to itself
    group = by_link(src, dst, n)
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    want = {}
    for a in range(n):
        for b in range(a + 1, n):  # the mask per link it replaces
            mine = np.flatnonzero((lo == a) & (hi == b))
            if mine.size:
                want[a * n + b] = mine
    assert list(group) == sorted(want)  # the links that carry any, by key
    for k, at in want.items():
        assert np.array_equal(group[k], at)
    assert by_link(src[:0], dst[:0], n) == {}
