"""The variation's blocks (ger_abm/variation.py): its draws, its AR(1) stream, and a stream
handed over (to the solve worker) that goes on with the same values."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import ger_abm.variation as variation
from ger_abm.variation import DpStream, VariationDraws, ar1_filter


def _reference(seeds: list[np.random.SeedSequence], n_s: int, blocks: int, sig: np.ndarray,
               gain: np.ndarray, a: np.ndarray) -> list[np.ndarray]:  # fmt: skip
    """The engine's variation as it was written before the stream: one call per GER and
    block, the start draw after the first block's samples, the filter over the block."""
    rngs = [np.random.default_rng(s) for s in seeds]
    state = np.zeros(len(rngs))
    out = []
    for b in range(blocks):
        noise = np.empty((n_s, len(rngs)))
        for i, rng in enumerate(rngs):
            noise[:, i] = rng.standard_normal(n_s)
            if b == 0:
                state[i] = sig[i] * rng.standard_normal()
        block = ar1_filter(noise * gain, a, state)
        state = block[-1].copy()
        out.append(block)
    return out


def _params(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(n)
    sig = rng.uniform(0.0, 20.0, n)
    a = np.where(rng.random(n) < 0.2, 0.0, np.exp(-1.0 / rng.uniform(1.0, 900.0, n)))
    return sig, sig * np.sqrt(1.0 - a**2), a


@pytest.mark.parametrize("n, n_s, blocks, ahead", [(3, 5, 7, 1), (3, 5, 7, 30), (4, 180, 5, 4 * 180 * 2),
                                                   (1, 1, 4, 100), (6, 60, 3, 6 * 60 * 50)])  # fmt: skip
def test_variation_draws_are_the_per_block_calls(n: int, n_s: int, blocks: int, ahead: int,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Each block's draws and the first block's start draw are the values of one call per
    GER and block, in that order, whatever the blocks drawn ahead (and past the end)."""
    monkeypatch.setattr(variation, "DRAWS_AHEAD", ahead)
    seeds = np.random.SeedSequence(5).spawn(n)
    draws = VariationDraws([np.random.default_rng(s) for s in seeds], n_s, blocks)
    ref_rngs = [np.random.default_rng(s) for s in seeds]
    for b in range(blocks + 2):  # two past the scenario's end (a run past it)
        noise, start = draws.block(b == 0)
        want = np.empty((n_s, n))
        want_start = np.empty(n if b == 0 else 0)
        for i, rng in enumerate(ref_rngs):
            want[:, i] = rng.standard_normal(n_s)
            if b == 0:
                want_start[i] = rng.standard_normal()
        assert noise.flags.c_contiguous and noise.shape == (n_s, n)
        assert noise.tobytes() == want.tobytes()
        assert start.tobytes() == want_start.tobytes()


@pytest.mark.parametrize("ahead", [1, 5 * 7 * 3, 5 * 7 * 10])
def test_the_stream_is_the_engine_s_variation(ahead: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """DpStream's blocks and states: those of the loop the engine ran, bit for bit."""
    monkeypatch.setattr(variation, "DRAWS_AHEAD", ahead)
    n, n_s, blocks = 7, 5, 9
    seeds = np.random.SeedSequence(11).spawn(n)
    sig, gain, a = _params(n)
    stream = DpStream([np.random.default_rng(s) for s in seeds], n_s, blocks, sig, gain, a)
    for b, want in enumerate(_reference(seeds, n_s, blocks + 2, sig, gain, a)):
        got = stream.next()
        assert stream.index == b + 1
        assert got.tobytes() == want.tobytes() and stream.state is not None
        assert stream.state.tobytes() == want[-1].tobytes()


@pytest.mark.parametrize("ahead, hand_at, taken", [(1, 1, 3), (1, 4, 1), (5 * 7 * 3, 1, 2),
                                                   (5 * 7 * 3, 4, 5), (5 * 7 * 4, 5, 0)])  # fmt: skip
def test_a_stream_handed_over_goes_on_with_the_same_values(
        ahead: int, hand_at: int, taken: int, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """A copy of the generators (pickled, as the pipe carries them) and the state, handed
    over where nothing is drawn ahead, gives the next blocks; the stream that took them
    goes on from there (drawing past them first): every block the reference's.  Where
    draws are held ahead it cannot be handed over."""
    monkeypatch.setattr(variation, "DRAWS_AHEAD", ahead)
    n, n_s, blocks = 7, 5, 12
    seeds = np.random.SeedSequence(3).spawn(n)
    sig, gain, a = _params(n)
    want = _reference(seeds, n_s, blocks, sig, gain, a)
    stream = DpStream([np.random.default_rng(s) for s in seeds], n_s, blocks, sig, gain, a)
    assert not stream.can_hand_over  # (before the first block: its start draw)
    got = []
    while len(got) < hand_at or not stream.can_hand_over:
        got.append(stream.next())
        if stream.draws.drawn_ahead:
            assert not stream.can_hand_over
    at = stream.index
    assert stream.state is not None
    d = stream.draws
    copy = DpStream(pickle.loads(pickle.dumps(d.rngs)), n_s, at + d.left, sig, gain, a,
                    index=at, state=stream.state.copy())  # fmt: skip
    for _ in range(taken):
        block = copy.next()
        stream.took(block)
        got.append(block)
    assert not stream.can_hand_over or taken == 0
    while len(got) < blocks:
        got.append(stream.next())
    assert [g.tobytes() for g in got] == [w.tobytes() for w in want]
    assert copy.index == at + taken


def test_draws_held_ahead_are_not_skipped() -> None:
    """skip() where blocks are drawn ahead would drop the wrong values: it refuses."""
    draws = VariationDraws([np.random.default_rng(0)], 3, 10)
    draws.block(True)
    draws.block(False)  # a refill: the scenario's other 8 blocks drawn with it
    assert draws.drawn_ahead
    with pytest.raises(RuntimeError, match="ahead"):
        draws.skip(1)
