"""The distributed FCS over messages against the centralised fast_compensation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ger_abm.control import fast_compensation
from ger_abm.engine import GridModel, SharingProtocol
from ger_abm.engine.network import Message
from tests.engine_helpers import FixedPc, random_scenario


def _one_period(seed: int, p_c: np.ndarray, loss: float = 0.0, n: int = 6) -> GridModel:
    sc = random_scenario(seed, n=n, loss=loss, tracking="fixed", duration_ms=180_000)
    model = GridModel(sc, tracking={"fixed": FixedPc(tuple(p_c))})
    model.run()
    return model


@given(st.integers(0, 10_000), st.integers(2, 9))
@example(8, 8)  # a re-trim of compensation on a schedule change rounded it (4e-16 kW)
@settings(max_examples=25, deadline=None)
def test_distributed_equals_centralised_exactly(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    p_c = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-60, 60, n))
    model = _one_period(seed, p_c, n=n)
    ref = fast_compensation(model.adjacency, p_c)
    np.testing.assert_array_equal(model.transfers, ref.transfer)
    rec = model.recorder.rows[-1]
    # (22) sums each GER's transfers per edge (in edge order), the centralised one sums the
    # (n, n) matrix (in index order): the same terms, equal up to the last bits.
    np.testing.assert_allclose(rec["mp_c_kw"], ref.mp_c, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_with_loss_ledger_closes_and_buffers_stay_in_bounds(seed: int) -> None:
    sc = random_scenario(seed, n=7, loss=0.3, duration_ms=3_600_000, sigma_kw=25.0)
    model = GridModel(sc)
    res = model.run()
    assert res.messages["lost"] > 0
    assert res.energy_residual_kwh < 1e-6
    e_min = np.array([g.e_min_kwh for g in sc.gers])
    e_max = np.array([g.e_max_kwh for g in sc.gers])
    assert np.all(res.e_b_kwh >= e_min - 1e-9) and np.all(res.e_b_kwh <= e_max + 1e-9)
    # Whatever the buffers could not take is counted, not lost.
    led = res.ledger
    np.testing.assert_allclose(
        led["u_in"] + led["port_in"] + led["ext_in"],
        led["stored"] + led["losses"] + led["curtailed"],
        atol=1e-6,
    )


def test_lost_acceptance_leaves_the_other_buffer_to_absorb() -> None:
    # With every message lost nothing is agreed: no compensation flows at all.
    p_c = np.array([50.0, -50.0, 30.0, -30.0, 0.0, 10.0])
    model = _one_period(3, p_c, loss=1.0)
    assert np.all(model.transfers == 0)


class FakeHost:
    """A host for one agent without any engine: records what the protocol does."""

    def __init__(self, index: int, neighbours: list[int], n: int) -> None:
        self.index, self._nb, self.n_agents = index, neighbours, n
        self.t = 0
        self.sent: list[object] = []
        self.timers: list[tuple[int, object]] = []
        self.agreements: list[tuple[int, int, float]] = []

    def now_ms(self) -> int:
        return self.t

    def neighbours(self) -> list[int]:
        return self._nb

    def send(self, msg: object) -> None:
        self.sent.append(msg)

    def call_at(self, time_ms: int, callback: object) -> None:
        self.timers.append((time_ms, callback))

    def headroom_kw(self, giver: int, receiver: int) -> float:
        return 12.0 if giver == 2 else 1e9

    def agreed(self, giver: int, receiver: int, kw: float) -> None:
        self.agreements.append((giver, receiver, kw))


@pytest.mark.parametrize("n_agents", [3, 10**12])
def test_protocol_against_a_fake_host(n_agents: int) -> None:
    """A receiver with two givers, driven by hand: it accepts in proportion, trims the
    offer of the port that has only 12 kW of headroom, and reports the agreements.  Its
    vectors are degree-sized: a trillion agents in the network change nothing."""
    from ger_abm.engine import SharingProtocol
    from ger_abm.engine.network import Message

    host = FakeHost(0, [1, 2], n_agents)
    proto = SharingProtocol()
    proto.bind(host)
    proto.start(period=7, p_c_kw=-30.0)
    assert [(m.kind, m.dst, m.value) for m in host.sent] == [("pc", 1, -30.0), ("pc", 2, -30.0)]
    assert sorted(t for t, _ in host.timers) == [2_000, 4_000, 6_000]
    host.t = 40
    for src in (1, 2):
        proto.on_message(Message("pc", src, 0, 20, 7, 50.0))
    proto.on_message(Message("offer", 1, 0, 30, 7, 20.0))
    assert not host.agreements  # still waiting for giver 2's offer
    proto.on_message(Message("offer", 2, 0, 30, 7, 20.0))
    accepts = {m.dst: m.value for m in host.sent if m.kind == "accept"}
    assert accepts == {1: 15.0, 2: 12.0}  # 30 of 40 offered: 15 each, then 12 on port 2
    assert host.agreements == [(1, 0, 15.0), (2, 0, 12.0)]


def _giver_with_an_offer_out(period: int = 7) -> tuple[FakeHost, SharingProtocol]:
    """A giver (P_c = 30 kW) whose neighbour asked for 30 kW: its offer is out at 20 ms (in
    a network of a trillion agents: the giver's vectors are degree-sized)."""
    host = FakeHost(0, [1], 10**12)
    proto = SharingProtocol()
    proto.bind(host)
    host.t = period * 180_000
    proto.start(period=period, p_c_kw=30.0)
    host.t += 20
    proto.on_message(Message("pc", 1, 0, host.t - 10, period, -30.0))
    assert [(m.kind, m.value) for m in host.sent] == [("pc", 30.0), ("offer", 30.0)]
    return host, proto


def _run_timers(host: FakeHost, until_ms: int) -> None:
    for t, cb in sorted(host.timers, key=lambda x: x[0]):
        if t <= until_ms:
            host.t = t
            cb()  # type: ignore[operator]
    host.timers = [x for x in host.timers if x[0] > until_ms]


def test_an_acceptance_after_the_givers_exchange_is_late_and_not_carried_out() -> None:
    """Past start + exchange_ms (6 s) an acceptance is late: counted, not applied, and the
    giver's exchange is not complete; one at exactly 6 s is in time."""
    host, proto = _giver_with_an_offer_out()
    t0 = 7 * 180_000
    _run_timers(host, t0 + 6_000)
    host.t = t0 + 7_420
    proto.on_message(Message("accept", 1, 0, t0 + 7_000, 7, 30.0))
    assert host.agreements == []
    assert proto.late == {"accept": 1}
    assert proto.exchanges == {"taking_part": 1, "complete": 0}

    host, proto = _giver_with_an_offer_out()
    host.t = t0 + 6_000  # delivered before the exchange's end at this instant (priorities)
    proto.on_message(Message("accept", 1, 0, t0 + 5_000, 7, 30.0))
    _run_timers(host, t0 + 6_000)
    assert host.agreements == [(0, 1, 30.0)]
    assert proto.late == {}
    assert proto.exchanges == {"taking_part": 1, "complete": 1}


def test_an_acceptance_after_the_next_exchange_began_uncounts_the_completed_one() -> None:
    host, proto = _giver_with_an_offer_out()
    _run_timers(host, 8 * 180_000)
    assert proto.exchanges == {"taking_part": 1, "complete": 1}
    host.t = 8 * 180_000
    proto.start(period=8, p_c_kw=0.0)
    proto.on_message(Message("accept", 1, 0, 7 * 180_000 + 5_000, 7, 30.0))
    assert host.agreements == []
    assert proto.late == {"accept": 1}
    assert proto.exchanges == {"taking_part": 1, "complete": 0}


def test_in_the_engine_a_late_acceptance_moves_no_power() -> None:
    """G1 ticks 1.5 s after G0 and G2, whose P_c reaches G1 over a 600 ms link only after
    G2's offer deadline: G1 waits for G2's offer up to its acceptance deadline (1.5 + 5.9 s)
    and its acceptance of G0's offer reaches G0 (which controls their port) at 7.42 s, past
    G0's 6 s exchange.  It is late, G0's exchange is not complete, nothing flows."""
    from ger_abm.engine import EdgeSpec, GerSpec, GridPortSpec, LinkSpec, NetworkScenario
    from ger_abm.engine.protocol import FcsTimings

    g = (GerSpec("G0", role="master", grid=GridPortSpec(p_ref_kw=np.zeros(96)), tracking="fixed"),
         GerSpec("G1", tracking="fixed", clock_offset_ms=1500),
         GerSpec("G2", tracking="fixed"))  # fmt: skip
    fast, slow = LinkSpec(latency_ms=20, jitter="none"), LinkSpec(latency_ms=600, jitter="none")
    e = (EdgeSpec(0, 1, np.zeros(96), link=fast), EdgeSpec(1, 2, np.zeros(96), link=slow))
    sc = NetworkScenario("late_accept", g, e, duration_ms=180_000, timings=FcsTimings(
        offer_deadline_ms=2000, accept_deadline_ms=5900, exchange_ms=6000))  # fmt: skip
    model = GridModel(sc, tracking={"fixed": FixedPc((30.0, -30.0, 30.0))})
    res = model.run()
    assert res.network is not None
    assert res.network["per_kind"]["accept"]["late"] == 1
    assert model.ger_agents[0].protocol.exchanges == {"taking_part": 1, "complete": 0}
    assert model.transfers[1, 0] == 0.0
    assert res.energy_residual_kwh < 1e-9
