"""Round (a) of the FCS in bulk (``ger_abm/engine/rounds.py``): a run with it equals the
same run with every message on its own (``GridModel.bulk_rounds = False``), field by field
and row by row of the message log, over the links' every kind of draw, loss, outage,
arrivals after a deadline, and a run that stops between a receiver's arrivals."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ger_abm import _native
from ger_abm.engine import GridModel, LinkSpec, NetworkScenario
from ger_abm.engine.linkspec import BurstSpec
from ger_abm.engine.network import MessageNetwork
from ger_abm.engine.protocol import FcsTimings, SharingProtocol
from ger_abm.engine.rounds import PcBundle
from ger_abm.io.network_toml import load_network
from tests.engine_helpers import assert_same_run, random_scenario

ROOT = Path(__file__).resolve().parents[1]


def with_links(sc: NetworkScenario, link: LinkSpec, **kw: Any) -> NetworkScenario:
    return dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, link=link)
                                               for e in sc.edges), **kw)  # fmt: skip


def both(sc: NetworkScenario, seed: int = 3) -> tuple[Any, Any, int]:
    """The run with round (a) in bulk, the run without, and how many rounds went in bulk."""
    rounds = [0]
    start_round = GridModel._start_round

    def counted(self: GridModel, *a: Any) -> None:
        rounds[0] += 1
        start_round(self, *a)

    out = []
    for bulk in (True, False):
        m = GridModel(sc, seed=seed, solve_workers=0)
        m.bulk_rounds = bulk
        GridModel._start_round = counted  # type: ignore[method-assign]
        try:
            out.append(m.run())
        finally:
            GridModel._start_round = start_round  # type: ignore[method-assign]
    return out[0], out[1], rounds[0]


CASES = {
    "exponential jitter": LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0),
    "uniform jitter, loss": LinkSpec(latency_ms=15, jitter="uniform", jitter_ms=30.0, loss=0.2),
    "normal jitter": LinkSpec(latency_ms=5, jitter="normal", jitter_ms=8.0, loss=0.05),
    "no delay at all": LinkSpec(latency_ms=0, jitter="none", jitter_ms=0.0),
    "bursty loss": LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=0.02,
                            burst=BurstSpec(p_enter=0.1, p_exit=0.3, loss_bad=0.7)),
    "outages": LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=10.0,
                        down=((180_010, 180_030), (540_000, 900_000), (1_260_025, 1_260_040))),
    # about half of round (a) after the offer deadline (2 s): delivered one by one
    "past the deadline": LinkSpec(latency_ms=1_990, jitter="exponential", jitter_ms=15.0),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bulk_round_a_is_the_message_path(name: str) -> None:
    sc = with_links(random_scenario(11, n=9, p_edge=0.4), CASES[name])
    bulk, single, rounds = both(sc)
    assert rounds == 20  # every tracking tick of the hour went in bulk
    assert_same_run(bulk, single)
    assert bulk.messages["sent"] > 20 * 2 * len(sc.edges)


def test_past_the_deadline_some_arrive_late_and_some_in_time() -> None:
    sc = with_links(random_scenario(11, n=9, p_edge=0.4), CASES["past the deadline"])
    res, _, _ = both(sc)
    log = res.message_log
    pc = (log["kind"] == "pc") & (log["status"] == "delivered")
    late = log["delay_ms"][pc] >= 2_000
    assert 0.2 < late.mean() < 0.8  # both routes taken


def offset(sc: NetworkScenario, ms: int) -> NetworkScenario:
    """Every GER's clock ``ms`` behind true time (they still tick together)."""
    return dataclasses.replace(sc, gers=tuple(dataclasses.replace(g, clock_offset_ms=ms)
                                              for g in sc.gers))  # fmt: skip


def test_a_stop_between_arrivals_books_those_before_it() -> None:
    """Clocks 179,975 ms behind: the hour's last round (a) starts 25 ms before the run's
    end and is half delivered by then.  The messages delivered by then are delivered, the
    rest in flight; and the same with losses."""
    for link in (CASES["exponential jitter"], CASES["uniform jitter, loss"]):
        sc = offset(with_links(random_scenario(5, n=8, p_edge=0.5), link), 179_975)
        bulk, single, rounds = both(sc)
        assert rounds == 20
        assert_same_run(bulk, single)
        log = bulk.message_log
        pc = log["kind"] == "pc"
        assert (log["status"][pc] == "in_flight").sum() > 0
        assert (log["status"][pc & (log["sent_ms"] == 3_599_975)] == "delivered").sum() > 0


def test_arrivals_after_the_receivers_next_start_go_one_by_one() -> None:
    """A protocol whose deadlines lie beyond the next tick (a factory's, not a scenario's:
    those are checked) and links of almost 3 min: half of round (a) arrives after the
    receiver has begun its next exchange (too late), half before."""
    long = FcsTimings(offer_deadline_ms=400_000, accept_deadline_ms=500_000, exchange_ms=600_000)
    sc = with_links(random_scenario(6, n=8, p_edge=0.5),
                    LinkSpec(latency_ms=179_990, jitter="uniform", jitter_ms=20.0))  # fmt: skip
    out, rounds = [], []
    for bulk in (True, False):
        m = GridModel(sc, seed=2, solve_workers=0, protocol=lambda i: SharingProtocol(long))
        m.bulk_rounds = bulk
        rounds.append(rounds_of(m))
        out.append(m.result)
    assert rounds == [20, 0]
    assert_same_run(out[0], out[1])
    pc = out[0].network["per_kind"]["pc"]
    assert 0.2 < pc["late"] / pc["delivered"] < 0.8  # half too late, half in time


def test_the_ten_ger_day_goes_in_bulk_with_the_same_results() -> None:
    sc = load_network(str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"))
    sc = dataclasses.replace(sc, duration_ms=6 * 3_600_000)
    bulk, single, rounds = both(sc, seed=42)
    assert rounds == 120
    assert_same_run(bulk, single)


def test_where_a_receiver_declines_the_bundle_its_messages_go_one_by_one(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """:meth:`SharingProtocol.pcs_in` returning False (another exchange): each message
    to ``on_message``, the same run."""
    sc = with_links(random_scenario(2, n=7, p_edge=0.5), CASES["uniform jitter, loss"])
    calls = [0]

    def declines(self: SharingProtocol, period: int, exchange: int, pcs: Any) -> bool:
        calls[0] += 1
        return False

    if "ger_abm.engine.protocol" in _native.loaded():
        pytest.skip("the compiled SharingProtocol's methods cannot be patched")
    want = GridModel(sc, seed=1, solve_workers=0)
    want.bulk_rounds = False
    single = want.run()
    monkeypatch.setattr(SharingProtocol, "pcs_in", declines)
    got = GridModel(sc, seed=1, solve_workers=0).run()
    assert calls[0] > 100
    assert_same_run(got, single)


def rounds_of(model: GridModel) -> int:
    """Run ``model`` (its result in ``model.result``); how many rounds went in bulk."""
    n = [0]
    start_round = model._start_round

    def counted(*a: Any) -> None:
        n[0] += 1
        start_round(*a)

    model._start_round = counted  # type: ignore[method-assign]
    model.result = model.run()  # type: ignore[attr-defined]
    return n[0]


def test_no_bulk_where_it_could_differ() -> None:
    """A protocol subclass or an agent's protocol with a method of its own, a link with a
    capacity, an observer, a handler replaced, faults, clocks that do not tick together,
    a compute time: round (a) goes message by message (and runs that tick together only at
    times go in bulk then)."""
    from ger_abm.engine.faults import FaultSpec
    from ger_abm.engine.timing import Delay, TimingSpec

    class Mine(SharingProtocol):
        pass

    base = random_scenario(4, n=6, duration_ms=1_800_000)
    assert rounds_of(GridModel(base, solve_workers=0)) == 10
    assert rounds_of(GridModel(base, solve_workers=0, protocol=lambda i: Mine())) == 0

    def own_method(i: int) -> SharingProtocol:
        p = SharingProtocol()
        p.on_message = p.on_message  # type: ignore[method-assign]
        return p

    assert rounds_of(GridModel(base, solve_workers=0, protocol=own_method)) == 0
    capacity = with_links(base, LinkSpec(bandwidth_kbps=64.0))
    assert rounds_of(GridModel(capacity, solve_workers=0)) == 0
    watched = GridModel(base, solve_workers=0)
    watched.net.observers.append(lambda msg, delay, status: None)
    assert rounds_of(watched) == 0
    handled = GridModel(base, solve_workers=0)
    handled.net.handlers[3] = handled.ger_agents[3].protocol.on_message
    assert rounds_of(handled) == 0
    faulted = dataclasses.replace(base, faults=(FaultSpec("ger_offline", 360_000, 540_000,
                                                          ger=2, hold_ms=0),))  # fmt: skip
    assert rounds_of(GridModel(faulted, solve_workers=0)) == 0
    one_late = dataclasses.replace(base, gers=tuple(
        dataclasses.replace(g, clock_offset_ms=500 if i == 1 else 0)
        for i, g in enumerate(base.gers)))  # fmt: skip
    assert rounds_of(GridModel(one_late, solve_workers=0)) == 0
    drifting = dataclasses.replace(base, gers=tuple(
        dataclasses.replace(g, clock_drift_ppm=50.0 if i == 1 else 0.0)
        for i, g in enumerate(base.gers)))  # fmt: skip
    assert rounds_of(GridModel(drifting, solve_workers=0)) == 1  # the first tick only
    slow = dataclasses.replace(base, timing=TimingSpec(flc_compute=Delay(ms=5.0)))
    assert rounds_of(GridModel(slow, solve_workers=0)) == 0
    off = GridModel(base, solve_workers=0)
    off.bulk_rounds = False
    assert rounds_of(off) == 0


def test_the_bundle_keeps_the_order_of_its_arrivals_and_counts_every_event() -> None:
    """At one instant, each receiver's bundle runs where its last message would have:
    the events counted as one each (the kernel's count does not change)."""
    sc = with_links(random_scenario(8, n=10, p_edge=0.6),
                    LinkSpec(latency_ms=10, jitter="uniform", jitter_ms=3.0))  # fmt: skip
    bulk, single, _ = both(sc)
    assert bulk.events == single.events
    assert_same_run(bulk, single)


def test_pcs_in_is_on_message_one_by_one() -> None:
    """The protocol's bundle entry: the same state and sends as its messages one by one,
    and False (nothing done) for another exchange or after a deadline closed a round."""
    from tests.test_protocol import FakeHost

    def fresh(p_c: float) -> tuple[SharingProtocol, Any]:
        host = FakeHost(0, [1, 2, 3], 4)
        proto = SharingProtocol(FcsTimings())
        proto.bind(host)
        proto.start(4, p_c)
        return proto, host

    from ger_abm.engine.network import Message

    for p_c in (5.0, -5.0):
        pcs = [(2, -3.0), (1, 4.0), (3, -1.0)]
        a, host_a = fresh(p_c)
        b, host_b = fresh(p_c)
        assert a.pcs_in(4, 0, pcs)
        for src, v in pcs:
            b.on_message(Message("pc", src, 0, 0, 4, v))
        assert a.state == b.state
        assert [(m.kind, m.dst, m.value) for m in host_a.sent] == [
            (m.kind, m.dst, m.value) for m in host_b.sent]
    c, host_c = fresh(5.0)
    assert c.state is not None
    before, sent = dict(c.state.pc_of), len(host_c.sent)
    assert not c.pcs_in(5, 0, [(1, 1.0)]) and not c.pcs_in(4, 1, [(1, 1.0)])
    assert c.state.pc_of == before and len(host_c.sent) == sent
    c._deadline_offers((4, 0))  # round (b) closed at its deadline (its offers go out)
    before, sent = dict(c.state.pc_of), len(host_c.sent)
    assert not c.pcs_in(4, 0, [(1, 1.0)])
    assert c.state.pc_of == before and len(host_c.sent) == sent


def test_the_network_send_and_the_round_draw_alike() -> None:
    """``Link.draw_fate``: the draws of ``draw_delay_ms`` then ``draw_lost``, bit for bit,
    for every jitter and loss model."""
    from ger_abm.engine.kernel import Kernel

    for spec in CASES.values():
        one, two = (MessageNetwork(Kernel(), [(0, 1)], [spec], [np.random.default_rng(7)])
                    for _ in range(2))  # fmt: skip
        a, b = one.link(0, 1), two.link(0, 1)
        for t in range(0, 200_000, 997):
            assert a.draw_fate(t) == (b.draw_delay_ms(), b.draw_lost(t))


def test_bundles_pending_at_the_end_are_left_in_flight_past_it() -> None:
    sc = offset(with_links(random_scenario(5, n=8, p_edge=0.5), CASES["exponential jitter"]),
                179_975)  # fmt: skip
    m = GridModel(sc, seed=3, solve_workers=0)
    m.run()
    assert m._bundles and all(type(b) is PcBundle for b in m._bundles)
    assert any(0 < b.booked < len(b.arrivals) for b in m._bundles)
