"""Links: Gilbert-Elliott loss, capacity and FIFO queues, outages."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ger_abm.engine.kernel import Kernel, Priority
from ger_abm.engine.network import (
    HEADER_BYTES,
    BurstSpec,
    LinkSpec,
    Message,
    MessageNetwork,
    draw_jitter,
    jitter_draw,
)
from ger_abm.errors import Problems


@pytest.mark.parametrize(("p_enter", "p_exit", "loss_bad", "loss_good"),
                         [(0.01, 0.1, 0.5, 0.001), (0.05, 0.3, 0.9, 0.0), (0.2, 0.6, 0.5, 0.01)])  # fmt: skip
def test_bursty_loss_has_the_chains_stationary_rate(
    p_enter: float, p_exit: float, loss_bad: float, loss_good: float
) -> None:
    """Over 10^5 messages the loss rate is the chain's stationary one, within 1 percentage
    point, and losses come in bursts (a loss follows a loss more often than on average)."""
    burst = BurstSpec(p_enter, p_exit, loss_bad)
    k = Kernel()
    net = MessageNetwork(k, [(0, 1)], [LinkSpec(latency_ms=1, jitter="none", loss=loss_good,
                                                burst=burst)], [np.random.default_rng(7)])  # fmt: skip
    net.handlers[1] = lambda m: None
    lost = np.array([net.send(Message("pc", 0, 1, 0, 0, 0.0)) is None for _ in range(100_000)])
    rate = lost.mean()
    assert abs(rate - burst.stationary_loss(loss_good)) < 0.01, rate
    after_loss = lost[1:][lost[:-1]].mean()
    assert after_loss > rate + 0.05


def test_saturated_link_delays_by_size_over_bandwidth_in_fifo_order() -> None:
    k = Kernel()
    bw = 64.0  # kbit/s: a 48-byte message takes 6 ms
    net = MessageNetwork(k, [(0, 1)], [LinkSpec(latency_ms=10, jitter="none", bandwidth_kbps=bw)],
                         [np.random.default_rng(1)])  # fmt: skip
    got: list[tuple[int, float]] = []
    net.handlers[1] = lambda m: got.append((k.now_ms, m.value))
    net.handlers[0] = lambda m: got.append((k.now_ms, -m.value))
    ser = (HEADER_BYTES + 8) * 8 / bw
    assert ser == 6.0
    delays = [net.send(Message("pc", 0, 1, 0, 0, float(i))) for i in range(20)]
    back = net.send(Message("pc", 1, 0, 0, 0, 99.0))  # the other direction has its own queue
    plan = net.send(Message("plan", 0, 1, 0, 0, 100.0, data=np.zeros(24)))
    k.run(10_000)
    assert delays == [10 + round((i + 1) * ser) for i in range(20)]
    assert back == 10 + 6
    assert plan == 10 + round(20 * ser + (HEADER_BYTES + 8 * 25) * 8 / bw)
    assert [v for _, v in got if v >= 0] == [*map(float, range(20)), 100.0]  # FIFO


def test_a_queue_with_jitter_delivers_in_fifo_order() -> None:
    """Each direction of a link with a capacity is a FIFO queue: its messages are delivered
    in the order they were sent, whatever the jitter drawn on top of the serialisation
    (arrival = max(sent + delay, last arrival)), plans (delivered early in a millisecond)
    and pc alike; the other direction is a queue of its own."""
    k = Kernel()
    spec = LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=30.0, bandwidth_kbps=1000.0)
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(3)])
    net.priorities["plan"] = Priority.PLAN
    got: dict[int, list[tuple[int, int]]] = {0: [], 1: []}
    for dst in (0, 1):
        net.handlers[dst] = lambda m, dst=dst: got[dst].append((k.now_ms, int(m.value)))
    arrivals: dict[int, list[int]] = {0: [], 1: []}
    for i in range(2_000):
        src = i % 2
        data = np.zeros(24) if i % 3 == 0 else None
        t = 2 * (i // 2)  # one message a direction every 2 ms
        d = net.send(Message("plan" if data is not None else "pc", src, 1 - src, t, 0,
                             float(i), data=data))  # fmt: skip
        assert d is not None and d >= 20
        arrivals[src].append(t + d)
    k.run(1_000_000)
    for src in (0, 1):
        sent = [i for i in range(2_000) if i % 2 == src]
        assert [v for _, v in got[1 - src]] == sent  # handled in send order
        assert arrivals[src] == sorted(arrivals[src])
        assert [t for t, _ in got[1 - src]] == arrivals[src]


def test_a_link_down_carries_nothing_and_takes_no_queue() -> None:
    k = Kernel()
    spec = LinkSpec(latency_ms=5, jitter="none", down=((100, 200),), bandwidth_kbps=8.0)
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(1)])
    net.handlers[1] = lambda m: None

    def sender():  # type: ignore[no-untyped-def]
        yield k.timeout(150, Priority.TRACKING)
        assert net.send(Message("pc", 0, 1, 150, 0, 0.0)) is None
        yield k.timeout(50, Priority.TRACKING)
        assert net.send(Message("pc", 0, 1, 200, 0, 0.0)) == 5 + 48  # 384 bits at 8 kbit/s

    k.process(sender())
    k.run(1_000)
    assert net.totals()["dropped_down"] == 1 and net.totals()["delivered"] == 1


def test_a_message_on_the_link_when_it_goes_down_is_dropped() -> None:
    """A link down in [100, 200) ms carries nothing then: a message whose time on the link
    (from the start of its serialisation to its arrival) meets the outage is dropped, also
    one sent before it began, in flight or queued."""
    k = Kernel()
    spec = LinkSpec(latency_ms=5, jitter="none", down=((100, 200),), bandwidth_kbps=8.0)
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(1)])
    got: list[tuple[int, float]] = []
    net.handlers[1] = lambda m: got.append((k.now_ms, m.value))
    # 48 bytes at 8 kbit/s take 48 ms: serialised from 90, 138, 186, 234 and 282 ms
    delays = [net.send(Message("pc", 0, 1, 90, 0, float(i))) for i in range(5)]
    k.run(1_000)
    assert delays == [None, None, None, 5 + 4 * 48, 5 + 5 * 48]
    assert got == [(287, 3.0), (335, 4.0)]
    assert net.totals()["dropped_down"] == 3 and net.totals()["delivered"] == 2
    # Without a capacity: on the link from its send to its arrival.
    k = Kernel()
    spec = LinkSpec(latency_ms=50, jitter="none", down=((100, 200),))
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(1)])
    arrived: list[int] = []
    net.handlers[1] = lambda m: arrived.append(k.now_ms)
    sent = (40, 49, 50, 60, 150, 199, 200)
    delays = [net.send(Message("pc", 0, 1, t, 0, 0.0)) for t in sent]
    k.run(1_000)
    assert delays == [50, 50, None, None, None, None, 50]  # arriving at 100 is inside
    assert arrived == [90, 99, 250] and net.totals()["dropped_down"] == 4


def test_link_spec_validation() -> None:
    p = Problems("t")
    LinkSpec(burst=BurstSpec(1.5, 0.0, 0.2), bandwidth_kbps=0.0).validate(p, "link")
    text = "; ".join(q.line() for q in p.items)
    assert "link.burst.p_enter = 1.5" in text and "link.bandwidth_kbps = 0.0" in text


@pytest.mark.parametrize("jitter", ["none", "exponential", "uniform", "normal", "other"])
@pytest.mark.parametrize("scale", [0, 0.0, 5.0, 7, 1e-300, 180_000.0, 3.3])
def test_the_jitter_draw_is_draw_jitter_bit_for_bit(jitter: str, scale: float) -> None:
    """The per-link draw of the send path (``jitter_draw``) gives draw_jitter's values
    from the same stream, each followed by a loss draw as the link makes them."""
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    draw = jitter_draw(b, jitter, scale)
    assert (draw is None) == (jitter == "none" or scale == 0)
    for _ in range(5_000):
        want = draw_jitter(a, jitter, scale)
        got = 0.0 if draw is None else draw()
        assert type(got) is float and got == want and np.signbit(got) == np.signbit(want)
        assert a.random() == b.random()


@pytest.mark.parametrize("scale", [-1.0, float("nan"), float("inf"), np.float32(2.5)])
def test_an_odd_jitter_scale_draws_as_draw_jitter_does(scale: float) -> None:
    for jitter in ("exponential", "uniform", "normal"):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        draw = jitter_draw(b, jitter, scale)
        assert draw is not None
        for _ in range(20):
            try:
                want: float | str = draw_jitter(a, jitter, scale)
            except (ValueError, OverflowError) as e:
                want = type(e).__name__
            try:
                got: float | str = draw()
            except (ValueError, OverflowError) as e:
                got = type(e).__name__
            assert got == want or (got != got and want != want)


def test_a_replaced_spec_draws_with_its_own_jitter() -> None:
    """A fault replaces a link's spec: its next delays are the new spec's, as draw_delay_ms
    gives them."""
    import dataclasses

    k = Kernel()
    net = MessageNetwork(k, [(0, 1)], [LinkSpec(latency_ms=3, jitter="none")],
                         [np.random.default_rng(5)])  # fmt: skip
    net.handlers[1] = lambda m: None
    assert net.send(Message("pc", 0, 1, 0, 0, 0.0)) == 3
    link = net.link(0, 1)
    link.spec = dataclasses.replace(link.spec, jitter="exponential", jitter_ms=1_000.0)
    ref = np.random.default_rng(5)
    ref.random()
    want = 3 + round(float(ref.exponential(1_000.0)))
    assert net.send(Message("pc", 0, 1, 0, 0, 0.0)) == want and want > 3


def test_send_draws_as_draw_delay_ms_then_draw_lost() -> None:
    """``send`` writes the common case's draws out (no burst, no loss window); what it
    delivers and loses is a twin link's ``draw_delay_ms`` then ``draw_lost``, message by
    message, through a spec replaced, a loss window and a Gilbert-Elliott chain."""
    import dataclasses

    from ger_abm.engine.network import BurstSpec, Link

    spec = LinkSpec(latency_ms=7, jitter="exponential", jitter_ms=4.0, loss=0.2)
    k = Kernel()
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(9)])
    net.handlers[1] = lambda m: None
    link = net.link(0, 1)
    twin = Link(0, 1, spec, np.random.default_rng(9))
    got, want = [], []
    for t in range(3_000):
        if t == 1_000:  # a fault replaces the spec
            link.spec = twin.spec = dataclasses.replace(spec, jitter="uniform", jitter_ms=9.0)
        if t == 1_500:  # a loss burst
            link.loss_windows.append((1_500, 2_000, 0.9))
            twin.loss_windows.append((1_500, 2_000, 0.9))
        if t == 2_000:  # bursty loss
            link.spec = twin.spec = dataclasses.replace(
                spec, burst=BurstSpec(p_enter=0.1, p_exit=0.3, loss_bad=0.8))
        got.append(net.send(Message("pc", 0, 1, t, 0, 0.0)))
        d = twin.draw_delay_ms()
        want.append(None if twin.draw_lost(t) else d)
        k.run(t + 1)
    assert got == want
    assert 0 < sum(g is None for g in got) < len(got)


def test_a_message_is_still_a_frozen_dataclass() -> None:
    """Message's own __init__ (faster than the generated one) takes the fields in their
    order with their defaults, and the instance stays frozen, comparable, hashable,
    replaceable and picklable."""
    import dataclasses
    import inspect
    import pickle

    fields = dataclasses.fields(Message)
    params = list(inspect.signature(Message.__init__).parameters.values())[1:]
    assert [p.name for p in params] == [f.name for f in fields]
    assert [p.default for p in params] == [
        inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default for f in fields]
    m = Message("pc", 1, 2, 3, 4, 5.0)
    assert m == Message("pc", 1, 2, 3, 4, 5.0, 0, None) and hash(m) == hash(Message("pc", 1, 2, 3, 4, 5.0))
    assert dataclasses.astuple(m) == ("pc", 1, 2, 3, 4, 5.0, 0, None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.value = 1.0  # type: ignore[misc]
    assert dataclasses.replace(m, kind="offer").kind == "offer" and pickle.loads(pickle.dumps(m)) == m
    assert Message(kind="plan", src=0, dst=1, sent_ms=0, period=0, value=1.0, exchange=2).exchange == 2


class _Ahead:
    """The worker's side of links' draws made ahead, in this process: each link's
    :class:`~ger_abm.fates.LinkDraws` from a pickled copy of the generator it handed over;
    asks are answered ``lag`` messages later (or at once where the link waits), until
    ``dies_at`` draws have been handed back (from then on: none come)."""

    def __init__(self, per: int, lag: int, dies_at: int | None = None) -> None:
        self.per, self.lag, self.dies_at = per, lag, dies_at
        self.links: list[Any] = []
        self.draws: list[Any] = []
        self.asks: list[tuple[int, int]] = []  # (link, message count when asked)
        self.count = self.sent = self.waits = 0

    def hand_over(self, link: Any) -> bool:
        import pickle

        from ger_abm.fates import LinkDraws

        rng = link.hand_over(len(self.links), self.want, self.wait)
        if rng is None:
            return False
        self.links.append(link)
        self.draws.append(LinkDraws(pickle.loads(pickle.dumps(rng)), link.spec.jitter,
                                    link.spec.jitter_ms))  # fmt: skip
        return True

    def _give(self, i: int) -> bool:
        if self.dies_at is not None and self.sent >= self.dies_at:
            return False
        self.links[i].more(self.draws[i].state(), *self.draws[i].take(self.per))
        self.sent += self.per
        return True

    def want(self, i: int) -> None:
        if self.lag < 0:  # answered within the ask itself
            self._give(i)
        else:
            self.asks.append((i, self.count))

    def wait(self, i: int) -> bool:
        self.waits += 1
        return self._give(i)

    def tick(self) -> None:
        """One message sent: the asks made ``lag`` messages ago are answered."""
        self.count += 1
        while self.asks and self.asks[0][1] + self.lag <= self.count:
            self._give(self.asks.pop(0)[0])


def _fates(net: MessageNetwork, sends: list[tuple[int, int]], ahead: _Ahead | None,
           change_at: int | None = None, first: int = 0) -> list[tuple[int | None, int]]:
    """Each of ``sends`` sent, message k at 10 k ms (k from ``first``): (its delay or None
    where it is lost, k)."""
    out = []
    for k, (src, dst) in enumerate(sends, start=first):
        if k == change_at:  # (a spec replaced mid-run: its draws change with it)
            link = net.link(src, dst)
            link.spec = LinkSpec(latency_ms=3, jitter="uniform", jitter_ms=11.0, loss=0.5)
        out.append((net.send(Message("pc", src, dst, 10 * k, 0, 0.0)), k))
        if ahead is not None:
            ahead.tick()
    return out


@pytest.mark.parametrize("lag, dies_at, change_at", [(0, None, None), (40, None, None),
                                                      (500, None, None), (10, 300, None),
                                                      (0, None, 1_234), (-1, None, None),
                                                      (3, 2_000, None)])  # fmt: skip
def test_links_handed_over_deliver_and_lose_as_their_own_draws(
        lag: int, dies_at: int | None, change_at: int | None) -> None:  # fmt: skip
    """Three links (loss 0.3; a loss burst's window on one; a Gilbert-Elliott chain on the
    third, which keeps its own draws) handed over after 50 messages: every message's
    delay and loss are the links' own, whether their draws come back soon, late (the link
    waits for them), stop coming (it draws on its own again, its generator where the
    draws taken leave it), or a spec changes under them."""
    specs = [LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=0.3),
             LinkSpec(latency_ms=7, jitter="normal", jitter_ms=2.0, loss=0.3),
             LinkSpec(latency_ms=9, jitter="none", loss=0.1, burst=BurstSpec(0.1, 0.3, 0.8))]
    rng = np.random.default_rng(5)
    sends = [((0, 1), (1, 2), (2, 3), (1, 0))[int(i)] for i in rng.integers(0, 4, 4_000)]

    def network() -> MessageNetwork:
        net = MessageNetwork(Kernel(), [(0, 1), (1, 2), (2, 3)], specs,
                             [np.random.default_rng(s) for s in (1, 2, 3)])  # fmt: skip
        for i in range(4):
            net.handlers[i] = lambda m: None
        net.link(1, 2).loss_windows.append((5_000, 20_000, 0.9))
        return net

    ref = _fates(network(), sends, None, change_at)
    net = network()
    got = _fates(net, sends[:50], None)
    ahead = _Ahead(per=32, lag=lag, dies_at=dies_at)
    assert [ahead.hand_over(net.link(a, b)) for a, b in ((0, 1), (1, 2), (2, 3))] == [True,
                                                                                       True,
                                                                                       False]
    got += _fates(net, sends[50:], ahead, change_at, first=50)
    assert got == ref
    assert sum(d is None for d, _ in ref) > 500
    if dies_at is None and change_at is None:
        assert all(link._ahead is not None for link in ahead.links)
        # (answered at once, a link never waits; answered 500 messages late, it does)
        assert (ahead.waits == 0) if lag == 0 else (ahead.waits > 0) if lag >= 500 else True
    else:
        assert any(link._ahead is None for link in ahead.links)
    for link in ahead.links:  # drawn on its own from here: the same as the reference's
        if link._ahead is not None:  # (from its last batch's state: a batch and a half)
            a = link._ahead
            start = max(m[0] for m in a.marks if m[0] <= a.taken)
            assert a.taken - start <= 32 + 24 + 32, (a.taken, a.marks)
        link.draw_own()
    tail = [(0, 1), (1, 2)] * 20
    assert _fates(net, tail, None) == _fates(_advanced(network(), sends, change_at), tail, None)


def _advanced(net: MessageNetwork, sends: list[tuple[int, int]],
              change_at: int | None) -> MessageNetwork:  # fmt: skip
    _fates(net, sends, None, change_at)
    return net


def test_draw_delay_and_draw_lost_after_a_hand_over_are_the_stream_s_next() -> None:
    """The link's own draws (``draw_delay_ms``, ``draw_lost``) called with draws held
    ahead go on from the last one taken."""
    spec = LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=0.3)
    a = MessageNetwork(Kernel(), [(0, 1)], [spec], [np.random.default_rng(9)]).link(0, 1)
    b = MessageNetwork(Kernel(), [(0, 1)], [spec], [np.random.default_rng(9)]).link(0, 1)
    ahead = _Ahead(per=8, lag=0)
    assert ahead.hand_over(b)
    for _ in range(5):
        assert a.draw_fate(0) == b.draw_fate(0)
    assert a.draw_delay_ms() == b.draw_delay_ms() and a.draw_lost(0) == b.draw_lost(0)
    assert b._ahead is None
    for _ in range(5):
        assert a.draw_fate(0) == b.draw_fate(0)


def test_a_link_whose_draws_raise_is_not_handed_over() -> None:
    """A jitter scale no distribution takes (a spec not validated): the link keeps its
    draws, its stream untouched, and raises as it sends, as it would."""
    from ger_abm.engine.network import Link

    spec = LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=-1.0)
    link = Link(0, 1, spec, np.random.default_rng(4))
    before = link.rng.bit_generator.state
    assert link.hand_over(0, lambda i: None, lambda i: False) is None
    assert link._ahead is None and link.rng.bit_generator.state == before
    with pytest.raises(ValueError):
        link.draw_fate(0)
