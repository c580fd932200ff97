"""Tracking policies and the distributed fast compensation protocol (SPEC-NOTES).

A **tracking policy** turns each agent's measured state into the compensation it asks for,
``P_c`` (kW, > 0 to send).  Policies are vectorised: the engine groups the agents that share
a policy object and calls it once for all of them.

A **sharing protocol** carries the FCS (19)-(22) over messages in three rounds: (a) every
GER sends its ``P_c`` to its neighbours; (b) each giver, once it has all its neighbours'
values or its deadline passes, sends its offers (20); (c) each receiver, once it has the
offers of every giver it knows of or its deadline passes, scales them (21), trims them to
each port's headroom under its rating P_RN and sends its acceptances.  The agreed power on
an edge is applied by the side that controls the port, when it knows the value: the
receiver at once, the giver when the acceptance arrives, within its exchange (``exchange_ms``
from its start; an acceptance after that is late and not carried out).  A
missing message counts as zero; a lost or late acceptance leaves the other side's buffer to
absorb the difference through the physical port (energy is conserved, tracking suffers).

Every computation is that of the helpers of :func:`ger_abm.control.fast_compensation`, on
the same vectors over the agent's neighbours (degree-sized: a giver's over its neighbours, a
receiver's over the givers whose offers it has, in ascending order), so that without loss
and within the deadlines the outcome equals the centralised one bit for bit: their list
forms on Python floats (``fcs_offers_list``, ``fcs_accept_list``), which the tests hold to
the array ones bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from mypy_extensions import mypyc_attr

from ger_abm.control import FuzzyTracker, clip_compensation
from ger_abm.control._checks import FloatArray
from ger_abm.control.compensation import fcs_accept_list, fcs_offers_list
from ger_abm.engine.network import Message


@dataclass(frozen=True)
class TrackingInputs:
    """What a tracking policy sees, for the agents it serves (arrays of equal length).

    Attributes:
        index: agent indices.
        delta_e_ref_kwh: (16).
        m_a: (17).
        p_b_plan_kw: the buffer power the MMPC plan asks for (the P_B of (18)).
        p_bn_kw: buffer ratings.
    """

    index: np.ndarray
    delta_e_ref_kwh: FloatArray
    m_a: FloatArray
    p_b_plan_kw: FloatArray
    p_bn_kw: FloatArray


class TrackingPolicy(Protocol):
    """Returns ``(NP_c, P_c)``, kW, for the agents in ``inputs``."""

    def __call__(self, inputs: TrackingInputs) -> tuple[FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class FlcTracking:
    """The paper's tracking: the FLC of Tables 1-2, then the clip (18)."""

    flc: FuzzyTracker

    def __call__(self, inputs: TrackingInputs) -> tuple[FloatArray, FloatArray]:
        np_c = self.flc.np_c(inputs.delta_e_ref_kwh, inputs.m_a)
        return np_c, clip_compensation(np_c, inputs.p_b_plan_kw, inputs.p_bn_kw)


@dataclass(frozen=True)
class NoSharing:
    """Asks for nothing: the buffer alone absorbs the variation ("without" curves)."""

    def __call__(self, inputs: TrackingInputs) -> tuple[FloatArray, FloatArray]:
        z = np.zeros(inputs.index.size)
        return z, z.copy()


# ------------------------------------------------------------------------------ protocol


class Host(Protocol):
    """All a sharing protocol sees of the model: one agent's view (as mosaik's narrow
    simulator interface), so a protocol is written, and tested with a fake host, without the
    engine.

    Attributes:
        index: the agent this view belongs to.
        n_agents: how many agents there are (the protocol's vectors are degree-sized and
            do not use it).
    """

    index: int
    n_agents: int

    def now_ms(self) -> int:
        """The current time, ms."""
        ...

    def neighbours(self) -> Sequence[int]:
        """The agent's neighbours on the graph, in ascending order."""
        ...

    def send(self, msg: Message) -> None:
        """Send a message over the link to ``msg.dst`` (delay, loss and outages apply)."""
        ...

    def call_at(self, time_ms: int, callback: Callable[[], None]) -> None:
        """Call ``callback()`` at ``time_ms`` (deadline priority)."""
        ...

    def headroom_kw(self, giver: int, receiver: int) -> float:
        """How much more the port between two neighbours may carry from giver to receiver."""
        ...

    def agreed(self, giver: int, receiver: int, kw: float) -> None:
        """This agent knows that ``kw`` flows from ``giver`` to ``receiver``: the host
        applies it now if this agent controls their port."""
        ...


@dataclass
class PeriodState:
    """One agent's view of one FCS exchange."""

    period: int
    p_c: float
    pc_of: dict[int, float] = field(default_factory=dict)
    offers_in: dict[int, float] = field(default_factory=dict)
    offers_sent: bool = False
    accepted: bool = False
    accepted_out: dict[int, float] = field(default_factory=dict)  # as receiver: to giver
    accepted_in: dict[int, float] = field(default_factory=dict)  # as giver: from receiver
    by_deadline: bool = False  # its offers or acceptance went out at a deadline


@dataclass
class FcsTimings:
    """Deadlines of the three rounds after the start of an exchange, ms: offers, acceptances,
    and the exchange's end (a giver carries out only the acceptances in by then)."""

    offer_deadline_ms: int = 2_000
    accept_deadline_ms: int = 4_000
    exchange_ms: int = 6_000


class _Deadline:
    """One of an exchange's deadlines, called by the host: ``_deadline_offers(tag)``
    (``which`` 0), ``_deadline_accept(tag)`` (1) or ``_done(tag)`` (2) of ``proto``.  One
    object, not a closure with its cells and their tuple: an exchange's deadlines live for
    seconds of simulated time, through many collections of the cyclic garbage collector."""

    __slots__ = ("proto", "tag", "which")

    def __init__(self, proto: SharingProtocol, tag: tuple[int, int], which: int) -> None:
        self.proto, self.tag, self.which = proto, tag, which

    def __call__(self) -> None:
        which = self.which
        if which == 0:
            self.proto._deadline_offers(self.tag)
        elif which == 1:
            self.proto._deadline_accept(self.tag)
        else:
            self.proto._done(self.tag)


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class SharingProtocol:
    """The paper's single-round FCS over messages, for one agent.

    Subclass and override :meth:`on_exchange_done` to run more exchanges within the period
    (see ``scenarios/iterative_fcs.py``).

    Args:
        timings: the round deadlines.
    """

    def __init__(self, timings: FcsTimings | None = None) -> None:
        self.timings = timings or FcsTimings()
        self._host: Host | None = None
        self.index = -1
        self.state: PeriodState | None = None
        self.exchange = 0
        self.t_exchange = 0
        self._early: list[Message] = []  # messages of an exchange this agent has not begun
        #: Messages that came too late to count, per kind (their exchange had moved on or
        #: ended, or the round they feed had closed at its deadline).
        self.late: dict[str, int] = {}
        #: Exchanges in which this agent asked for or offered compensation, and those whose
        #: rounds all closed on their data rather than a deadline (for a giver: with no
        #: acceptance arriving after its exchange's end).
        self.exchanges = {"taking_part": 0, "complete": 0}
        self._complete_offers: set[tuple[int, int]] = set()  # complete, with offers out
        self._nb_set: frozenset[int] | None = None  # the neighbours, once bound

    # -- wiring
    def bind(self, host: Host) -> None:
        """Attach to an agent's view of the model."""
        self._host = host
        self.index = host.index
        self._nb: Sequence[int] = tuple(host.neighbours())  # the graph does not change
        self._nb_set = frozenset(self._nb)

    @property
    def host(self) -> Host:
        if self._host is None:
            raise RuntimeError("the protocol is not bound to a host (call bind(host) first)")
        return self._host

    @property
    def neighbours(self) -> Sequence[int]:
        """The agent's neighbours (as its host gave them when bound)."""
        if self._host is None:
            raise RuntimeError("the protocol is not bound to a host (call bind(host) first)")
        return self._nb

    def send(self, kind: str, dst: int, value: float) -> None:
        st = self.state
        assert st is not None
        host = self._host
        if host is None:
            host = self.host  # raises
        host.send(Message(kind, self.index, dst, host.now_ms(), st.period, float(value),
                          self.exchange))  # fmt: skip

    def at(self, delay_ms: int, callback: Callable[[], None]) -> None:
        host = self._host
        if host is None:
            host = self.host  # raises
        host.call_at(host.now_ms() + delay_ms, callback)

    def _has_every_pc(self, st: PeriodState) -> bool:
        """Whether ``st`` has the ``P_c`` of every neighbour."""
        nb = self._nb_set
        if nb is None:
            nb = frozenset(self.neighbours)  # (raises: not bound)
        return st.pc_of.keys() >= nb

    # -- the exchange
    def start(self, period: int, p_c_kw: float, exchange: int = 0) -> None:
        """Round (a): send ``P_c`` to every neighbour and arm the deadlines."""
        self._open(period, p_c_kw, exchange)
        for j in self.neighbours:
            self.send("pc", j, p_c_kw)
        self._arm()

    def _open(self, period: int, p_c_kw: float, exchange: int) -> None:
        """:meth:`start` up to its sends: the exchange's state (the engine's round (a) in
        bulk, :class:`~ger_abm.engine.rounds.PcRound`, sends them itself)."""
        self.state = PeriodState(period=period, p_c=float(p_c_kw))
        self.exchange = exchange
        self.t_exchange = self.host.now_ms()

    def _arm(self) -> None:
        """:meth:`start` after its sends: the deadlines, the messages that came early, and
        round (b) or (c) where nothing is awaited."""
        st = self.state
        assert st is not None
        period, exchange = st.period, self.exchange
        tag = (period, exchange)
        self.at(self.timings.offer_deadline_ms, _Deadline(self, tag, 0))
        self.at(self.timings.accept_deadline_ms, _Deadline(self, tag, 1))
        self.at(self.timings.exchange_ms, _Deadline(self, tag, 2))
        if self._early:  # a neighbour whose clock runs ahead may have begun this exchange
            early = [m for m in self._early if (m.period, m.exchange) == tag]
            for m in self._early:
                if (m.period, m.exchange) < tag:  # its exchange never began here: too late
                    self.late[m.kind] = self.late.get(m.kind, 0) + 1
            self._early = [m for m in self._early if (m.period, m.exchange) > tag]
            for m in early:
                self.on_message(m)
        self._maybe_offer()
        if not self.neighbours:  # a receiver without neighbours has nothing to wait for
            self._maybe_accept()

    def pcs_in(self, period: int, exchange: int, pcs: Sequence[tuple[int, float]]) -> bool:
        """The ``P_c`` of neighbours ``pcs`` (``(src, value)``, in the order they arrived,
        the last one now) of exchange ``(period, exchange)``, the same as their messages
        to :meth:`on_message` one by one, each at its arrival: where they arrived before
        this agent's first deadline in the exchange it is in, the earlier ones only fill
        ``pc_of`` (round (b) or (c) waits for every neighbour's), and the last one can
        complete it.  Returns False, having done nothing, for anything else (another
        exchange, a round closed at its deadline): the messages then go to
        :meth:`on_message` one by one."""
        st = self.state
        if st is None or st.period != period or self.exchange != exchange or st.by_deadline:
            return False
        pc_of = st.pc_of
        for src, value in pcs:
            pc_of[src] = value
        self._maybe_offer()
        self._maybe_accept()
        return True

    def _current(self, tag: tuple[int, int]) -> bool:
        return self.state is not None and (self.state.period, self.exchange) == tag

    def on_message(self, msg: Message) -> None:
        """Deliveries from the network."""
        st = self.state
        tag, current = (msg.period, msg.exchange), (-1, -1)
        if st is not None:
            current = (st.period, self.exchange)
        if tag > current:  # early: kept for when this agent begins that exchange
            self._early.append(msg)
            return
        if st is None or tag < current:  # a previous exchange's message
            self._late(msg)
            return
        if msg.kind == "accept" and self.host.now_ms() - self.t_exchange > self.timings.exchange_ms:
            self._late(msg)  # past this giver's exchange: not carried out
            return
        if st.by_deadline and msg.kind in ("pc", "offer"):  # its round closed without it
            if (st.p_c > 0 and st.offers_sent) or (st.p_c < 0 and st.accepted):
                self.late[msg.kind] = self.late.get(msg.kind, 0) + 1
        if msg.kind == "pc":
            st.pc_of[msg.src] = msg.value
            self._maybe_offer()
            self._maybe_accept()
        elif msg.kind == "offer":
            st.offers_in[msg.src] = msg.value
            self._maybe_accept()
        elif msg.kind == "accept":  # a giver records every acceptance it hears
            st.accepted_in[msg.src] = msg.value
            self.host.agreed(giver=self.index, receiver=msg.src, kw=msg.value)

    def _late(self, msg: Message) -> None:
        """A message too late to count; an acceptance after the giver's exchange ended
        makes that exchange incomplete."""
        self.late[msg.kind] = self.late.get(msg.kind, 0) + 1
        tag = (msg.period, msg.exchange)
        if msg.kind == "accept" and tag in self._complete_offers:
            self._complete_offers.discard(tag)
            self.exchanges["complete"] -= 1

    # round (b)
    def _maybe_offer(self) -> None:
        st = self.state
        assert st is not None
        if st.offers_sent or st.p_c <= 0:
            return
        if self._has_every_pc(st):
            self._send_offers()

    def _deadline_offers(self, tag: tuple[int, int]) -> None:
        if self._current(tag) and self.state is not None and not self.state.offers_sent:
            if self.state.p_c > 0:
                self.state.by_deadline = True
                self._send_offers()

    def _send_offers(self) -> None:
        st = self.state
        assert st is not None
        st.offers_sent = True
        nb = self.neighbours
        need = [max(-st.pc_of.get(j, 0.0), 0.0) for j in nb]  # 0 where unknown
        # fcs_offers_column(np.ones(d), need, surplus) on Python floats, bit for bit
        offers = fcs_offers_list(need, max(st.p_c, 0.0))
        for i, offer in zip(nb, offers, strict=True):
            if offer > 0:
                self.send("offer", i, offer)

    # round (c)
    def _maybe_accept(self) -> None:
        st = self.state
        assert st is not None
        if st.accepted or st.p_c >= 0:
            return
        if not self._has_every_pc(st):
            return
        pc_of, offers_in = st.pc_of, st.offers_in
        for j in self._nb:  # every giver's offer is in (a neighbour with P_c > 0)
            if pc_of[j] > 0 and j not in offers_in:
                return
        self._accept()

    def _deadline_accept(self, tag: tuple[int, int]) -> None:
        if self._current(tag) and self.state is not None and not self.state.accepted:
            if self.state.p_c < 0:
                self.state.by_deadline = True
                self._accept()

    def _accept(self) -> None:
        st = self.state
        assert st is not None
        st.accepted = True
        givers = sorted(st.offers_in)
        row = [st.offers_in[j] for j in givers]
        # Trimmed to each port's headroom (both ends know the port's schedule), so that the
        # end controlling the port can carry out what was agreed within its rating P_RN.
        host = self.host
        head = [host.headroom_kw(giver=j, receiver=self.index) for j in givers]
        # fcs_accept_row on Python floats, bit for bit where > 0 (what is carried out)
        accepted = fcs_accept_list(row, max(-st.p_c, 0.0), head)
        for j, kw in zip(givers, accepted, strict=True):
            if kw > 0:
                st.accepted_out[j] = kw
                self.send("accept", j, kw)
                self.host.agreed(giver=j, receiver=self.index, kw=kw)

    def _done(self, tag: tuple[int, int]) -> None:
        if self._current(tag):
            st = self.state
            assert st is not None
            if st.p_c != 0:
                self.exchanges["taking_part"] += 1
                self.exchanges["complete"] += int(not st.by_deadline)
                if not st.by_deadline and st.offers_sent:  # a late acceptance may undo it
                    self._complete_offers.add(tag)
            self.on_exchange_done()

    def on_exchange_done(self) -> None:
        """Hook at the end of an exchange; the paper's protocol does nothing more."""


# Re-exported for the engine's use.
__all__ = [
    "FcsTimings",
    "FlcTracking",
    "Host",
    "NoSharing",
    "PeriodState",
    "SharingProtocol",
    "TrackingInputs",
    "TrackingPolicy",
]
