"""One message between GERs (:class:`Message`), in a module of its own.

It stays plain Python in every build: with the engine's compiled modules
(:mod:`ger_abm._native`) a user's protocol still builds messages from whatever ints it
has (NumPy's included), and a message is still a frozen dataclass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Message:
    """One message.

    Attributes:
        kind: protocol message type, e.g. ``"pc"``, ``"offer"``, ``"accept"``.
        src: sender's agent index.
        dst: receiver's agent index.
        sent_ms: send time, ms.
        period: the tracking period the message belongs to.
        value: the payload, kW (a ``"plan"``: the plan's start, ms).
        exchange: the exchange within the period (a protocol may run several): with
            ``period`` it names the exchange, so a stale message is recognised whatever the
            agents' clocks.
        data: a vector payload (a ``"plan"``: the power it puts into the receiver per
            15-min slot, kW).
    """

    kind: str
    src: int
    dst: int
    sent_ms: int
    period: int
    value: float
    exchange: int = 0
    data: np.ndarray | None = None

    def __init__(self, kind: str, src: int, dst: int, sent_ms: int, period: int, value: float,
                 exchange: int = 0, data: np.ndarray | None = None) -> None:  # fmt: skip
        # The generated __init__ of a frozen dataclass sets each field through
        # object.__setattr__; the instance's dict directly is a third of the time a message.
        d = self.__dict__
        d["kind"], d["src"], d["dst"], d["sent_ms"] = kind, src, dst, sent_ms
        d["period"], d["value"], d["exchange"], d["data"] = period, value, exchange, data
