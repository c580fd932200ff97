"""The simulation kernel: a ``simpy.Environment`` on an integer-millisecond clock.

``env.now`` is an ``int`` (ms).  Float time drifts (ten 0.1 s steps end at
0.9999999999999999 s); integer milliseconds do not.  Events at one instant run in the order
of their named :class:`Priority`, then in the order they were scheduled.

Callbacks due at the same (time, priority) share one heap entry: the kernel keeps the
list of each pending (time, priority) and appends to it, so a thousand GERs' protocol
deadlines at one instant cost one SimPy event, not a thousand, and still run in the order
they were scheduled.  A timeout at that (time, priority), or a callback scheduled there
while the list runs, goes after it, as its own entry would; an event that a callback
schedules at the same instant with an earlier priority runs before the rest of the list,
as it would before their own entries (the rest is pushed back under the list's own
sequence number).  That uses SimPy 4.1's heap entries, ``(time, priority, eid, event)``
(``Environment.schedule``; simpy is pinned), and a differential test holds the order to a
kernel with one event per callback.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from enum import IntEnum
from heapq import heappush
from typing import Any

import simpy
from mypy_extensions import mypyc_attr
from simpy.events import Event

MS_PER_S = 1_000
MS_PER_MIN = 60_000
MS_PER_H = 3_600_000
MMPC_PERIOD_MS = 900_000  # 15 min
TRACKING_PERIOD_MS = 180_000  # 3 min


class Priority(IntEnum):
    """Order of events at the same instant (lower first).

    SimPy's own URGENT (0) and NORMAL (1) come before these.
    """

    MEASURE = 10  #: the variation process draws and the fleet is advanced to now
    FAULT = 15  #: a fault's window begins or ends (before the decisions of that instant)
    MMPC = 20  #: the 15-min dispatch (the tracker must see the new ME_ref)
    PLAN = 21  #: a master's plan reaching a slave
    FOLLOW = 22  #: slaves that have their masters' plans (or reached the deadline) solve
    INTERVAL = 25  #: a 3-min interval's record opens (after the dispatch, before tracking)
    TRACKING = 30  #: the 3-min FLC and the start of the FCS rounds
    MESSAGE = 40  #: message delivery
    DEADLINE = 45  #: protocol deadlines
    INTEGRATION = 50  #: converter integration steps
    RECORD = 60  #: recording


class _At(Event):
    """An event that fires ``delay_ms`` from now with a given priority (a prioritised Timeout)."""

    def __init__(self, env: simpy.Environment, delay_ms: int, priority: int, value: Any = None):
        super().__init__(env)
        self._ok = True
        self._value = value
        env.schedule(self, priority, delay_ms)  # type: ignore[arg-type]  # our named ints


def _fire(ev: _Due) -> None:
    """The one callback of a :class:`_Due`: run its list from its start."""
    ev.kernel._run_due(ev.key, ev.due, ev.eid, ev.start)


class _Due(Event):
    """The event of the callbacks ``due`` at one (time, priority) ``key``, from index
    ``start`` on, pushed by the kernel under sequence number ``eid``.

    ``Event.__init__`` written out (an environment and the callbacks: one function for all,
    which SimPy only iterates), and no closure: few objects per message for the cyclic
    garbage collector to count and scan."""

    _ok = True  # (class attributes: fewer to set per event)
    _value = None

    def __init__(self, kernel: Kernel, key: tuple[int, int], due: list[Callable[[], None]],
                 eid: int, start: int) -> None:  # fmt: skip
        self.env = kernel.env
        self.callbacks = _FIRE  # type: ignore[assignment]
        self.kernel, self.key, self.due, self.eid, self.start = kernel, key, due, eid, start


_FIRE = (_fire,)


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class Kernel:
    """The engine's clock and scheduler.

    Attributes:
        env: the SimPy environment (``env.now`` in ms, an ``int``).
    """

    def __init__(self) -> None:
        self.env = simpy.Environment(initial_time=0)
        self._scheduled = 0
        #: The callbacks of each pending (time, priority), in their order; one event each.
        self._due: dict[tuple[int, int], list[Callable[[], None]]] = {}

    @property
    def now_ms(self) -> int:
        """The current time, ms."""
        now = self.env._now
        return now if type(now) is int else int(now)

    # (``object``: the compiled build checks annotated types at the call, so that a float
    # or a NumPy integer would raise its TypeError before the ValueError naming the value)
    def timeout(self, delay_ms: object, priority: int = Priority.INTEGRATION) -> Event:
        """An event ``delay_ms`` (an int >= 0) from now, ordered by ``priority`` at its
        instant (a :class:`Priority`, or its int)."""
        if not isinstance(delay_ms, int) or delay_ms < 0:
            raise ValueError(f"delay_ms = {delay_ms!r} must be a non-negative int (ms)")
        self._scheduled += 1
        # Callbacks scheduled at this (time, priority) from now on go after the timeout.
        self._due.pop((int(self.env.now) + delay_ms, int(priority)), None)
        return _At(self.env, delay_ms, int(priority))

    def call_at(self, time_ms: int, priority: int, callback: Callable[[], None]) -> None:
        """Call ``callback()`` at ``time_ms`` (an int >= now) with ``priority``; no process.
        After the callbacks scheduled before it at that (time, priority), in one event
        (``priority``: a :class:`Priority`, or its int)."""
        env = self.env
        delay = time_ms - env._now  # env.now without the property
        if not isinstance(delay, int) or delay < 0:
            raise ValueError(f"time_ms = {time_ms!r} must be an int >= now = {env.now} ms")
        self._scheduled += 1
        key = (time_ms, priority if type(priority) is int else int(priority))  # a plain int
        due = self._due.get(key)
        if due is not None:
            due.append(callback)
            return
        due = self._due[key] = [callback]
        self._push(key, due, next(env._eid), 0)

    def count_merged(self, n: int) -> None:
        """Count ``n`` events that run within a callback already scheduled, as if each had
        its own (a round's deliveries to one agent, :mod:`ger_abm.engine.rounds`), so that
        :meth:`events_scheduled` does not depend on how they are grouped."""
        self._scheduled += n

    def _push(self, key: tuple[int, int], due: list[Callable[[], None]], eid: int,
              start: int) -> None:  # fmt: skip
        """An event at ``key`` under sequence number ``eid`` (``Environment.schedule``'s entry)
        that runs ``due`` from ``start`` on."""
        queue: list[tuple[int, int, int, Event]] = self.env._queue  # type: ignore[assignment]
        heappush(queue, (key[0], key[1], eid, _Due(self, key, due, eid, start)))

    def _run_due(self, key: tuple[int, int], due: list[Callable[[], None]], eid: int,
                 start: int) -> None:  # fmt: skip
        if start == 0 and self._due.get(key) is due:  # (a timeout there may have closed it)
            del self._due[key]  # callbacks scheduled here from now on: a new event, after these
        last = len(due) - 1
        if last == start:  # (the list cannot grow once it runs: it left _due)
            due[last]()
            return
        queue = self.env._queue
        t, prio = key
        for i in range(start, last + 1):
            due[i]()
            if i < last and queue and queue[0][0] == t and queue[0][1] < prio:
                # A callback scheduled something now at an earlier priority: it runs first.
                self._push(key, due, eid, i + 1)
                return

    def process(self, generator: Generator[Event, Any, Any]) -> simpy.Process:
        """Start a SimPy process."""
        self._scheduled += 1  # its start
        return self.env.process(generator)

    def run(self, until_ms: int) -> None:
        """Run until ``until_ms`` (events at exactly ``until_ms`` are not processed)."""
        self.env.run(until=until_ms)

    def events_scheduled(self) -> int:
        """How many events the kernel has scheduled so far: timeouts, callbacks and process
        starts (SimPy's internal bookkeeping, such as ``run``'s stop events, not counted)."""
        return self._scheduled
