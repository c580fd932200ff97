"""The links' random draws per message, a pure function of each link's own stream.

A link without a Gilbert-Elliott chain draws, for every message it carries, its jitter
(none, or one draw of its distribution, rounded to whole ms by the send path) and then its
loss draw (one uniform): :meth:`Link.draw_fate <ger_abm.engine.network.Link.draw_fate>`.
Nothing the run decides feeds those draws; only how many messages a link carries, and when,
does.  So the solve worker (:mod:`ger_abm._solve_worker`) draws them ahead, from a copy of
the link's generator handed over (:class:`LinkDraws`), while it has no MMPC problem to
solve, and the engine takes them in order: the same values, bit for bit (the same draws of
the same generator, the same operations).  Pure NumPy (the worker imports neither the engine
nor Mesa nor SimPy).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np


def draw_jitter(rng: np.random.Generator, jitter: str, scale_ms: float) -> float:
    """One draw of a jitter distribution (see :class:`~ger_abm.engine.linkspec.LinkSpec`),
    ms; no draw for none."""
    if jitter == "none" or scale_ms == 0:
        return 0.0
    if jitter == "exponential":
        return float(rng.exponential(scale_ms))
    if jitter == "uniform":
        return float(rng.uniform(0.0, scale_ms))
    return float(abs(rng.normal(0.0, scale_ms)))


def jitter_draw(rng: np.random.Generator, jitter: str, scale_ms: float) -> Callable[[], float] | None:
    """:func:`draw_jitter` of one distribution as a function of no argument, or None for
    no jitter (no draw): the same draws from the same stream, bit for bit, with less work
    per message.  NumPy's ``exponential(s)`` is ``s * standard_exponential()``,
    ``uniform(0, s)`` is ``0 + (s - 0) * random()`` and ``normal(0, s)`` is
    ``0 + s * standard_normal()`` (``numpy/random/src/distributions``), each one draw of
    the same generator; ``tests/test_network.py`` holds them to :func:`draw_jitter`.  A
    scale that is not a finite number >= 0 (a spec not validated) draws as
    :func:`draw_jitter` does, errors included."""
    if jitter == "none" or scale_ms == 0:
        return None
    ok = isinstance(scale_ms, int | float) and math.isfinite(scale_ms) and scale_ms >= 0
    if not ok:
        return lambda: draw_jitter(rng, jitter, scale_ms)
    s = float(scale_ms)
    if jitter == "exponential":
        std_exp = rng.standard_exponential
        return lambda: std_exp() * s
    if jitter == "uniform":
        rnd, width = rng.random, s - 0.0
        return lambda: 0.0 + width * rnd()
    std_norm = rng.standard_normal
    return lambda: abs(0.0 + s * std_norm())


class LinkDraws:
    """A link's per-message draws from its generator ``rng``, in the link's order: the
    jitter of ``jitter`` / ``scale_ms`` rounded to whole ms (0 without a draw, as the send
    path adds it to the latency), then the loss draw (``rng.random()``, which the send path
    compares with the loss in force)."""

    def __init__(self, rng: np.random.Generator, jitter: str, scale_ms: float) -> None:
        self.rng = rng
        self._draw = jitter_draw(rng, jitter, scale_ms)

    def take(self, count: int) -> tuple[list[int], list[float]]:
        """The next ``count`` messages' draws: (jitters, whole ms), (loss draws)."""
        draw, rnd = self._draw, self.rng.random
        jits: list[int] = []
        us: list[float] = []
        for _ in range(count):
            jits.append(0 if draw is None else round(draw()))
            us.append(rnd())
        return jits, us

    def state(self) -> Any:
        """The generator's state now, before the next draws (:func:`state_of`)."""
        return state_of(self.rng)


def state_of(rng: np.random.Generator) -> Any:
    """The state of ``rng``'s bit generator, small to pickle: a PCG64's four integers (as
    ``default_rng`` makes them), any other's state dict; :func:`set_state` puts it back."""
    bg = rng.bit_generator
    st = bg.state
    if type(bg) is np.random.PCG64:
        return (st["state"]["state"], st["state"]["inc"], st["has_uint32"], st["uinteger"])
    return st


def set_state(rng: np.random.Generator, state: Any) -> None:
    """Put back a state of :func:`state_of`."""
    if isinstance(state, tuple):
        state = {"bit_generator": "PCG64", "state": {"state": state[0], "inc": state[1]},
                 "has_uint32": state[2], "uinteger": state[3]}  # fmt: skip
    rng.bit_generator.state = state
