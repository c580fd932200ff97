"""The fleet's state as arrays indexed by agent, and its energy-level integration.

Between two events every GER's buffer power is set by the DC-bus balance (the B-layer
regulates the bus and takes the imbalance, SPEC-NOTES (1)):

    P_B = -(P_U + sum of port powers into the GER)

with ``P_U = -sum P_ref + p_u_var + dP`` (SPEC-NOTES' (5): the medium-time forecast, the
short-term variation the MMPC knows, and the real-time variation ``dP`` sampled by the
variation process).  Within one sample period the powers are constant, so the energy
recursion (6)-(7) is exact over it: ``E -= dt * (max(P_B,0)/eta_dis + min(P_B,0)*eta_ch)``.

Where the buffer cannot follow (``|P_B| > P_BN``, or ``E`` would leave ``[E_min, E_max]``),
it delivers what it can and the rest is **curtailed** (load shed or generation spilled) and
counted, so that the ledger ``in = stored + losses + curtailed`` always closes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from mypy_extensions import mypyc_attr

from ger_abm.control._checks import FloatArray
from ger_abm.variation import ar1_filter  # noqa: F401  (the variation's, re-exported)

KWMS_PER_KWH = 3_600_000.0
#: The route of :meth:`Fleet._deliverable`'s bound crossings: None, the cheapest by
#: :func:`_route`'s estimate; or "python", "across" or "runs" (the tests force each).
_ROUTE: str | None = None
#: Runs a GER's crossings may take in :meth:`Fleet._in_runs` before the rest of its
#: block is stepped in Python floats (a demand that flips across a bound every sample).
_MAX_RUNS = 12
#: GERs per column chunk of a multi-sample :meth:`Fleet.advance`: its (samples, GERs)
#: temporaries stay in a core's cache (a 3-min block of 1,000 GERs: 180 x 256 x 8 bytes
#: a temporary, against 1.4 MB unchunked).
_CHUNK = 256
#: Crossing GERs from which :func:`_parked` takes those held on a bound first (fewer go
#: straight to their route: the test costs more than it saves them).
_PARK_FROM = 4
#: Columns from which :func:`_cumrows` adds a row at a time rather than calling np.cumsum.
_ROWS_FROM = 192


def _route(samples: int, gers: int) -> str:
    """The cheapest route for ``gers`` GERs crossing a bound within ``samples`` samples,
    by estimates of their cost (us, measured on one core): Python floats ~1.5 a GER and
    0.25 a sample of it; across the GERs ~23 a sample; in runs ~28 a GER (a few runs
    each) whatever its samples."""
    python = gers * (1.5 + 0.25 * samples)
    across = 2.0 + 23.0 * samples
    runs = 28.0 * gers
    if python <= across and python <= runs:
        return "python"
    return "across" if across <= runs else "runs"


def _colsum(x: FloatArray) -> FloatArray:
    """``x.sum(axis=0)`` of (S, n), to the bit: numpy adds the rows to a start of 0.0, so
    one row's sum is the row plus 0.0 (a -0.0 becomes 0.0), without the reduction's cost."""
    return x[0] + 0.0 if x.shape[0] == 1 else np.asarray(x.sum(axis=0))


def _wsum(w: FloatArray, x: FloatArray) -> FloatArray:
    """``(w[:, None] * x).sum(axis=0)``: each GER's samples weighted by their spans, summed
    (:func:`_colsum`)."""
    return w[0] * x[0] + 0.0 if w.size == 1 else np.asarray((w[:, None] * x).sum(axis=0))


def _cumrows(x: FloatArray) -> FloatArray:
    """``np.cumsum(x, axis=0)`` of (S, n), to the bit: from :data:`_ROWS_FROM` columns on,
    the running sum down the rows one row added at a time (numpy's accumulation is that
    recurrence; along the strided axis it ran about three times slower than a row at a
    time at (180, 1,000), and faster below about 200 columns)."""
    if x.shape[1] < _ROWS_FROM:
        return np.cumsum(x, axis=0)
    out = np.empty_like(x)
    if x.shape[0]:
        out[0] = x[0]
    for s in range(1, x.shape[0]):
        np.add(out[s - 1], x[s], out=out[s])
    return out


def _chunks(n: int) -> list[slice]:
    """Column chunks of :data:`_CHUNK` GERs covering ``0..n``; none of a single column
    unless ``n`` is 1 (numpy sums a single column's rows pairwise, another order than the
    row by row of wider arrays: :func:`_colsum`)."""
    starts = list(range(0, n, _CHUNK))
    if len(starts) > 1 and n - starts[-1] < 2:
        starts.pop()
    return [slice(a, b) for a, b in zip(starts, [*starts[1:], n], strict=True)]


def _parked(p_b: FloatArray, cols: np.ndarray, w: FloatArray, d: FloatArray,
            par: tuple[FloatArray, ...]) -> np.ndarray:  # fmt: skip
    """The crossing GERs ``cols`` that start on a bound and stay on it the whole span
    (a buffer full or empty that the bus keeps pushing past it): their powers as
    :meth:`Fleet._in_runs` steps them, for all of them at once, in place; returns the
    others.  ``d`` (S, len(cols)): each sample's drain at its power as it stands, kWh.

    A run on a bound (as in :meth:`Fleet._in_runs`): every sample would either cross it,
    and then delivers ``(e - bound) ...``, or leave the energy on it; the same tests and
    the same arithmetic per element, so the same bits.  A zero energy counts as on its
    bound only as +0.0 on a +0.0 bound, as there."""
    e, lo, hi = par[0][cols], par[1][cols], par[2][cols]
    plus = ~np.signbit(e)
    on_lo = (e == lo) & ((e != 0.0) | (plus & ~np.signbit(lo)))
    on_hi = (e != lo) & (e == hi) & ((e != 0.0) | (plus & ~np.signbit(hi)))
    if not (on_lo.any() or on_hi.any()):
        return cols
    x = e - d  # (S, k) the energy each sample would leave
    below, above = x < lo, x > hi
    cut_lo = below
    stay_lo = cut_lo | ((x == lo) & ~above)
    cut_hi = ~below & above
    stay_hi = cut_hi | ((x == hi) & ~below)
    held_lo = on_lo & stay_lo.all(axis=0)
    held_hi = on_hi & stay_hi.all(axis=0)
    held = held_lo | held_hi
    if not held.any():
        return cols
    for mask, cut, bound, scale in ((held_lo, cut_lo, lo, par[5]), (held_hi, cut_hi, hi, None)):
        k = np.flatnonzero(mask)
        if not k.size:
            continue
        rows, at = np.nonzero(cut[:, k])  # (samples, position in k) of every cut
        j = k[at]
        g = cols[j]
        base = (e[j] - bound[j]) * KWMS_PER_KWH / w[rows]
        p_b[rows, g] = base * scale[g] if scale is not None else base / par[4][g]
    return cols[~held]


@dataclass
class Ledger:
    """Energy crossing each GER's boundary, kWh, integrated once, here.

    ``u_in + port_in + ext_in = stored + losses + curtailed`` per GER, where ``curtailed``
    is signed (> 0: surplus spilled, < 0: load shed).
    """

    u_in: FloatArray
    port_in: FloatArray
    ext_in: FloatArray
    losses: FloatArray
    curtailed: FloatArray
    e_start: FloatArray

    @classmethod
    def zeros(cls, e_start: FloatArray) -> Ledger:
        n = e_start.size
        z = [np.zeros(n) for _ in range(5)]
        return cls(z[0], z[1], z[2], z[3], z[4], e_start.copy())

    def residual(self, e_now: FloatArray) -> FloatArray:
        """(n,) kWh: in - stored - losses - curtailed (0 up to rounding)."""
        stored = e_now - self.e_start
        return self.u_in + self.port_in + self.ext_in - stored - self.losses - self.curtailed

    def network_residual(self, e_now: FloatArray, bus_stored: FloatArray) -> float:
        """kWh: the whole network's in - stored - losses - curtailed (ports between GERs
        cancel), every term of every GER summed exactly (``math.fsum``): what is left is
        the per-GER integrations' own rounding, not the summation's over N GERs, whose
        error grows with N and the terms' size (a float sum of 1,000 GERs' day-long terms
        loses ~1e-9 kWh to it)."""
        stored = e_now - self.e_start
        terms = (self.u_in, self.ext_in, self.port_in, -stored, -bus_stored, -self.losses,
                 -self.curtailed)  # fmt: skip
        return math.fsum(np.concatenate([np.asarray(t, dtype=float).ravel() for t in terms]))


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
@dataclass
class Fleet:
    """Arrays of the whole fleet and the exact energy-level integrator.

    Attributes:
        e_b: (n,) kWh buffer energy.
        edges: (m, 2) the GERs (u, v) of each edge: edge powers are "into u" (so out of
            v); the port powers into each GER are summed per edge end (``np.bincount``,
            work proportional to m, nothing of size n x m).
        port_sched: (m,) kW, MMPC port powers on the edges, into u.
        port_comp: (m,) kW, compensation (FCS) powers on the edges, into u.
        ext: (n,) kW, external (grid) port power into each GER.
        p_u_plan: (n,) kW, U-layer power without the real-time variation.
        sample_ms: the variation's sample period, ms.
    """

    e_b: FloatArray
    e_min: FloatArray
    e_max: FloatArray
    p_bn: FloatArray
    eta_ch: FloatArray
    eta_dis: FloatArray
    edges: np.ndarray
    sample_ms: int
    port_sched: FloatArray = field(init=False)
    port_comp: FloatArray = field(init=False)
    ext: FloatArray = field(init=False)
    p_u_plan: FloatArray = field(init=False)
    ledger: Ledger = field(init=False)
    t_last: int = 0
    block_t0: int = 0
    block_dp: FloatArray = field(init=False)  # (S, n) kW, the current block's samples
    acc_p_b: FloatArray = field(init=False)  # kW*ms since the last reset
    acc_dp: FloatArray = field(init=False)
    acc_ms: int = 0
    _ends: np.ndarray = field(init=False, repr=False)  # (2m,) u0, v0, u1, v1, ...

    def __post_init__(self) -> None:
        n = self.e_b.size
        self.edges = np.asarray(self.edges, dtype=np.intp).reshape(-1, 2)
        m = self.edges.shape[0]
        if m and (self.edges.min() < 0 or self.edges.max() >= n):
            raise ValueError(f"edges name GERs outside 0..{n - 1}")
        self._ends = self.edges.ravel()
        self.port_sched = np.zeros(m)
        self.port_comp = np.zeros(m)
        self.ext = np.zeros(n)
        self.p_u_plan = np.zeros(n)
        self.ledger = Ledger.zeros(self.e_b)
        self.block_dp = np.zeros((1, n))
        self.acc_p_b = np.zeros(n)
        self.acc_dp = np.zeros(n)

    @property
    def n(self) -> int:
        return int(self.e_b.size)

    @property
    def m(self) -> int:
        return int(self.edges.shape[0])

    def port_in(self) -> FloatArray:
        """(n,) kW, total port power into each GER: each GER's edges summed in edge order
        (+ at the first end, - at the second), as a sparse incidence matrix times the edge
        powers would, in O(m)."""
        flow = self.port_sched + self.port_comp
        signed = np.empty(2 * flow.size)
        signed[0::2] = flow
        signed[1::2] = -flow
        return np.asarray(np.bincount(self._ends, weights=signed, minlength=self.n), dtype=float)

    def buffer_demand(self, dp: FloatArray, port_in: FloatArray | None = None) -> FloatArray:
        """P_B the bus asks of the buffer for U-layer variation(s) ``dp`` (..., n), kW
        (``port_in``: :meth:`port_in`, if the caller has it already)."""
        ports = self.port_in() if port_in is None else port_in
        return self._demand(self.p_u_plan + dp, ports)

    def _demand(self, u: FloatArray, ports: FloatArray) -> FloatArray:
        """:meth:`buffer_demand` from the U-layer's power ``u`` = ``p_u_plan + dp``."""
        return -(u + ports + self.ext)

    def new_block(self, t0_ms: int, dp: FloatArray) -> None:
        """Start a block of variation samples at ``t0_ms`` (the fleet must be advanced to it)."""
        if t0_ms != self.t_last:
            raise RuntimeError(f"new_block at {t0_ms} ms but the fleet is at {self.t_last} ms")
        self.block_t0 = t0_ms
        self.block_dp = np.atleast_2d(dp)

    def current_dp(self) -> FloatArray:
        """(n,) kW, the variation sample in force now."""
        s = min((self.t_last - self.block_t0) // self.sample_ms, self.block_dp.shape[0] - 1)
        return np.asarray(self.block_dp[s])

    def advance(self, t_ms: int) -> None:
        """Integrate from the last time to ``t_ms`` with the powers in force, exactly.

        A span within one variation sample (an event between two samples) is one row of
        arithmetic across the fleet (:meth:`_advance_within`); a longer one is integrated
        in chunks of :data:`_CHUNK` GERs, whose (samples, GERs) temporaries stay in a
        core's cache (the same operations on every element: the same bits)."""
        if not self._moves_to(t_ms):
            return
        dt = self.sample_ms
        s0 = (self.t_last - self.block_t0) // dt
        if (t_ms - self.block_t0 - 1) // dt == s0:  # the span lies within sample s0
            self._advance_within(t_ms, s0)
            return
        _, _, w, dp = self._pieces(t_ms)
        ports = self.port_in()
        n = self.n
        e_new = np.empty(n)
        for sl in _chunks(n):
            self._advance_cols(sl, w, dp, ports, e_new)
        self.e_b = e_new
        led = self.ledger
        span = float(w.sum())
        led.port_in += span * ports / KWMS_PER_KWH
        led.ext_in += span * self.ext / KWMS_PER_KWH
        self.acc_ms += int(span)
        self.t_last = t_ms

    def _advance_cols(self, sl: slice, w: FloatArray, dp: FloatArray, ports: FloatArray,
                      e_new: FloatArray) -> None:  # fmt: skip
        """:meth:`advance` of the GERs ``sl`` over the samples ``dp`` (S, n) with spans
        ``w`` (S,): their energy into ``e_new``, their ledger and averages booked."""
        u = self.p_u_plan[sl] + dp[:, sl]  # (S, C) the U-layer's power
        demand = -(u + ports[sl] + self.ext[sl])  # (:meth:`_demand`)
        par = self._params(sl)
        p_b, drain, drain_w = self._deliver(demand, w, par)
        e_new[sl] = np.clip(par[0] - _colsum(drain_w) / KWMS_PER_KWH, par[1], par[2])
        led = self.ledger
        led.u_in[sl] += _wsum(w, u) / KWMS_PER_KWH
        led.losses[sl] += _wsum(w, drain - p_b) / KWMS_PER_KWH
        led.curtailed[sl] += _wsum(w, p_b - demand) / KWMS_PER_KWH
        self.acc_p_b[sl] += _wsum(w, p_b)
        self.acc_dp[sl] += _wsum(w, dp[:, sl])

    def _advance_within(self, t_ms: int, s0: int) -> None:
        """:meth:`advance` over a span within variation sample ``s0``: the multi-sample
        route's operations on its one row (the same bits), without its pieces."""
        rows = self.block_dp.shape[0]
        dp = self.block_dp[s0 if s0 < rows else rows - 1]  # (past its last sample: held)
        span = float(t_ms - self.t_last)
        ports = self.port_in()
        u = self.p_u_plan + dp
        demand = self._demand(u, ports)
        p_2d, drain_2d, drain_w_2d = self._deliver(demand[None, :], np.array([span]),
                                                   self._params())  # (_deliver_row's)
        p_b, drain, drain_w = p_2d[0], drain_2d[0], drain_w_2d[0]
        self.e_b = np.clip(self.e_b - (drain_w + 0.0) / KWMS_PER_KWH, self.e_min,
                           self.e_max)  # fmt: skip
        led = self.ledger
        led.u_in += (span * u + 0.0) / KWMS_PER_KWH  # (:func:`_wsum` of one row)
        led.port_in += span * ports / KWMS_PER_KWH
        led.ext_in += span * self.ext / KWMS_PER_KWH
        led.losses += (span * (drain - p_b) + 0.0) / KWMS_PER_KWH
        led.curtailed += (span * (p_b - demand) + 0.0) / KWMS_PER_KWH
        self.acc_p_b += span * p_b + 0.0
        self.acc_dp += span * dp + 0.0
        self.acc_ms += int(span)
        self.t_last = t_ms

    def _params(self, sl: slice | None = None) -> tuple[FloatArray, ...]:
        """The GERs ``sl``'s energy, bounds, ratings and efficiencies (views; None: all,
        the arrays themselves): ``(e_b, e_min, e_max, p_bn, eta_ch, eta_dis)``, as
        :meth:`_deliver` reads them."""
        if sl is None:
            return self.e_b, self.e_min, self.e_max, self.p_bn, self.eta_ch, self.eta_dis
        return (self.e_b[sl], self.e_min[sl], self.e_max[sl], self.p_bn[sl], self.eta_ch[sl],
                self.eta_dis[sl])  # fmt: skip

    def _moves_to(self, t_ms: int) -> bool:
        """Whether ``t_ms`` lies ahead (an error if it lies behind)."""
        if t_ms < self.t_last:
            raise RuntimeError(f"advance to {t_ms} ms but the fleet is at {self.t_last} ms")
        return t_ms > self.t_last

    def _pieces(self, t_ms: int) -> tuple[np.ndarray, np.ndarray, FloatArray, FloatArray]:
        """The variation samples between now and ``t_ms``: their start and end relative to
        the block (ms), the part of each inside the span (ms, float) and the samples (S, n)."""
        dt = self.sample_ms
        rel0, rel1 = self.t_last - self.block_t0, t_ms - self.block_t0
        s0, s1 = rel0 // dt, -(-rel1 // dt)  # samples touched: [s0, s1)
        starts = np.arange(s0, s1) * dt
        ends = np.minimum(starts + dt, rel1)
        w = (ends - np.maximum(starts, rel0)).astype(float)
        rows = self.block_dp.shape[0]
        if s1 <= rows and self.block_dp.flags.c_contiguous:  # its rows, a view (no copy)
            dp = self.block_dp[s0:s1]
        else:  # past its last sample, which holds
            dp = self.block_dp[np.minimum(np.arange(s0, s1), rows - 1)]
        return starts, ends, w, np.asarray(dp)

    def _deliverable(self, demand: FloatArray, w: FloatArray) -> FloatArray:
        """The buffer power each sample can really deliver: rating, then energy bounds.

        Within a sample the power is constant; where the energy would cross a bound, the
        sample's power is reduced so that the energy lands on the bound (the same energy,
        and so the same losses, as full power until the bound and zero after).
        """
        return self._deliver(demand, w, self._params())[0]

    def _deliver(
        self, demand: FloatArray, w: FloatArray, par: tuple[FloatArray, ...]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`_deliverable`'s powers (S, C) kW, and with them their drain on the
        buffers (S, C) kW and the drain times each sample's span ``w`` (S, C) kW ms, as
        :meth:`advance` reads them; for the GERs whose :meth:`_params` are ``par``."""
        if w.size == 1 and _ROUTE is None:  # one sample: its row's route
            row = self._deliver_row(demand[0], float(w[0]), par)
            return row[0][None, :], row[1][None, :], row[2][None, :]
        e_b, e_min, e_max, p_bn, eta_ch, eta_dis = par
        p_b = np.clip(demand, -p_bn, p_bn)
        # np.where(p_b > 0, p_b / eta_dis, p_b * eta_ch), the division only where it is kept
        drain = p_b * eta_ch
        np.divide(p_b, eta_dis, out=drain, where=p_b > 0)
        drain_w = drain * w[:, None]
        # Whether any sample's energy ``e_b - cumsum / K`` leaves the bounds, per GER: that
        # of its lowest and highest.  The energy is monotone in the cumulative drain (each
        # operation rounds monotonically), so the lowest is the one of the largest drain,
        # to the bit; fmin / fmax pass over NaN as the comparisons do.
        if w.size == 1:
            low = high = e_b - drain_w[0] / KWMS_PER_KWH
        else:
            drained = _cumrows(drain_w)
            low = e_b - np.fmax.reduce(drained, axis=0) / KWMS_PER_KWH
            high = e_b - np.fmin.reduce(drained, axis=0) / KWMS_PER_KWH
        cols = np.flatnonzero((low < e_min - 1e-12) | (high > e_max + 1e-12))
        if not cols.size:
            return p_b, drain, drain_w
        # The GERs whose path leaves the bounds, sample by sample.  Three routes, chosen by
        # their cost: one GER at a time in Python floats; one sample at a time across all
        # of them; or one GER at a time in runs of samples (a run where its energy stays
        # within its bounds, or stays on a bound).  All do the same operations in the same
        # order per GER (IEEE doubles either way): the powers are bit for bit those of the
        # sequential route (a differential test holds it).
        rest = cols
        if w.size > 1 and cols.size >= _PARK_FROM and _ROUTE is None:  # held all along: at once
            rest = _parked(p_b, cols, w, drain_w[:, cols] / KWMS_PER_KWH, par)
        route = _ROUTE or _route(w.size, rest.size)
        if rest.size:
            if route == "across":
                self._across(p_b, rest, w, par)
            elif route == "runs":
                self._in_runs(p_b, rest, w, drain_w[:, rest] / KWMS_PER_KWH, par)
            else:
                self._one_at_a_time(p_b, rest, w, par)
        sub = p_b[:, cols]
        d = np.where(sub > 0, sub / eta_dis[cols], sub * eta_ch[cols])
        drain[:, cols] = d
        drain_w[:, cols] = d * w[:, None]
        return p_b, drain, drain_w

    @staticmethod
    def _deliver_row(demand: FloatArray, span: float, par: tuple[FloatArray, ...]
                     ) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
        """:meth:`_deliver` of one sample of span ``span`` ms, on rows (C,): the same
        operations on every element, so the same bits (a span between two events within a
        variation sample, most of a run's advances, often with a few buffers held on a
        bound).  The energy a crossing GER would reach, ``e - d``, is the bound test's own
        ``low`` (the same two operations); only the powers a bound cuts are computed again,
        and their drain (the others' is the one they have)."""
        e_b, e_min, e_max, p_bn, eta_ch, eta_dis = par
        p_b = np.clip(demand, -p_bn, p_bn)
        drain = p_b * eta_ch  # (as :meth:`_deliver`: the division only where it is kept)
        np.divide(p_b, eta_dis, out=drain, where=p_b > 0)
        drain_w = drain * span
        low = e_b - drain_w / KWMS_PER_KWH
        cols = np.flatnonzero((low < e_min - 1e-12) | (low > e_max + 1e-12))
        if not cols.size:
            return p_b, drain, drain_w
        # :meth:`_across` (and :meth:`_one_at_a_time`) on one sample: d = drain_w / K, so
        # e - d is low; a sample below E_min delivers (e - lo) K / w eta_dis, one above
        # E_max (e - hi) K / w / eta_ch, the others what they asked.
        e, x, lo, hi = e_b[cols], low[cols], e_min[cols], e_max[cols]
        below = x < lo
        above = ~below & (x > hi)
        cut = below | above
        if not cut.any():  # (within the bound test's 1e-12 only)
            return p_b, drain, drain_w
        g = cols[cut]
        e, lo, hi, below = e[cut], lo[cut], hi[cut], below[cut]
        ed, ec = eta_dis[g], eta_ch[g]
        p = np.where(below, (e - lo) * KWMS_PER_KWH / span * ed,
                     (e - hi) * KWMS_PER_KWH / span / ec)  # fmt: skip
        p_b[g] = p
        d = np.where(p > 0, p / ed, p * ec)
        drain[g] = d
        drain_w[g] = d * span
        return p_b, drain, drain_w

    def _across(self, p_b: FloatArray, cols: np.ndarray, w: FloatArray,
                par: tuple[FloatArray, ...]) -> None:  # fmt: skip
        """:meth:`_deliverable`'s bound crossings of GERs ``cols``, in place, one sample at
        a time across all of them."""
        e = par[0][cols].copy()
        lo, hi = par[1][cols], par[2][cols]
        e_dis, e_ch = par[5][cols], par[4][cols]
        for s in range(p_b.shape[0]):
            p = p_b[s, cols]
            d = np.where(p > 0, p / e_dis, p * e_ch) * w[s] / KWMS_PER_KWH
            low = e - d < lo
            high = ~low & (e - d > hi)
            p = np.where(low, (e - lo) * KWMS_PER_KWH / w[s] * e_dis,
                         np.where(high, (e - hi) * KWMS_PER_KWH / w[s] / e_ch, p))  # fmt: skip
            d = np.where(low, e - lo, np.where(high, e - hi, d))
            p_b[s, cols] = p
            e = e - d

    def set_p_bn(self, p_bn: FloatArray) -> None:
        """The buffers' ratings now, kW (a B-layer converter fault lowers one)."""
        self.p_bn = np.asarray(p_bn, dtype=float).copy()

    def _one_at_a_time(self, p_b: FloatArray, cols: np.ndarray, w: FloatArray,
                       par: tuple[FloatArray, ...]) -> None:  # fmt: skip
        """:meth:`_deliverable`'s bound crossings of GERs ``cols``, in place, one GER and
        one sample at a time, in Python floats."""
        ws = w.tolist()
        e_b, e_min, e_max, _, eta_ch, eta_dis = par
        for i in cols.tolist():
            e, lo, hi = float(e_b[i]), float(e_min[i]), float(e_max[i])
            e_dis, e_ch = float(eta_dis[i]), float(eta_ch[i])
            col = p_b[:, i].tolist()
            for s, p in enumerate(col):
                d = (p / e_dis if p > 0 else p * e_ch) * ws[s] / KWMS_PER_KWH
                if e - d < lo:
                    col[s] = (e - lo) * KWMS_PER_KWH / ws[s] * e_dis
                    d = e - lo
                elif e - d > hi:
                    col[s] = (e - hi) * KWMS_PER_KWH / ws[s] / e_ch
                    d = e - hi
                e -= d
            p_b[:, i] = col

    def _in_runs(self, p_b: FloatArray, cols: np.ndarray, w: FloatArray,
                 d_all: FloatArray, par: tuple[FloatArray, ...]) -> None:  # fmt: skip
        """:meth:`_deliverable`'s bound crossings of GERs ``cols``, in place, one GER at a
        time in runs of samples; ``d_all`` (S, len(cols)) is each sample's drain at its
        power as it stands, kWh (the sequential route's ``d`` where nothing crosses).

        A run either keeps the energy within the bounds (its path is the running
        difference ``e - d_0 - d_1 - ...``, which ``np.subtract.accumulate`` forms in the
        sequential order), or starts on a bound and stays on it (each sample that would
        cross it delivers ``(e - bound) ...`` = 0, the others leave the energy where it
        is); the sample that ends a run is stepped as the sequential route steps it."""
        ws = w.tolist()
        n_s = w.size
        e_b, e_min, e_max, _, eta_ch, eta_dis = par
        for j, i in enumerate(cols.tolist()):
            e, lo, hi = float(e_b[i]), float(e_min[i]), float(e_max[i])
            e_dis, e_ch = float(eta_dis[i]), float(eta_ch[i])
            col = p_b[:, i].copy()
            d = d_all[:, j]
            s = runs = 0
            while s < n_s:
                if runs == _MAX_RUNS:  # many short runs: the rest one sample at a time
                    break
                runs += 1
                # On a bound (a zero energy only as +0.0 on a +0.0 bound, where the steps
                # keep its sign): the samples that leave it there.
                bound = lo if e == lo else hi if e == hi else None
                if bound is not None and (e != 0.0 or (math.copysign(1.0, e) > 0
                                                       and math.copysign(1.0, bound) > 0)):  # fmt: skip
                    x = e - d[s:]
                    if bound == lo:  # the sequential route's first test, x < lo
                        cut = x < lo
                        stay = cut | ((x == lo) & ~(x > hi))
                    else:
                        cut = ~(x < lo) & (x > hi)
                        stay = cut | ((x == hi) & ~(x < lo))
                    run = n_s - s if stay.all() else int(np.argmin(stay))
                    at = s + np.flatnonzero(cut[:run])
                    if at.size:  # what the sequential route delivers there (0 here)
                        if bound == lo:
                            col[at] = (e - lo) * KWMS_PER_KWH / w[at] * e_dis
                        else:
                            col[at] = (e - hi) * KWMS_PER_KWH / w[at] / e_ch
                    s += run
                else:
                    path = np.subtract.accumulate(np.concatenate(([e], d[s:])))[1:]
                    out = (path < lo) | (path > hi)
                    run = int(np.argmax(out)) if out.any() else n_s - s
                    if run:
                        e = float(path[run - 1])
                    s += run
                if s < n_s:  # the sample that ends the run
                    e = self._step(col, s, e, lo, hi, e_dis, e_ch, ws[s])
                    s += 1
            while s < n_s:
                e = self._step(col, s, e, lo, hi, e_dis, e_ch, ws[s])
                s += 1
            p_b[:, i] = col

    @staticmethod
    def _step(col: FloatArray, s: int, e: float, lo: float, hi: float, e_dis: float,
              e_ch: float, w: float) -> float:  # fmt: skip
        """Sample ``s`` of one GER as :meth:`_one_at_a_time` steps it; its energy after.
        (That loop keeps its body written out: a call per sample made that route 0.25 ->
        0.32 ms for 3 GERs crossing in a block of 180 samples, and :func:`_route`'s costs
        are measured on it.)"""
        p = float(col[s])
        d = (p / e_dis if p > 0 else p * e_ch) * w / KWMS_PER_KWH
        if e - d < lo:
            col[s] = (e - lo) * KWMS_PER_KWH / w * e_dis
            d = e - lo
        elif e - d > hi:
            col[s] = (e - hi) * KWMS_PER_KWH / w / e_ch
            d = e - hi
        return e - d

    def bus_stored_kwh(self) -> FloatArray:
        """(n,) kWh stored in the DC links since the start (none at the energy level)."""
        return np.zeros(self.n)

    def take_averages(self) -> tuple[FloatArray, FloatArray]:
        """(P_B, dP) averaged since the last call, kW; resets the accumulators."""
        span = max(self.acc_ms, 1)
        out = (self.acc_p_b / span, self.acc_dp / span)
        self.acc_p_b = np.zeros(self.n)
        self.acc_dp = np.zeros(self.n)
        self.acc_ms = 0
        return out
