"""Agents' own clocks, and ticks batched across the agents that fall on one instant.

An agent's k-th tick of a period P (the 15-min MMPC, the 3-min tracking) falls at true time
``offset + round(k P (1 + drift))`` ms: a positive drift is a slow clock, a negative one a
fast clock.  Its ticks are known in advance, so a
:class:`Ticker` schedules one event per distinct instant and hands the step every agent
that ticks then, as one array: with synchronised clocks that is all of them, once a period,
and the vectorised step keeps its speed.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ger_abm.engine.kernel import Kernel, Priority
from ger_abm.engine.network import JITTERS, draw_jitter
from ger_abm.errors import Problems


@dataclass(frozen=True)
class Delay:
    """A compute time: a constant plus a seeded jitter (the links' vocabulary).

    Attributes:
        ms: the constant part, ms (>= 0).
        jitter: ``"none"``, ``"exponential"``, ``"uniform"`` or ``"normal"``.
        jitter_ms: the jitter's scale, ms.
    """

    ms: float = 0.0
    jitter: str = "none"
    jitter_ms: float = 0.0

    def draw(self, rng: np.random.Generator) -> int:
        """One compute time, whole ms (no random draw when it is a constant)."""
        return max(round(self.ms + draw_jitter(rng, self.jitter, self.jitter_ms)), 0)

    def validate(self, p: Problems, where: str) -> None:
        if not (isinstance(self.ms, int | float) and np.isfinite(self.ms)
                and 0 <= self.ms <= 3_600_000):  # fmt: skip
            p.add(f"{where}.ms", self.ms, "must be a number of ms in [0, 3600000]")
        if self.jitter not in JITTERS:
            p.add(f"{where}.jitter", self.jitter, f"must be one of {JITTERS}")
        if not (isinstance(self.jitter_ms, int | float) and np.isfinite(self.jitter_ms)
                and 0 <= self.jitter_ms <= 3_600_000):  # fmt: skip
            p.add(f"{where}.jitter_ms", self.jitter_ms, "must be a number of ms in [0, 3600000]")


#: A slave's wait for its masters' plans ends before its next 15-min tick, even on the
#: fastest clock allowed (drift -1000 ppm, 1000 ppm fast: ticks 899,100 ms apart).
MAX_PLAN_DEADLINE_MS = 899_000


@dataclass(frozen=True)
class TimingSpec:
    """When decisions take effect.

    Attributes:
        mmpc_compute: an MMPC solve's compute time: read at its instant, in force after.
        flc_compute: the tracking's compute time: the FCS exchange starts after it.
        plan_deadline_ms: how long a slave waits, from its own MMPC instant, for the plans
            of its masters before it solves with what it has (the latest plan received for
            an earlier period, shifted to now, or its own P_ref).  A master's plan for a
            later period, which may arrive before a long deadline when this period's was
            lost, is kept for that period, not used for this one.
    """

    mmpc_compute: Delay = Delay()
    flc_compute: Delay = Delay()
    plan_deadline_ms: int = 60_000

    def validate(self, p: Problems, where: str = "timing") -> None:
        self.mmpc_compute.validate(p, f"{where}.mmpc_compute")
        self.flc_compute.validate(p, f"{where}.flc_compute")
        d = self.plan_deadline_ms
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d < MAX_PLAN_DEADLINE_MS:
            p.add(f"{where}.plan_deadline_ms", d,
                  f"must be an int of ms in [0, {MAX_PLAN_DEADLINE_MS}) (before the next "
                  "15-min tick of a clock 1000 ppm fast)")  # fmt: skip


@dataclass(frozen=True)
class Clock:
    """One agent's clock.

    Attributes:
        offset_ms: its phase against true time, ms (>= 0).
        drift_ppm: its rate error, parts per million: > 0 a slow clock (its ticks further
            apart than true time's: +1000 ppm, 15-min ticks 900,900 ms apart), < 0 a fast one
            (-1000 ppm: 899,100 ms apart).
    """

    offset_ms: int = 0
    drift_ppm: float = 0.0

    @property
    def rate(self) -> float:
        """True ms per ms of this clock."""
        return 1.0 + self.drift_ppm * 1e-6

    def tick_ms(self, k: int, period_ms: int) -> int:
        """True time of the k-th tick of period ``period_ms``, ms."""
        if self.drift_ppm == 0.0:
            return self.offset_ms + k * period_ms
        return self.offset_ms + round(k * period_ms * self.rate)


class Ticker:
    """Calls ``step(agents, ks)`` at every instant at which some agents tick, with the
    agents (ascending) and their tick indices.

    Agents with the same clock tick together, so the heap holds one entry per distinct
    clock, not per agent: with synchronised clocks, one event and one heap entry a period.

    Args:
        kernel: the clock.
        clocks: one per agent.
        period_ms: the period.
        priority: the events' priority at their instant.
        step: the batched step.
    """

    def __init__(
        self,
        kernel: Kernel,
        clocks: Sequence[Clock],
        period_ms: int,
        priority: Priority,
        step: Callable[[np.ndarray, np.ndarray], None],
    ) -> None:
        self.kernel = kernel
        self.period_ms = period_ms
        self.priority = priority
        self.step = step
        groups: dict[Clock, list[int]] = {}
        for i, c in enumerate(clocks):
            groups.setdefault(c, []).append(i)
        self._clocks = list(groups)
        self._members = [np.array(groups[c], dtype=np.int64) for c in self._clocks]
        self._heap: list[tuple[int, int, int]] = [
            (c.tick_ms(0, period_ms), g, 0) for g, c in enumerate(self._clocks)
        ]
        heapq.heapify(self._heap)

    def process(self) -> Generator[Any, Any, None]:
        """The SimPy process: wait for the next instant, step its agents, repeat."""
        heap = self._heap
        while heap:
            t = heap[0][0]
            yield self.kernel.timeout(t - self.kernel.now_ms, self.priority)
            parts: list[np.ndarray] = []
            kparts: list[np.ndarray] = []
            while heap and heap[0][0] == t:
                _, g, k = heapq.heappop(heap)
                parts.append(self._members[g])
                kparts.append(np.full(self._members[g].size, k, dtype=np.int64))
                nxt = self._clocks[g].tick_ms(k + 1, self.period_ms)
                heapq.heappush(heap, (nxt, g, k + 1))
            agents, ks = np.concatenate(parts), np.concatenate(kparts)
            order = np.argsort(agents, kind="stable")
            self.step(agents[order], ks[order])
