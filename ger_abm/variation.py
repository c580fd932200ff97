"""The real-time variation dP of the U-layers (SPEC-NOTES (5)): each GER's normal draws from
its own stream, through its AR(1) filter, block by 3-min block.

A block is a pure function of the GERs' streams and their ``sigma`` and ``tau``: nothing the
run decides feeds it.  So the engine's variation process (:meth:`GridModel._variation
<ger_abm.engine.model.GridModel._variation>`) computes it, or takes it from the solve worker
(:mod:`ger_abm._solve_worker`), which computes the blocks ahead of the run while it has no
MMPC problem to solve, from the streams handed over: the same values, bit for bit (the same
draws of the same generators, the same operations).  Pure NumPy (the worker imports neither
the engine nor Mesa nor SimPy).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ger_abm.control._checks import FloatArray

#: Draws of the variation held ahead across the fleet (8 bytes each: 16 MB).
DRAWS_AHEAD = 2_000_000


def ar1_filter(x: FloatArray, a: FloatArray, y_prev: FloatArray) -> FloatArray:
    """The variation's AR(1) filter ``y(t) = a y(t - 1) + x(t)`` down a block's rows.

    ``x`` (samples, n), ``a`` (n,) the coefficients, ``y_prev`` (n,) the state before the
    block's first row.  One vector operation per sample across the whole fleet instead of
    one ``scipy.signal.lfilter`` call per agent; bit for bit the same values as
    ``lfilter([1], [1, -a_i], x[:, i], zi=[a_i y_prev_i])`` (a differential test holds it).
    """
    y = np.empty_like(x)
    prev = np.asarray(y_prev, dtype=float)
    for t in range(x.shape[0]):
        prev = x[t] + a * prev
        y[t] = prev
    return y


class VariationDraws:
    """The variation's normal draws, each GER's from its own generator in its own order:
    its ``n_s`` samples of each 3-min block, and after its first block's samples one draw
    for the AR(1) state's start.  One generator call per GER draws several blocks ahead
    (as many as :data:`DRAWS_AHEAD` values across the fleet hold, at most to the
    scenario's end): a generator's draws in one call are the values of those calls one
    after the other, so every block holds the values of one call per GER and block."""

    def __init__(self, rngs: Sequence[np.random.Generator], n_s: int, blocks: int) -> None:
        self.rngs, self.n_s = list(rngs), n_s
        self.left = max(int(blocks), 1)  # blocks before the scenario's end
        self.ahead = max(DRAWS_AHEAD // max(n_s * len(self.rngs), 1), 1)
        self.buf = np.empty((len(self.rngs), 0))  # (n, blocks drawn x n_s), GER by GER
        self.at = 0  # the next block's first column in buf

    @property
    def drawn_ahead(self) -> bool:
        """Whether values of blocks not yet taken are drawn (the generators stand past
        them), else the generators stand at the next block's first draw."""
        return self.at < self.buf.shape[1]

    def block(self, first: bool) -> tuple[FloatArray, FloatArray]:
        """The next block's draws (n_s, n) and, with ``first``, each GER's draw after
        them (n,) (else an empty array)."""
        n, n_s = len(self.rngs), self.n_s
        if first or self.ahead == 1:  # one block: straight into the block's columns
            noise = np.empty((n_s, n))
            start = np.empty(n if first else 0)
            for i, rng in enumerate(self.rngs):
                noise[:, i] = rng.standard_normal(n_s)
                if first:
                    start[i] = rng.standard_normal()
            self.left -= 1
            return noise, start
        if self.at >= self.buf.shape[1]:
            k = min(self.ahead, max(self.left, 1))
            self.buf = np.empty((n, k * n_s))
            for i, rng in enumerate(self.rngs):
                rng.standard_normal(out=self.buf[i])
            self.at = 0
            self.left -= k
        noise = np.ascontiguousarray(self.buf[:, self.at : self.at + n_s].T)
        self.at += n_s
        return noise, np.empty(0)

    def skip(self, blocks: int) -> None:
        """Draw past ``blocks`` blocks (taken elsewhere from these generators' next draws:
        the values are dropped), where nothing is drawn ahead."""
        if self.drawn_ahead:
            raise RuntimeError("skip() with draws held ahead: the blocks would not be the next")
        if blocks > 0:
            for rng in self.rngs:
                rng.standard_normal(blocks * self.n_s)
            self.left -= blocks


class DpStream:
    """The fleet's variation, block after block: :meth:`next` is block ``index``, (n_s, n)
    kW, ``state`` (n,) the AR(1) state after the last block (None before the first).

    Args:
        rngs: each GER's variation generator (drawn from in place).
        n_s: samples per block.
        blocks: the scenario's blocks (how far ahead draws may go; more may be taken).
        sig: (n,) each GER's sigma, kW (the first block's state starts in the stationary
            distribution: ``sig`` times a draw).
        gain: (n,) ``sig sqrt(1 - a^2)``; a: (n,) the AR(1) coefficients.
        index, state: where the stream stands (a stream handed over: its generators stand
            at block ``index``'s first draw, nothing drawn ahead).
    """

    def __init__(self, rngs: Sequence[np.random.Generator], n_s: int, blocks: int,
                 sig: FloatArray, gain: FloatArray, a: FloatArray, index: int = 0,
                 state: FloatArray | None = None) -> None:  # fmt: skip
        self.draws = VariationDraws(rngs, n_s, blocks - index)
        self.sig, self.gain, self.a = sig, gain, a
        self.index, self.state = index, state
        self.owed = 0  # blocks taken from elsewhere that these generators have not drawn

    @property
    def can_hand_over(self) -> bool:
        """Whether the generators stand at the next block's first draw (past the first
        block, nothing drawn ahead, nothing owed): a copy of them goes on from there."""
        return self.index > 0 and not self.draws.drawn_ahead and not self.owed

    def next(self) -> FloatArray:
        """Block ``index`` (a new array), and the state after it."""
        if self.owed:  # blocks taken elsewhere: their draws made and dropped first
            self.draws.skip(self.owed)
            self.owed = 0
        first = self.index == 0
        noise, start = self.draws.block(first)
        if first:  # start in the stationary distribution
            self.state = self.sig * start
        assert self.state is not None
        block = ar1_filter(noise * self.gain, self.a, self.state)
        self.state = block[-1].copy()
        self.index += 1
        return block

    def took(self, block: FloatArray) -> None:
        """Block ``index`` came from elsewhere (a copy of these generators, from where they
        stand): the stream moves past it without drawing (until :meth:`next` needs to)."""
        self.state = np.array(block[-1], dtype=float)
        self.index += 1
        self.owed += 1


__all__ = ["DRAWS_AHEAD", "DpStream", "VariationDraws", "ar1_filter"]
