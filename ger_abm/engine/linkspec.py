"""A link's model as a scenario gives it (:class:`LinkSpec`, :class:`BurstSpec`), in a
module of its own: it stays plain Python in every build (with the engine's compiled
modules, :mod:`ger_abm._native`, a frozen dataclass compiled would not unpickle, and a
scenario holds these).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ger_abm.errors import Problems

JITTERS = ("none", "exponential", "uniform", "normal")
#: Bytes of a message besides its numbers: IPv4 (20) + UDP (8) + kind, ids, period (12).
HEADER_BYTES = 40


@dataclass(frozen=True)
class BurstSpec:
    """Bursty loss: a Gilbert-Elliott chain stepped once per message.

    Attributes:
        p_enter: probability of going from the good state to the bad one.
        p_exit: probability of leaving the bad state.
        loss_bad: loss probability in the bad state (the good state's is ``LinkSpec.loss``).
    """

    p_enter: float
    p_exit: float
    loss_bad: float

    @property
    def share_bad(self) -> float:
        """The stationary share of messages sent in the bad state."""
        return self.p_enter / (self.p_enter + self.p_exit)

    def stationary_loss(self, loss_good: float) -> float:
        """The long-run loss rate."""
        b = self.share_bad
        return (1.0 - b) * loss_good + b * self.loss_bad

#: The largest latency and jitter scale, ms (a tracking period).
MAX_LATENCY_MS = 180_000


@dataclass(frozen=True)
class LinkSpec:
    """A communication link's model.

    Attributes:
        latency_ms: constant part of the one-way delay, ms.
        jitter: ``"none"``, ``"exponential"`` (mean ``jitter_ms``), ``"uniform"`` (on
            ``[0, jitter_ms]``) or ``"normal"`` (``|N(0, jitter_ms)|``).
        jitter_ms: scale of the jitter, ms.
        loss: probability that a message is lost, in [0, 1] (with ``burst``: in the good
            state).
        down: ``(from_ms, to_ms)`` intervals during which the link carries nothing.
        burst: bursty loss (a Gilbert-Elliott chain), or None.
        bandwidth_kbps: capacity of each direction, kbit/s, or None (no queueing).
    """

    latency_ms: int = 20
    jitter: str = "exponential"
    jitter_ms: float = 5.0
    loss: float = 0.0
    down: tuple[tuple[int, int], ...] = ()
    burst: BurstSpec | None = None
    bandwidth_kbps: float | None = None

    def validate(self, p: Problems, where: str) -> None:
        """Record problems of this spec under the name ``where``."""
        ok_int = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
        if not ok_int(self.latency_ms) or not 0 <= self.latency_ms <= MAX_LATENCY_MS:
            p.add(
                f"{where}.latency_ms", self.latency_ms, f"must be an int in [0, {MAX_LATENCY_MS}]"
            )
        if self.jitter not in JITTERS:
            p.add(f"{where}.jitter", self.jitter, f"must be one of {JITTERS}")
        for f, hi in (("jitter_ms", MAX_LATENCY_MS), ("loss", 1.0)):
            v = getattr(self, f)
            number = isinstance(v, int | float) and not isinstance(v, bool)
            if not (number and math.isfinite(v) and 0 <= v <= hi):
                p.add(f"{where}.{f}", v, f"must be a finite number in [0, {hi:g}]")
        for k, w in enumerate(self.down):
            ok = isinstance(w, tuple | list) and len(w) == 2 and all(ok_int(x) for x in w)
            if not (ok and 0 <= w[0] < w[1]):
                p.add(f"{where}.down[{k}]", w, "must be (from_ms, to_ms) with 0 <= from < to")
        if self.burst is not None:
            for f in ("p_enter", "p_exit", "loss_bad"):
                v = getattr(self.burst, f)
                if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 1:
                    p.add(f"{where}.burst.{f}", v, "must be a probability in [0, 1]")
            if self.burst.p_enter + self.burst.p_exit == 0:
                p.add(f"{where}.burst", (self.burst.p_enter, self.burst.p_exit),
                      "needs p_enter + p_exit > 0")  # fmt: skip
        bw = self.bandwidth_kbps
        if bw is not None and (isinstance(bw, bool) or not isinstance(bw, int | float)
                               or not (np.isfinite(bw) and 0.01 <= bw <= 1e8)):  # fmt: skip
            p.add(f"{where}.bandwidth_kbps", bw, "must be a number of kbit/s in [0.01, 1e8]")
