"""Round (a) of the FCS in bulk: every GER's ``P_c`` to each of its neighbours, sent at one
instant, without a :class:`~ger_abm.engine.network.Message` object, a kernel callback and
a dispatch per message.

Round (a) is five in six of all messages (a 1,000-GER run of 3 h: 180,000 ``pc``
against 14,351 offers, 14,351 acceptances and 3,612 plans), and a ``pc`` that is not a
receiver's last does nothing but fill its ``pc_of`` (:meth:`SharingProtocol.pcs_in`).  So
:class:`PcRound` sends each message as :meth:`MessageNetwork.send` would, message by
message in the same order (its link's draws, counters and message-log row), and
:meth:`PcRound.flush` then schedules, per receiver, one :class:`PcBundle` at its last
arrival, at that message's place among the round's deliveries at that instant, which
delivers all of them (counters, log rows, observers) and hands their values to the
protocol at once.  A message that arrives at or after the receiver's first deadline, or
its next exchange's start, keeps its own delivery, as does every message of a bundle whose
receiver is then in another exchange
(:meth:`~ger_abm.engine.protocol.SharingProtocol.pcs_in` says so).

The engine uses it (:meth:`GridModel.run_tracking`) only where the result is that of the
message path bit for bit: every agent ticks at once, with no compute time and the paper's
:class:`SharingProtocol` itself (a subclass may do more with a message), no faults (no GER
goes offline, no link changes), no link with a capacity (its FIFO queue) and no observer
at the send.  An observer attached while a round is in flight hears its messages
delivered at their receiver's last arrival (the results are the same).
``tests/test_rounds.py`` holds runs with it to runs without it, field by field and row by
row of the message log.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from ger_abm.engine.kernel import Priority
from ger_abm.engine.network import LinkStats, Message, MessageNetwork, _Delivery
from ger_abm.engine.protocol import SharingProtocol

#: One message of a round in flight: (arrival ms, its place in the round's send order,
#: sender, value, delay ms, log row, its link's counters).
Arrival = tuple[int, int, int, float, int, int, LinkStats]

_MESSAGE = int(Priority.MESSAGE)


class PcBundle:
    """The deliveries of one receiver's round-(a) messages, called at the last of them.

    ``booked``: how many of ``arrivals`` (sorted by arrival) have been delivered in the
    counters and the log already (:meth:`book`, at a run's end between two arrivals)."""

    __slots__ = ("arrivals", "booked", "dst", "exchange", "log", "net", "pending", "period",
                 "proto", "sent_ms", "walls")  # fmt: skip

    def __init__(self, rnd: PcRound, dst: int, arrivals: list[Arrival]) -> None:
        self.net, self.log, self.dst, self.arrivals = rnd.net, rnd.log, dst, arrivals
        self.proto, self.sent_ms = rnd.protos[dst], rnd.sent_ms
        self.period, self.exchange = rnd.period, rnd.exchange
        self.walls, self.pending = rnd.walls, rnd.pending
        self.booked = 0

    def _message(self, a: Arrival) -> Message:
        return Message("pc", a[2], self.dst, self.sent_ms, self.period, a[3], self.exchange)

    def book(self, before_ms: int | None = None) -> bool:
        """Deliver, in the counters, the log and to the observers, the arrivals not yet
        booked (those before ``before_ms``, if given); whether the receiver was online."""
        net, log, dst = self.net, self.log, self.dst
        offline = net.offline
        dropped = offline is not None and bool(offline[dst])
        status = "offline" if dropped else "delivered"
        arrivals = self.arrivals
        end = len(arrivals)
        if before_ms is not None:
            while end > self.booked and arrivals[end - 1][0] >= before_ms:
                end -= 1
        for a in arrivals[self.booked:end]:
            delay, stats = a[4], a[6]
            if dropped:
                stats.dropped_offline += 1
            else:
                stats.delivered += 1
                stats.delay_ms_total += delay
            if log is not None:
                log.arrived(a[5], delay, status)
            for obs in net.observers:
                obs(self._message(a), delay, status)
        self.booked = end
        return not dropped

    def __call__(self) -> None:
        t0 = time.perf_counter()
        self.pending.pop(self, None)
        if self.book():
            proto = self.proto
            pcs = [(a[2], a[3]) for a in self.arrivals]
            if not proto.pcs_in(self.period, self.exchange, pcs):
                for a in self.arrivals:  # its messages, one by one, as the network's
                    proto.on_message(self._message(a))
        self.walls["messages"] += time.perf_counter() - t0


class PcRound:
    """Round (a) of the agents that start their exchange ``(period, exchange)`` now.

    Args:
        net: the network (its links, log and kernel).
        protos: each agent's protocol (a receiver's bundle hands its values to it).
        cutoff_ms: per agent, the instant from which a message to it is delivered on its
            own: its first round deadline in this exchange, or its next exchange's start
            if that comes first (its state then changes).
        walls: the model's wall times per part (a bundle's counts under ``messages``).
        pending: the bundles scheduled and not yet called, in the order scheduled (each
            removes itself).
    """

    def __init__(self, net: MessageNetwork, protos: Sequence[SharingProtocol],
                 cutoff_ms: Sequence[int], period: int, exchange: int,
                 walls: dict[str, float], pending: dict[PcBundle, None]) -> None:  # fmt: skip
        self.net, self.protos, self.cutoff = net, protos, cutoff_ms
        self.period, self.exchange = period, exchange
        self.walls, self.pending = walls, pending
        self.log = net.log
        self.sent_ms = net.kernel.now_ms
        self.prio = int(net.priorities.get("pc", _MESSAGE))
        self._seq = 0
        self._to: dict[int, list[Arrival]] = {}

    def send(self, src: int, dsts: Sequence[int], value: float) -> None:
        """``src``'s ``P_c`` to each of ``dsts``, in order: each message's draws, counters
        and log row as :meth:`MessageNetwork.send`'s (links without a capacity)."""
        links, log, sent, to = self.net.links, self.log, self.sent_ms, self._to
        value = float(value)
        for dst in dsts:
            link = links[(src, dst)]
            link.stats.sent += 1
            delay, lost = link.draw_fate(sent)
            status = link.outcome(float(sent), sent + delay, lost)
            row = -1 if log is None else log.sent_row("pc", src, dst, sent, status)
            if status == "in_flight":
                arrivals = to.get(dst)
                if arrivals is None:
                    arrivals = to[dst] = []
                arrivals.append((sent + delay, self._seq, src, value, delay, row, link.stats))
                self._seq += 1

    def flush(self) -> None:
        """Schedule the round's deliveries: per receiver, one bundle at its last arrival
        before its cutoff, in that message's place (the kernel runs the callbacks
        of one instant and priority in the order they were scheduled), and each later
        message on its own."""
        net, kernel, prio, sent = self.net, self.net.kernel, self.prio, self.sent_ms
        items: list[tuple[int, int, Any]] = []
        for dst, arrivals in self._to.items():
            cut = self.cutoff[dst]
            arrivals.sort()
            bundled = [a for a in arrivals if a[0] < cut]
            if bundled:
                last = bundled[-1]
                items.append((last[0], last[1], PcBundle(self, dst, bundled)))
            for a in arrivals[len(bundled):]:
                msg = Message("pc", a[2], dst, sent, self.period, a[3], self.exchange)
                items.append((a[0], a[1], _Delivery(net, a[6], msg, a[4], net.handlers[dst],
                                                    self.log, a[5])))  # fmt: skip
        items.sort(key=lambda it: (it[0], it[1]))
        for t, _, callback in items:
            kernel.call_at(t, prio, callback)
            if type(callback) is PcBundle:
                self.pending[callback] = None
        kernel.count_merged(self._seq - len(items))
        self._to = {}
