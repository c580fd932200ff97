"""Benchmark of the per-message Python path: the network, the kernel's callbacks, the
message log and the FCS protocol, without the model's physics.

Two loops, each timed in CPU time (``time.process_time``), best of ``--repeat``:

* ``network``: ``--messages`` messages over the links of a ring of ``--gers`` GERs (latency
  20 ms, exponential jitter 5 ms, loss 1 %, as the ten-GER day's links with some loss),
  sent in bursts of one per GER every 100 ms, each delivered through the kernel to a
  handler that does nothing, with the message log (the network's ``log``, as the model
  has it): us per message sent.
* ``fcs``: the paper's FCS exchange (``SharingProtocol``) on the same ring, every GER with
  a ``P_c`` alternating in sign along the ring, ``--exchanges`` exchanges, over the network
  and the log, with a host that applies nothing (no ports, no physics): us per message.

With ``--log-memory M``, instead: a message log of ``M`` messages (as a day of 1,000 GERs
records some 1.6 million: kinds and statuses in the FCS's proportions, 20 GERs' links),
then what a run's end does with it (``MessageLog.arrays()`` and ``message_report``): the
peak RSS it adds (``ru_maxrss`` after, less before) and its CPU time.

Run it under each revision's ``PYTHONPATH`` (fresh processes, alternately) to compare::

    PYTHONPATH=/path/to/rev python benchmarks/bench_messages.py

Usage: python benchmarks/bench_messages.py [--gers 100] [--messages 200000]
       [--exchanges 200] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ger_abm.engine.kernel import Kernel, Priority
from ger_abm.engine.network import LinkSpec, Message, MessageNetwork
from ger_abm.engine.protocol import FcsTimings, SharingProtocol
from ger_abm.engine.recorder import MessageLog

SPEC = LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=0.01)


def ring(n: int) -> tuple[Kernel, MessageNetwork, MessageLog, list[tuple[int, int]]]:
    k = Kernel()
    edges = [(i, (i + 1) % n) for i in range(n)]
    rngs = [np.random.default_rng([7, e]) for e in range(n)]
    net = MessageNetwork(k, edges, [SPEC] * n, rngs)
    log = MessageLog()
    if "log" in vars(net):  # as the model has it (a revision before it: as an observer)
        net.log = log
    else:
        net.observers.append(log.observe)
    return k, net, log, edges


def network_loop(n: int, messages: int) -> float:
    """CPU seconds for ``messages`` sends and their deliveries."""
    k, net, _log, _ = ring(n)
    for i in range(n):
        net.handlers[i] = lambda m: None
    bursts = messages // n
    c0 = time.process_time()
    for b in range(bursts):
        t = b * 100
        k.run(t) if t else None
        for i in range(n):
            net.send(Message("pc", i, (i + 1) % n, t, b, 1.0))
    k.run(bursts * 100 + 1_000)
    return time.process_time() - c0


class _Host:
    """An agent's view with the network and the kernel only (nothing applied)."""

    def __init__(self, k: Kernel, net: MessageNetwork, i: int, n: int) -> None:
        self.k, self.net, self.index, self.n_agents = k, net, i, n
        self._nb = sorted({(i - 1) % n, (i + 1) % n})

    def now_ms(self) -> int:
        return self.k.now_ms

    def neighbours(self) -> list[int]:
        return self._nb

    def send(self, msg: Message) -> None:
        self.net.send(msg)

    def call_at(self, time_ms: int, callback: Callable[[], None]) -> None:
        self.k.call_at(time_ms, Priority.DEADLINE, callback)

    def headroom_kw(self, giver: int, receiver: int) -> float:
        return 50.0

    def agreed(self, giver: int, receiver: int, kw: float) -> None:
        pass


def fcs_loop(n: int, exchanges: int) -> tuple[float, int]:
    """CPU seconds for ``exchanges`` FCS exchanges of every GER, and the messages sent."""
    k, net, log, _ = ring(n)
    protos = []
    for i in range(n):
        p = SharingProtocol(FcsTimings())
        p.bind(_Host(k, net, i, n))
        net.handlers[i] = p.on_message
        protos.append(p)
    period_ms = 10_000
    c0 = time.process_time()
    for e in range(exchanges):
        t = e * period_ms
        k.run(t) if t else None
        for i, p in enumerate(protos):
            p.start(e, (30.0 if (i + e) % 2 else -20.0) * (1 + 0.01 * (i % 7)))
    k.run(exchanges * period_ms + period_ms)
    return time.process_time() - c0, len(log)


def log_memory(m: int) -> dict[str, float]:
    """Peak RSS (MB) and CPU (s) of a run's end with a log of ``m`` messages."""
    import resource

    from ger_abm.engine.recorder import message_report

    log = MessageLog()
    rng = np.random.default_rng(0)
    kinds = ("pc", "pc", "pc", "offer", "accept", "plan")
    kind = rng.integers(0, len(kinds), m)
    src = rng.integers(0, 20, m)
    lost = rng.random(m) < 0.01
    delay = rng.integers(15, 60, m)
    for i in range(m):
        msg = Message(kinds[kind[i]], int(src[i]), int(src[i] + 1) % 20, i, 0, 0.0)
        if lost[i]:
            log.observe(msg, None, "lost")
        else:
            d = int(delay[i])
            log.observe(msg, d, "in_flight")
            if i % 1000:  # a few left in flight
                log.observe(msg, d, "delivered")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    c0 = time.process_time()
    arrays = log.arrays()
    rep = message_report(arrays, tuple(f"G{i}" for i in range(20)),
                         edges=[(i, (i + 1) % 20) for i in range(20)])  # fmt: skip
    cpu = time.process_time() - c0
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert sum(v["sent"] for v in rep["per_kind"].values()) == m
    return {"messages": m, "rss_before_mb": before, "peak_added_mb": after - before,
            "end_cpu_s": cpu}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gers", type=int, default=100)
    ap.add_argument("--messages", type=int, default=200_000)
    ap.add_argument("--exchanges", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    ap.add_argument("--log-memory", type=int, default=0, metavar="M",
                    help="measure a run's end with a log of M messages instead")  # fmt: skip
    args = ap.parse_args()
    if args.log_memory:
        print(json.dumps(log_memory(args.log_memory)))
        return
    net_s = min(network_loop(args.gers, args.messages) for _ in range(args.repeat))
    fcs = [fcs_loop(args.gers, args.exchanges) for _ in range(args.repeat)]
    fcs_s, fcs_msgs = min(f[0] for f in fcs), fcs[0][1]
    sent = args.messages // args.gers * args.gers
    out: dict[str, Any] = {"network_us_per_msg": 1e6 * net_s / sent,
                           "fcs_us_per_msg": 1e6 * fcs_s / fcs_msgs, "fcs_messages": fcs_msgs}  # fmt: skip
    if args.json:
        print(json.dumps(out))
    else:
        print(f"network: {out['network_us_per_msg']:.2f} us a message ({sent:,} messages, "
              f"{args.gers} GERs); FCS: {out['fcs_us_per_msg']:.2f} us a message "
              f"({fcs_msgs:,} messages, {args.exchanges} exchanges); best of {args.repeat}, CPU")  # fmt: skip


if __name__ == "__main__":
    main()
