"""Messages between GERs over the graph's links, each delivered as a SimPy event.

A :class:`Link` owns its latency model (a constant plus a jitter distribution), its loss
(independent, or bursty as a Gilbert-Elliott chain), its up/down schedule, its capacity
and its own random stream.  ``send`` draws the delay (whole milliseconds) and delivers the
message to the receiver's handler at exactly ``sent_ms + delay_ms``; a lost message, or one
whose time on the link (from the start of its serialisation to its arrival) meets an
outage, is never delivered (and is counted: ``lost``, ``dropped_down``).  A message sent
while the link is down takes no place in its queue.

With a capacity (``bandwidth_kbps``) each direction of a link is a FIFO queue: a message
waits until the ones before it are sent, then takes ``size / bandwidth`` to serialise
(its size: :data:`HEADER_BYTES` plus 8 bytes per number it carries), then the propagation
delay; it arrives no earlier than the message delivered before it in that direction
(``arrival = max(sent + delay, last arrival)``: the jitter does not reorder a queue).  A message queued when the link goes down is still clocked out in its turn (the
sender does not know), and dropped.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from mypy_extensions import mypyc_attr

from ger_abm.engine.kernel import Kernel, Priority
from ger_abm.engine.linkspec import HEADER_BYTES as HEADER_BYTES
from ger_abm.engine.linkspec import JITTERS as JITTERS
from ger_abm.engine.linkspec import MAX_LATENCY_MS as MAX_LATENCY_MS
from ger_abm.engine.linkspec import BurstSpec as BurstSpec
from ger_abm.engine.linkspec import LinkSpec as LinkSpec
from ger_abm.engine.message import Message
from ger_abm.fates import LinkDraws, set_state, state_of
from ger_abm.fates import draw_jitter as draw_jitter
from ger_abm.fates import jitter_draw as jitter_draw


@dataclass
class LinkStats:
    """Counters of one link (``delivered`` and ``delay_ms_total`` at delivery)."""

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    dropped_down: int = 0
    dropped_offline: int = 0
    delay_ms_total: int = 0


#: Draws a link makes itself when it hands its stream over (:meth:`Link.hand_over`): the
#: worker's first draws are then needed only after these.
AHEAD_FIRST = 32
#: Draws left in a link's buffer at which it asks for more (:meth:`Link.draw_fate`).
AHEAD_LOW = 24
#: Draws a link asks for at a time (a link carries about 2.4 messages per 3 min in the
#: generated 1,000-GER network: 64 last it about an hour).
AHEAD_MORE = 64


class LinkAhead:
    """A link's draws made ahead (:class:`~ger_abm.fates.LinkDraws`' jitters and loss
    draws, in its stream's order) and how it gets more: ``want(index)`` asks for the next
    ones without waiting, ``wait(index)`` waits for them (False: none will come, and the
    link draws on its own again).  ``marks``: ``(n, state)``, its generator's state
    (:func:`~ger_abm.fates.state_of`) before draw n since the hand-over, the first at 0;
    ``taken``: draws taken since then."""

    __slots__ = ("ask_at", "at", "index", "jits", "marks", "received", "spec", "taken_before",
                 "us", "wait", "want")  # fmt: skip

    def __init__(self, spec: LinkSpec, state: Any, index: int, want: Callable[[int], None],
                 wait: Callable[[int], bool]) -> None:  # fmt: skip
        self.spec, self.index, self.want, self.wait = spec, index, want, wait
        self.marks: list[tuple[int, Any]] = [(0, state)]
        self.jits: list[int] = []
        self.us: list[float] = []
        self.at = 0  # the next draw: jits[at], us[at]
        self.taken_before = 0  # draws taken before jits[0]
        self.received = 0  # draws received since the hand-over
        self.ask_at = -1  # asks for more when it takes draw ``at == ask_at``

    def extend(self, jits: list[int], us: list[float], state: Any = None) -> None:
        """More draws, the next in the stream after those held (the ones taken dropped);
        ``state``: the generator's before them (None: the link's own first draws)."""
        if state is not None:
            self.marks.append((self.received, state))
        self.received += len(jits)
        at = self.at
        self.jits = self.jits[at:] + jits
        self.us = self.us[at:] + us
        self.taken_before += at
        self.at = 0
        self.ask_at = max(len(self.jits) - AHEAD_LOW, 0)
        marks = self.marks  # (a mark before the one of the next draw is of no more use)
        while len(marks) > 1 and marks[1][0] <= self.taken_before:
            del marks[0]

    @property
    def taken(self) -> int:
        return self.taken_before + self.at


@dataclass
class Link:
    """A bidirectional link between GERs ``a`` and ``b`` with its own random stream."""

    a: int
    b: int
    spec: LinkSpec
    rng: np.random.Generator
    stats: LinkStats = field(default_factory=LinkStats)
    bad: bool = False  # the Gilbert-Elliott state
    free_at_ms: dict[int, float] = field(default_factory=dict)  # per sender: queue empty at
    # per sender, with a capacity: the last delivery (ms, priority), which no later one
    # may precede (FIFO)
    last_arrival: dict[int, tuple[int, int]] = field(default_factory=dict)
    #: Loss bursts (faults): ``(from_ms, to_ms or None, loss)``, the loss in force then.
    loss_windows: list[tuple[int, int | None, float]] = field(default_factory=list)
    _merged: tuple[Any, list[int], list[int]] | None = field(default=None, repr=False)
    # The spec the jitter draw below was made for (a fault may replace the spec) and the
    # draw itself, ``() -> float``, or None without jitter.
    _jitter_of: LinkSpec | None = field(default=None, repr=False, compare=False)
    _jitter: Callable[[], float] | None = field(default=None, repr=False, compare=False)
    # Its draws made ahead (:meth:`hand_over`), or None: it draws them itself.
    _ahead: LinkAhead | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.spec.burst is not None:  # start in the chain's stationary distribution
            self.bad = bool(self.rng.random() < self.spec.burst.share_bad)

    def _jitter_draw(self) -> Callable[[], float] | None:
        """The jitter draw of the current spec (:func:`jitter_draw`), made once per spec."""
        spec = self.spec
        if self._jitter_of is not spec:
            self._jitter = jitter_draw(self.rng, spec.jitter, spec.jitter_ms)
            self._jitter_of = spec
        return self._jitter

    def _outages(self) -> tuple[list[int], list[int]]:
        """The outages merged and sorted, as (starts, ends), built once per ``spec.down``
        (a fault's flaps add hundreds: a message's check is then a bisection)."""
        down = self.spec.down
        if self._merged is None or self._merged[0] is not down:
            lo: list[int] = []
            hi: list[int] = []
            for a, b in sorted(down):
                if lo and a <= hi[-1]:
                    hi[-1] = max(hi[-1], b)
                else:
                    lo.append(a)
                    hi.append(b)
            self._merged = (down, lo, hi)
        return self._merged[1], self._merged[2]

    def is_up(self, t_ms: int) -> bool:
        """Whether the link carries messages at ``t_ms``."""
        if not self.spec.down:
            return True
        lo, hi = self._outages()
        k = bisect.bisect_right(lo, t_ms) - 1
        return not (k >= 0 and t_ms < hi[k])

    def down_during(self, from_ms: float, to_ms: float) -> bool:
        """Whether the link is down at any instant of ``[from_ms, to_ms]`` (a message's
        time on it: from the start of its serialisation to its arrival)."""
        if not self.spec.down:
            return False
        lo, hi = self._outages()
        k = bisect.bisect_right(lo, to_ms) - 1  # the last outage starting by to_ms
        return k >= 0 and from_ms < hi[k]

    def hand_over(self, index: int, want: Callable[[int], None],
                  wait: Callable[[int], bool]) -> np.random.Generator | None:  # fmt: skip
        """Let another process draw ahead for this link (its stream a pure function of
        its generator, :mod:`ger_abm.fates`): the link makes the next
        :data:`AHEAD_FIRST` draws itself now and returns its generator as it is then (to
        be copied: pickled), from which the other process draws the ones after, handed
        back through :meth:`LinkAhead.extend` (``want``, ``wait``: see
        :class:`LinkAhead`).  None where its draws are not the plain ones (a
        Gilbert-Elliott chain), or it has handed them over already."""
        spec = self.spec
        if spec.burst is not None or self._ahead is not None:
            return None
        state = state_of(self.rng)
        try:
            first = LinkDraws(self.rng, spec.jitter, spec.jitter_ms).take(AHEAD_FIRST)
        except (ValueError, OverflowError):  # (a spec not validated: it raises as it sends)
            set_state(self.rng, state)
            return None
        ahead = LinkAhead(spec, state, index, want, wait)
        ahead.extend(*first)
        self._ahead = ahead
        return self.rng

    def more(self, state: Any, jits: list[int], us: list[float]) -> None:
        """The next draws made ahead, and the generator's state before them
        (:meth:`LinkAhead.extend`; nothing once it draws on its own again)."""
        if self._ahead is not None:
            self._ahead.extend(jits, us, state)

    def draw_own(self) -> None:
        """Draw on its own again: its generator set to where the draws taken from ahead
        leave it (its state before the draws of the last batch it has taken from, then
        those of them it took made again: at most a batch and a half)."""
        ahead = self._ahead
        if ahead is None:
            return
        self._ahead = None
        taken = ahead.taken
        start, state = ahead.marks[0]  # (the first is at or before every draw taken)
        for mark in ahead.marks:
            if mark[0] <= taken:
                start, state = mark
        set_state(self.rng, state)
        LinkDraws(self.rng, ahead.spec.jitter, ahead.spec.jitter_ms).take(taken - start)

    def draw_delay_ms(self) -> int:
        """One delay, whole ms."""
        self.draw_own()
        draw = self._jitter_draw()
        return self.spec.latency_ms + (0 if draw is None else round(draw()))

    def draw_fate(self, sent_ms: int) -> tuple[int, bool]:
        """The next message's delay (whole ms) and whether it is lost, sent at ``sent_ms``:
        :meth:`draw_delay_ms`, then :meth:`draw_lost` (the stream's order), written out for
        the common case (no loss burst, no Gilbert-Elliott chain), or taken from the
        draws made ahead (:meth:`hand_over`: the same values)."""
        spec = self.spec
        ahead = self._ahead
        if ahead is not None:
            if ahead.spec is spec and (ahead.at < len(ahead.jits) or (
                    ahead.wait(ahead.index) and ahead.at < len(ahead.jits))):  # fmt: skip
                at = ahead.at
                ahead.at = at + 1
                delay, u = spec.latency_ms + ahead.jits[at], ahead.us[at]
                if at == ahead.ask_at:  # (after reading: an answer may replace the lists)
                    ahead.want(ahead.index)
                if not self.loss_windows:
                    return delay, u < spec.loss
                return delay, self._lost(u, sent_ms)
            self.draw_own()  # (its spec changed, or no more draws come)
        draw = self._jitter if self._jitter_of is spec else self._jitter_draw()
        delay = spec.latency_ms + (0 if draw is None else round(draw()))
        if spec.burst is None and not self.loss_windows:
            return delay, self.rng.random() < spec.loss
        return delay, self.draw_lost(sent_ms)

    def outcome(self, on_link_ms: float, arrival_ms: int, lost: bool) -> str:
        """A message's fate on the link from ``on_link_ms`` to ``arrival_ms``: ``"down"``
        (an outage meets its time on the link), ``"lost"`` (its loss draw) or
        ``"in_flight"``; the first two counted."""
        if self.spec.down and self.down_during(on_link_ms, arrival_ms):
            self.stats.dropped_down += 1
            return "down"
        if lost:
            self.stats.lost += 1
            return "lost"
        return "in_flight"

    def _burst_loss(self, t_ms: int | None) -> float | None:
        """The loss of the loss bursts (faults) in force at ``t_ms``, None outside them."""
        burst = None
        if self.loss_windows and t_ms is not None:
            for lo, hi, loss in self.loss_windows:
                if lo <= t_ms and (hi is None or t_ms < hi):
                    burst = loss if burst is None else max(burst, loss)
        return burst

    def _lost(self, u: float, t_ms: int | None) -> bool:
        """:meth:`draw_lost` without a Gilbert-Elliott chain, of the loss draw ``u``."""
        burst = self._burst_loss(t_ms)
        return bool(u < (self.spec.loss if burst is None else burst))

    def draw_lost(self, t_ms: int | None = None) -> bool:
        """Whether the next message, sent at ``t_ms``, is lost (one draw per message, even
        at loss 0; with bursty loss, one more for the chain's step first).  In a loss
        burst's window the burst's loss holds, with the same draws."""
        self.draw_own()
        b = self.spec.burst
        if b is None:
            return self._lost(self.rng.random(), t_ms)
        burst = self._burst_loss(t_ms)
        u = self.rng.random()
        self.bad = (u >= b.p_exit) if self.bad else (u < b.p_enter)
        p = b.loss_bad if self.bad else self.spec.loss
        return bool(self.rng.random() < (p if burst is None else burst))

    def serialise(self, sender: int, now_ms: int, size_bytes: int) -> tuple[float, float]:
        """With a capacity: when this message's serialisation starts (after the earlier
        messages from ``sender``) and ends, ms; ``(now_ms, now_ms)`` without one."""
        bw = self.spec.bandwidth_kbps
        if bw is None:
            return float(now_ms), float(now_ms)
        start = max(float(now_ms), self.free_at_ms.get(sender, 0.0))
        done = start + size_bytes * 8.0 / bw  # kbit/s = bit/ms
        self.free_at_ms[sender] = done
        return start, done


Handler = Callable[[Message], None]
#: ``(msg, delay_ms or None, status)``, called when a message is sent, with status
#: ``"in_flight"`` (to be delivered after the delay), ``"lost"`` or ``"down"`` (dropped on
#: a down link), and again when an in-flight message arrives, with ``"delivered"``, or
#: ``"offline"`` when its receiver is offline then (a fault) and it is dropped (so a
#: message still in flight when the run ends is never reported delivered).
Observer = Callable[[Message, int | None, str], None]


_MESSAGE = int(Priority.MESSAGE)  # the default delivery priority, as a plain int


class SendLog(Protocol):
    """What a network's ``log`` does (:class:`~ger_abm.engine.recorder.MessageLog`): a row
    per message as it is sent, completed when it arrives."""

    def sent(self, msg: Message, status: str) -> int: ...

    def sent_row(self, kind: str, src: int, dst: int, sent_ms: int, status: str,
                 delay: int = -1) -> int: ...

    def arrived(self, row: int, delay: int, status: str) -> None: ...


class _Delivery:
    """A message's arrival, called by the kernel: one object (no closure and its cells).
    ``log`` and ``row``: the log it was sent under and its row there (None: none)."""

    __slots__ = ("delay", "handler", "log", "msg", "net", "row", "stats")

    def __init__(self, net: MessageNetwork, stats: LinkStats, msg: Message, delay: int,
                 handler: Handler, log: SendLog | None, row: int) -> None:  # fmt: skip
        self.net, self.stats, self.msg, self.delay, self.handler = net, stats, msg, delay, handler
        self.log, self.row = log, row

    def __call__(self) -> None:
        net, msg, delay, log = self.net, self.msg, self.delay, self.log
        offline = net.offline
        if offline is not None and offline[msg.dst]:
            self.stats.dropped_offline += 1
            if log is not None:
                log.arrived(self.row, delay, "offline")
            for obs in net.observers:
                obs(msg, delay, "offline")
            return
        stats = self.stats
        stats.delivered += 1
        stats.delay_ms_total += delay
        if log is not None:
            log.arrived(self.row, delay, "delivered")
        for obs in net.observers:
            obs(msg, delay, "delivered")
        self.handler(msg)


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class MessageNetwork:
    """All links of the graph; delivers messages through the kernel.

    Args:
        kernel: the clock.
        edges: the graph's edges as (a, b) agent indices.
        specs: one :class:`LinkSpec` per edge.
        rngs: one Generator per edge.
    """

    def __init__(
        self,
        kernel: Kernel,
        edges: Sequence[tuple[int, int]],
        specs: Sequence[LinkSpec],
        rngs: Sequence[np.random.Generator],
    ) -> None:
        self.kernel = kernel
        self.links: dict[tuple[int, int], Link] = {}
        for (a, b), spec, rng in zip(edges, specs, rngs, strict=True):
            link = Link(a, b, spec, rng)
            self.links[(a, b)] = link
            self.links[(b, a)] = link
        self.handlers: dict[int, Handler] = {}
        #: Where each message's row is written (the model's message log), or None; before
        #: the observers, without their search for an arriving message's row.  A message
        #: completes its row in the log it was sent under (one set while messages are in
        #: flight has no row for them).
        self.log: SendLog | None = None
        #: Called as each message is sent and delivered (:data:`Observer`).  Attach them
        #: before a run: the engine's round (a) in bulk (:mod:`ger_abm.engine.rounds`)
        #: goes message by message only while there is none, and one attached while such
        #: a round is in flight hears its messages at their receiver's last arrival.
        self.observers: list[Observer] = []
        #: Delivery priority per message kind (default ``Priority.MESSAGE``).
        self.priorities: dict[str, Priority] = {}
        #: (n,) which agents are offline (faults): a message arriving then is dropped.
        self.offline: np.ndarray | None = None

    def link(self, src: int, dst: int) -> Link:
        """The link between two neighbours."""
        try:
            return self.links[(src, dst)]
        except KeyError:
            raise KeyError(f"no link between GER {src} and GER {dst}") from None

    def send(self, msg: Message) -> int | None:
        """Send ``msg``; returns the delay it will arrive after (ms), or None if lost."""
        src, dst, sent = msg.src, msg.dst, msg.sent_ms
        link = self.links.get((src, dst))
        if link is None:
            self.link(src, dst)  # raises
        assert link is not None
        stats = link.stats
        stats.sent += 1
        spec = link.spec
        delay, lost = link.draw_fate(sent)
        status = "in_flight"
        prio = self.priorities.get(msg.kind, _MESSAGE)
        on_link_ms = float(sent)  # its time on the link starts
        if spec.bandwidth_kbps is not None:  # a FIFO queue per direction
            if link.is_up(sent):
                # queued and serialised, even if lost or dropped on the way
                size = HEADER_BYTES + 8 * (1 + (0 if msg.data is None else int(np.size(msg.data))))
                on_link_ms, done = link.serialise(src, sent, size)
                delay += round(done - sent)
            last = link.last_arrival.get(src)
            if last is not None:
                # Not before the last message delivered in this direction (nor in its
                # millisecond ahead of it, as a kind of an earlier priority would be).
                t_last, p_last = last
                delay = max(delay, t_last + int(prio < p_last) - sent)
        status = link.outcome(on_link_ms, sent + delay, lost)
        delay_or_none: int | None = None
        if status == "in_flight":
            handler = self.handlers[dst]
            if spec.bandwidth_kbps is not None:
                link.last_arrival[src] = (sent + delay, prio)
            delay_or_none = delay
        log = self.log
        row = -1 if log is None else log.sent(msg, status)
        if delay_or_none is not None:
            self.kernel.call_at(sent + delay, prio,
                                _Delivery(self, stats, msg, delay, handler, log, row))  # fmt: skip
        for obs in self.observers:
            obs(msg, delay_or_none, status)
        return delay_or_none

    def totals(self) -> dict[str, Any]:
        """Counters summed over all links; ``in_flight``: sent, neither lost nor dropped,
        and not delivered yet (at a run's end: still on the way)."""
        seen = {id(v): v for v in self.links.values()}
        out = {"sent": 0, "delivered": 0, "lost": 0, "dropped_down": 0, "dropped_offline": 0,
               "delay_ms_total": 0}  # fmt: skip
        for link in seen.values():
            for k in out:
                out[k] += getattr(link.stats, k)
        out["in_flight"] = (out["sent"] - out["delivered"] - out["lost"] - out["dropped_down"]
                            - out["dropped_offline"])  # fmt: skip
        return out
