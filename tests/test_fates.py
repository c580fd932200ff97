"""The links' draws made ahead (ger_abm.fates): a link's own draws, bit for bit."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ger_abm.engine.linkspec import LinkSpec
from ger_abm.engine.network import Link
from ger_abm.fates import LinkDraws


@pytest.mark.parametrize("jitter, scale", [("exponential", 5.0), ("uniform", 30.0),
                                           ("normal", 7.5), ("none", 0.0),
                                           ("exponential", 0.0)])  # fmt: skip
def test_link_draws_are_the_link_s_own(jitter: str, scale: float) -> None:
    """``LinkDraws`` of a copy of a link's generator (pickled, as the pipe carries it) are,
    message after message, the jitter the link adds to its latency and the loss draw it
    compares with its loss: its delays and losses at a loss of 0.4."""
    spec = LinkSpec(latency_ms=20, jitter=jitter, jitter_ms=scale, loss=0.4)
    link = Link(0, 1, spec, np.random.default_rng(17))
    draws = LinkDraws(pickle.loads(pickle.dumps(link.rng)), jitter, scale)
    jits: list[int] = []
    us: list[float] = []
    for k in (1, 7, 64, 300):
        j, u = draws.take(k)
        assert len(j) == len(u) == k
        jits += j
        us += u
    assert all(type(j) is int for j in jits) and all(type(u) is float for u in us)
    for j, u in zip(jits, us, strict=True):
        assert link.draw_fate(0) == (20 + j, u < 0.4)
    assert sum(u < 0.4 for u in us) > 100  # (the loss draws matter)
    if jitter != "none" and scale:
        assert len(set(jits)) > 3
