"""The clock: integer ms, named priorities, the processes' periods, message timing."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.engine import GridModel, Kernel, LinkSpec, Message, MessageNetwork, Priority
from tests.engine_helpers import random_scenario


def test_integer_clock_and_priorities() -> None:
    k = Kernel()
    seen: list[tuple[str, int]] = []
    k.call_at(100, Priority.MESSAGE, lambda: seen.append(("message", k.now_ms)))
    k.call_at(100, Priority.MMPC, lambda: seen.append(("mmpc", k.now_ms)))
    k.call_at(100, Priority.TRACKING, lambda: seen.append(("tracking", k.now_ms)))
    k.call_at(100, Priority.MEASURE, lambda: seen.append(("measure", k.now_ms)))

    def ten_steps():  # ten 0.1 s steps end at exactly 1000 ms
        for _ in range(10):
            yield k.timeout(100, Priority.INTEGRATION)
        seen.append(("end", k.now_ms))

    k.process(ten_steps())
    k.run(2000)
    assert seen[:4] == [("measure", 100), ("mmpc", 100), ("tracking", 100), ("message", 100)]
    assert seen[-1] == ("end", 1000)
    assert isinstance(k.env.now, int)
    with pytest.raises(ValueError, match=r"delay_ms = 0\.5"):
        k.timeout(0.5)  # type: ignore[arg-type]
    # a NumPy integer is refused with the same error, not the compiled build's TypeError
    import numpy as np

    with pytest.raises(ValueError, match=r"delay_ms = np\.int64\(5\)|delay_ms = 5"):
        k.timeout(np.int64(5))
    assert k.timeout(5, 30) is not None  # a priority as a plain int, as call_at takes one


def test_process_periods() -> None:
    sc = random_scenario(1, n=4, duration_ms=2_700_000)
    model = GridModel(sc)
    t_mmpc: list[int] = []
    t_track: list[int] = []
    run_mmpc, run_tracking = model.run_mmpc, model.run_tracking
    model.run_mmpc = lambda a=None, k=None: (  # type: ignore[method-assign]
        t_mmpc.append(model.kernel.now_ms), run_mmpc(a, k))[1]  # fmt: skip
    model.run_tracking = lambda a=None, k=None: (  # type: ignore[method-assign]
        t_track.append(model.kernel.now_ms), run_tracking(a, k))[1]  # fmt: skip
    model.run()
    assert t_mmpc == [0, 900_000, 1_800_000]
    assert t_track == list(range(0, 2_700_000, 180_000))
    assert all(isinstance(t, int) for t in t_mmpc + t_track)


@pytest.mark.parametrize("jitter", ["none", "exponential", "uniform", "normal"])
def test_message_arrives_at_send_time_plus_delay(jitter: str) -> None:
    k = Kernel()
    spec = LinkSpec(latency_ms=37, jitter=jitter, jitter_ms=11.0)
    net = MessageNetwork(k, [(0, 1)], [spec], [np.random.default_rng(3)])
    arrivals: list[tuple[int, Message]] = []
    net.handlers[1] = lambda m: arrivals.append((k.now_ms, m))
    net.handlers[0] = lambda m: arrivals.append((k.now_ms, m))
    delays: dict[int, int] = {}

    def sender():
        for n in range(50):
            yield k.timeout(13 + n, Priority.TRACKING)
            msg = Message("pc", n % 2, 1 - n % 2, k.now_ms, 0, float(n))
            d = net.send(msg)
            assert d is not None and d >= 37
            delays[n] = d

    k.process(sender())
    k.run(100_000)
    assert len(arrivals) == 50
    for t, msg in arrivals:
        assert t == msg.sent_ms + delays[int(msg.value)]


def test_loss_and_down_links_deliver_nothing() -> None:
    k = Kernel()
    specs = [LinkSpec(loss=1.0), LinkSpec(down=((0, 1_000),))]
    net = MessageNetwork(k, [(0, 1), (1, 2)], specs, [np.random.default_rng(s) for s in (1, 2)])
    got: list[Message] = []
    for i in range(3):
        net.handlers[i] = got.append
    assert net.send(Message("pc", 0, 1, 0, 0, 1.0)) is None
    assert net.send(Message("pc", 1, 2, 0, 0, 1.0)) is None
    k.run(5_000)
    assert got == []
    t = net.totals()
    assert (t["sent"], t["lost"], t["dropped_down"], t["delivered"]) == (2, 1, 1, 0)


class _OneEventPerCallback(Kernel):
    """The kernel before callbacks shared events: one SimPy event per ``call_at``."""

    def call_at(self, time_ms, priority, callback):  # type: ignore[no-untyped-def]
        from ger_abm.engine.kernel import _At

        self._scheduled += 1
        ev = _At(self.env, time_ms - self.env.now, priority)
        ev.callbacks.append(lambda _ev: callback())


def _script(kernel: Kernel, ops: list[tuple[int, int, int, int]], seen: list[int]) -> None:
    """Schedule ``ops`` (kind, time, priority, children): kind 0 a callback, 1 a process
    timeout; a callback schedules ``children`` more at its own instant (at its priority, a
    later or an earlier one) when it runs.  ``seen`` gets the op indices in the order they run."""
    prios = [Priority.MESSAGE, Priority.DEADLINE, Priority.INTEGRATION]
    counter = iter(range(len(ops), 10**6))

    def callback(tag: int, children: int, prio: int) -> None:
        seen.append(tag)
        for c in range(children):
            child = (prio + c) % 3  # at its priority, a later one, or an earlier one whose
            # callbacks have run (a new event at that (time, priority), after them)
            kernel.call_at(kernel.now_ms, prios[child],
                           functools.partial(callback, next(counter), 0, child))  # fmt: skip

    def waiter(tag: int, delay: int, prio: int):  # type: ignore[no-untyped-def]
        yield kernel.timeout(delay, prios[prio])
        seen.append(tag)

    for tag, (kind, t, prio, children) in enumerate(ops):
        if kind == 0:
            kernel.call_at(t, prios[prio], functools.partial(callback, tag, children, prio))
        else:
            kernel.process(waiter(tag, t, prio))
    kernel.run(10**6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.integers(0, 3), st.integers(0, 2),
                          st.integers(0, 3)), max_size=40))  # fmt: skip
def test_callbacks_sharing_an_event_run_in_the_order_of_one_event_each(
    ops: list[tuple[int, int, int, int]],
) -> None:
    """Differential: callbacks and process timeouts at a few (time, priority) pairs, some
    callbacks scheduling more at their own instant, run in the same order as on a kernel
    with one SimPy event per callback, and are counted alike."""
    shared, each = Kernel(), _OneEventPerCallback()
    seen_shared: list[int] = []
    seen_each: list[int] = []
    _script(shared, ops, seen_shared)
    _script(each, ops, seen_each)
    assert seen_shared == seen_each
    assert shared.events_scheduled() == each.events_scheduled()


def test_a_thousand_callbacks_at_one_instant_are_one_event() -> None:
    k = Kernel()
    seen: list[int] = []
    for i in range(1000):
        k.call_at(500, Priority.DEADLINE, functools.partial(seen.append, i))
        k.call_at(400 + i, Priority.MESSAGE, lambda: None)  # between them, at other instants
    assert len(k.env._queue) == 1 + 1000  # type: ignore[attr-defined]
    k.run(2000)
    assert seen == list(range(1000)) and k.events_scheduled() == 2000


@pytest.mark.parametrize("latency_ms", [0, 20])
def test_a_run_on_shared_events_equals_one_on_an_event_per_callback(
    latency_ms: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Bit for bit, with instant links (a deadline's messages delivered at its instant, at
    an earlier priority) and with jittered ones."""
    import dataclasses

    import ger_abm.engine.model as model_mod

    sc = random_scenario(21, n=6, duration_ms=3_600_000, sigma_kw=40.0)
    link = LinkSpec(latency_ms=latency_ms, jitter="none" if latency_ms == 0 else "uniform",
                    jitter_ms=0.0 if latency_ms == 0 else 10.0)  # fmt: skip
    sc = dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, link=link) for e in sc.edges))
    shared = GridModel(sc).run()
    monkeypatch.setattr(model_mod, "Kernel", _OneEventPerCallback)
    each = GridModel(sc).run()
    assert shared.events == each.events
    for name in ("e_b_kwh", "p_b_kw", "edge_kw", "mp_c_kw", "p_c_kw"):
        np.testing.assert_array_equal(getattr(shared, name), getattr(each, name), err_msg=name)
    assert shared.messages == each.messages
