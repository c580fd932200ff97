"""The energy-level integrator: exact blocks against naive 1 ms stepping; the ledger."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.engine.fleet import KWMS_PER_KWH, Fleet, Ledger, ar1_filter


def _fleet(seed: int, n: int = 4, m: int = 3) -> Fleet:
    rng = np.random.default_rng(seed)
    edges = np.array([rng.choice(n, 2, replace=False) for _ in range(m)])
    f = Fleet(
        e_b=rng.uniform(11, 39, n),
        e_min=np.full(n, 10.0),
        e_max=np.full(n, 40.0),
        p_bn=np.full(n, 80.0),
        eta_ch=rng.uniform(0.85, 1.0, n),
        eta_dis=rng.uniform(0.85, 1.0, n),
        edges=edges,
        sample_ms=1_000,
    )
    f.port_sched = rng.normal(0, 20, m)
    f.p_u_plan = rng.normal(0, 30, n)
    f.new_block(0, rng.normal(0, 20, (180, n)))
    return f


def _naive(f: Fleet, t_end: int) -> np.ndarray:
    """1 ms steps in plain Python: the reference."""
    e = f.e_b.copy()
    for t in range(f.t_last, t_end):
        dp = f.block_dp[min(t // f.sample_ms, f.block_dp.shape[0] - 1)]
        demand = -(f.p_u_plan + dp + f.port_in() + f.ext)
        for i in range(f.n):
            p = min(max(demand[i], -f.p_bn[i]), f.p_bn[i])
            d = (p / f.eta_dis[i] if p > 0 else p * f.eta_ch[i]) / KWMS_PER_KWH
            e[i] = min(max(e[i] - d, f.e_min[i]), f.e_max[i])
    return e


@given(st.integers(0, 1000), st.lists(st.integers(1, 40_000), min_size=1, max_size=6))
@settings(max_examples=20, deadline=None)
def test_block_integration_equals_naive_stepping(seed: int, cuts: list[int]) -> None:
    f = _fleet(seed)
    ref = _fleet(seed)
    t = 0
    for c in cuts:
        t = min(t + c, 180_000)
        f.advance(t)
    expected = _naive(ref, t)
    np.testing.assert_allclose(f.e_b, expected, rtol=0, atol=1e-9)


def test_ledger_closes_with_curtailment() -> None:
    f = _fleet(7)
    f.p_u_plan = np.array([150.0, -150.0, 60.0, -60.0])  # beyond P_BN: curtailed
    f.advance(180_000)
    res = f.ledger.residual(f.e_b)
    assert np.max(np.abs(res)) < 1e-9
    assert abs(f.ledger.curtailed[0]) > 1.0 and abs(f.ledger.curtailed[1]) > 1.0


def test_bounds_are_held() -> None:
    f = _fleet(8)
    f.e_b = np.array([10.5, 39.5, 25.0, 25.0])
    f.ledger = Ledger.zeros(f.e_b)
    f.p_u_plan = np.array([-70.0, 70.0, 0.0, 0.0])  # drains GER 0, fills GER 1
    f.port_sched[:] = 0.0
    f.block_dp[:] = 0.0
    f.advance(180_000)
    assert f.e_b[0] == 10.0 and f.e_b[1] == 40.0
    assert np.max(np.abs(f.ledger.residual(f.e_b))) < 1e-9


@given(st.integers(0, 1000))
@settings(max_examples=30, deadline=None)
def test_port_in_per_edge_equals_the_incidence_product(seed: int) -> None:
    """The per-edge sum (bincount over edge ends) is the (n, m) incidence matrix times the
    edge powers, without the matrix: equal up to summation order (1e-12 kW)."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 30)), int(rng.integers(0, 60))
    f = _fleet(seed, n=n, m=m)
    f.port_comp = rng.normal(0, 5, m)
    inc = np.zeros((n, m))
    inc[f.edges[:, 0], np.arange(m)] = 1.0
    inc[f.edges[:, 1], np.arange(m)] = -1.0
    got = f.port_in()
    assert got.shape == (n,)
    np.testing.assert_allclose(got, inc @ (f.port_sched + f.port_comp), rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), samples=st.integers(1, 300))
def test_ar1_filter_equals_lfilter_bit_for_bit(seed: int, n: int, samples: int) -> None:
    """The fleet-wide filter against scipy's, one agent at a time (its reference)."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, 1.0, n)
    a[rng.random(n) < 0.3] = 0.0  # tau = 0: white noise
    x = rng.standard_normal((samples, n)) * rng.uniform(0.0, 5.0, n)
    state = rng.standard_normal(n)
    ref = np.column_stack(
        [lfilter([1.0], [1.0, -a[i]], x[:, i], zi=[a[i] * state[i]])[0] for i in range(n)]
    )
    np.testing.assert_array_equal(ar1_filter(x, a, state), ref)


def test_the_network_residual_is_summed_exactly() -> None:
    """Terms that cancel across GERs (a port's energy out of one and into the other) and
    dwarf what is left: a float sum loses the remainder, the network residual keeps it."""
    big = 1e16
    led = Ledger.zeros(np.zeros(3))
    led.port_in[:] = [big, 1.0, -big]  # 1 kWh into GER 1 that no GER gave
    naive = float(led.port_in.sum())
    assert naive == 0.0  # the float sum rounds the 1 kWh away
    assert led.network_residual(np.zeros(3), np.zeros(3)) == 1.0


def deliverable_numpy_scalars(f: Fleet, demand: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The reference: :meth:`Fleet._deliverable` as it was before its bound crossings were
    stepped in Python floats (or across the fleet), one crossing GER and one sample at a
    time in numpy scalars (``benchmarks/bench_fleet.py`` times it against the engine)."""
    p_b = np.clip(demand, -f.p_bn, f.p_bn)
    drain = np.where(p_b > 0, p_b / f.eta_dis, p_b * f.eta_ch) * w[:, None]
    path = f.e_b - np.cumsum(drain, axis=0) / KWMS_PER_KWH
    bad = np.any((path < f.e_min - 1e-12) | (path > f.e_max + 1e-12), axis=0)
    for i in np.flatnonzero(bad):
        e = f.e_b[i]
        for s in range(p_b.shape[0]):
            p = p_b[s, i]
            d = (p / f.eta_dis[i] if p > 0 else p * f.eta_ch[i]) * w[s] / KWMS_PER_KWH
            if e - d < f.e_min[i]:
                p = (e - f.e_min[i]) * KWMS_PER_KWH / w[s] * f.eta_dis[i]
                d = e - f.e_min[i]
            elif e - d > f.e_max[i]:
                p = (e - f.e_max[i]) * KWMS_PER_KWH / w[s] / f.eta_ch[i]
                d = e - f.e_max[i]
            p_b[s, i] = p
            e -= d
    return p_b


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), samples=st.integers(1, 180),
       route=st.sampled_from(["python", "across", "runs", "auto"]), near=st.booleans())
def test_bound_crossings_equal_the_numpy_scalar_route_bit_for_bit(seed: int, n: int,
                                                                  samples: int, route: str,
                                                                  near: bool) -> None:  # fmt: skip
    """Buffers near or on their bounds (some at a bound of +-0.0 kWh) with large demands
    (most cross a bound within the block, some more than once), or (``near``) with small
    demands about zero that sit on a bound and leave it: every route of the engine (one GER
    at a time in Python floats, ``across`` the fleet at once, one GER at a time in
    ``runs`` of samples; ``auto``: the route by the cost, with the GERs held on a bound
    all along taken at once first) gives the numpy scalar route's powers exactly (the
    bits, signed zeros included)."""
    import ger_abm.engine.fleet as fleet_module

    fleet_module._ROUTE, before = (None if route == "auto" else route), fleet_module._ROUTE
    try:
        _check_bound_crossings(seed, n, samples, near)
    finally:
        fleet_module._ROUTE = before


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), near=st.booleans())
def test_one_samples_row_route_equals_the_numpy_scalar_route_bit_for_bit(seed: int, n: int,
                                                                          near: bool) -> None:  # fmt: skip
    """A span within one sample (:meth:`Fleet._deliver_row`, the route of most advances,
    ``_deliver``'s for one sample): the numpy scalar route's powers exactly, and the drain
    ``_deliver`` returns is that of the powers (:meth:`Fleet.advance` books it)."""
    _check_bound_crossings(seed, n, 1, near)
    rng = np.random.default_rng(seed)
    f = Fleet(e_b=rng.choice([10.0, 10.0 + 1e-13, 25.0, 39.9, 40.0, 40.0 - 1e-13], n),
              e_min=np.full(n, 10.0), e_max=np.full(n, 40.0), p_bn=rng.uniform(20, 200, n),
              eta_ch=rng.uniform(0.85, 1.0, n), eta_dis=rng.uniform(0.85, 1.0, n),
              edges=np.zeros((0, 2), dtype=int), sample_ms=1_000)  # fmt: skip
    demand = rng.normal(0, 150, (1, n)) * rng.choice([1.0, 1e-9], (1, n))
    w = np.array([float(rng.choice([1.0, 17.0, 999.0]))])
    p_b, drain, drain_w = f._deliver(demand.copy(), w, f._params())
    ref = deliverable_numpy_scalars(f, demand, w)
    want = np.where(ref > 0, ref / f.eta_dis, ref * f.eta_ch)
    for got, exp in ((p_b, ref), (drain, want), (drain_w, want * w[:, None])):
        np.testing.assert_array_equal(got.view(np.int64), exp.view(np.int64))


def _check_bound_crossings(seed: int, n: int, samples: int, near: bool = False) -> None:
    rng = np.random.default_rng(seed)
    lo = float(rng.choice([10.0, 0.0, -0.0]))
    f = Fleet(e_b=rng.choice([lo, lo + 0.2, 25.0, 39.9, 40.0, -0.0, 0.0], n),
              e_min=np.full(n, lo), e_max=np.full(n, 40.0), p_bn=rng.uniform(20, 200, n),
              eta_ch=rng.uniform(0.85, 1.0, n), eta_dis=rng.uniform(0.85, 1.0, n),
              edges=np.zeros((0, 2), dtype=int), sample_ms=1_000)  # fmt: skip
    demand = rng.normal(0, 150, (samples, n)) + rng.choice([-100.0, 0.0, 100.0], n)
    if near:
        demand = rng.normal(0, 5, (samples, n)) + rng.choice([-10.0, 0.0, 10.0, 1e-14], n)
        demand[rng.random(demand.shape) < 0.1] = 0.0
        demand[rng.random(demand.shape) < 0.05] = -0.0
        tiny = rng.random(demand.shape) < 0.1  # a drain below the bounds' resolution or not
        demand[tiny] = rng.choice([1e-9, -1e-9, 1e-13, -1e-13], int(tiny.sum()))
    w = rng.choice([1_000.0, 250.0, 17.0], samples)
    got = f._deliverable(demand.copy(), w)
    ref = deliverable_numpy_scalars(f, demand, w)
    np.testing.assert_array_equal(got.view(np.int64), ref.view(np.int64))


def test_the_route_of_bound_crossings_follows_the_cost() -> None:
    """A few GERs over a few samples in Python floats, many GERs over few samples across
    them, a few over a whole block in runs (whichever, the powers are the same)."""
    from ger_abm.engine.fleet import _route

    assert _route(1, 1) == "python"
    assert _route(1, 40) == "across"
    assert _route(180, 40) == "runs"
    assert _route(180, 400) == "across"


def test_advance_reuses_the_drain_bit_for_bit() -> None:
    """:meth:`Fleet.advance` (the drain of :meth:`Fleet._deliver` reused, a block's rows
    read as a view) books what the integration as it was books, to the bit, block after
    block and in pieces, through bound crossings."""
    for seed in range(6):
        f, ref = _fleet(seed), _fleet(seed)
        ref.e_b = f.e_b = np.array([10.0, 39.99, 10.01, 25.0])
        if seed % 2:  # signed zeros: no variation on two GERs, no plan on one
            for g in (f, ref):
                g.block_dp[:, 1] = -0.0
                g.block_dp[::3, 2] = 0.0
                g.p_u_plan[3] = -0.0
                g.port_sched[:] = 0.0
        for t in (1, 999, 1_000, 2_345, 60_000, 179_999, 180_000, 190_000):
            f.advance(t)
            _advance_as_before(ref, t)
        for a, b in ((f.e_b, ref.e_b), (f.acc_p_b, ref.acc_p_b), (f.acc_dp, ref.acc_dp),
                     *((getattr(f.ledger, k), getattr(ref.ledger, k))
                       for k in ("u_in", "port_in", "ext_in", "losses", "curtailed"))):  # fmt: skip
            np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64))


def _advance_as_before(f: Fleet, t_ms: int) -> None:
    """The reference: :meth:`Fleet.advance` before the drain was reused (its samples
    fancy-indexed, the drain computed again from the powers)."""
    dt = f.sample_ms
    rel0, rel1 = f.t_last - f.block_t0, t_ms - f.block_t0
    s0, s1 = rel0 // dt, -(-rel1 // dt)
    starts = np.arange(s0, s1) * dt
    w = (np.minimum(starts + dt, rel1) - np.maximum(starts, rel0)).astype(float)
    dp = np.asarray(f.block_dp[np.minimum(np.arange(s0, s1), f.block_dp.shape[0] - 1)])
    ports = f.port_in()
    demand = f.buffer_demand(dp, ports)
    p_b = deliverable_numpy_scalars(f, demand, w)
    wcol = w[:, None]
    drain = np.where(p_b > 0, p_b / f.eta_dis, p_b * f.eta_ch)
    f.e_b = np.clip(f.e_b - (wcol * drain).sum(axis=0) / KWMS_PER_KWH, f.e_min, f.e_max)
    led = f.ledger
    led.u_in += (wcol * (f.p_u_plan + dp)).sum(axis=0) / KWMS_PER_KWH
    span = float(w.sum())
    led.port_in += span * ports / KWMS_PER_KWH
    led.ext_in += span * f.ext / KWMS_PER_KWH
    led.losses += (wcol * (drain - p_b)).sum(axis=0) / KWMS_PER_KWH
    led.curtailed += (wcol * (p_b - demand)).sum(axis=0) / KWMS_PER_KWH
    f.acc_p_b += (wcol * p_b).sum(axis=0)
    f.acc_dp += (wcol * dp).sum(axis=0)
    f.acc_ms += int(span)
    f.t_last = t_ms


@pytest.mark.spies
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), samples=st.integers(1, 40), n=st.integers(1, 8))
def test_the_crossing_test_is_the_paths_elementwise(seed: int, samples: int, n: int) -> None:
    """:meth:`Fleet._deliver` tests a GER's lowest and highest energy through its largest
    and smallest cumulative drain: the GERs it finds are those whose path, sample by
    sample, leaves the bounds (with zeros, NaN and infinities in the drains)."""
    rng = np.random.default_rng(seed)
    f = Fleet(e_b=rng.choice([10.0, 10.0 + 1e-12, 0.0, -0.0, 40.0, 25.0], n),
              e_min=np.full(n, float(rng.choice([10.0, 0.0]))), e_max=np.full(n, 40.0),
              p_bn=np.full(n, np.inf), eta_ch=np.ones(n), eta_dis=np.ones(n),
              edges=np.zeros((0, 2), dtype=int), sample_ms=1_000)  # fmt: skip
    demand = rng.normal(0, 1e-6, (samples, n)) * rng.choice([1.0, 1e3, 1e9], (samples, n))
    special = rng.random(demand.shape)
    demand[special < 0.05] = np.nan
    demand[(special >= 0.05) & (special < 0.08)] = np.inf
    demand[(special >= 0.08) & (special < 0.11)] = -np.inf
    demand[(special >= 0.11) & (special < 0.2)] = -0.0
    w = rng.choice([1_000.0, 1.0], samples)
    with np.errstate(invalid="ignore"):
        p_b = np.clip(demand, -f.p_bn, f.p_bn)
        drain = np.where(p_b > 0, p_b / f.eta_dis, p_b * f.eta_ch) * w[:, None]
        path = f.e_b - np.cumsum(drain, axis=0) / KWMS_PER_KWH
        want = np.any((path < f.e_min - 1e-12) | (path > f.e_max + 1e-12), axis=0)
    seen: list[np.ndarray] = []
    import ger_abm.engine.fleet as fleet_module

    def spy(self: Fleet, p: np.ndarray, cols: np.ndarray, ww: np.ndarray, par: object) -> None:
        seen.append(cols.copy())

    before = fleet_module.Fleet._one_at_a_time, fleet_module._ROUTE
    fleet_module.Fleet._one_at_a_time, fleet_module._ROUTE = spy, "python"  # type: ignore[method-assign]
    try:
        with np.errstate(invalid="ignore"):
            f._deliver(demand, w, f._params())
    finally:
        fleet_module.Fleet._one_at_a_time, fleet_module._ROUTE = before  # type: ignore[method-assign]
    got = np.zeros(n, bool)
    for cols in seen:
        got[cols] = True
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("samples", [1, 2, 7])
def test_column_sums_are_numpys_to_the_bit(samples: int) -> None:
    """:func:`_colsum` and :func:`_wsum` (one sample: the row plus 0.0, no reduction) give
    numpy's ``sum(axis=0)`` bits, signed zeros, NaN and infinities included (should numpy
    ever start a sum from its first row instead of 0.0, this fails)."""
    from ger_abm.engine.fleet import _colsum, _wsum

    rng = np.random.default_rng(samples)
    x = rng.normal(0, 10, (samples, 400))
    x[:, ::5] = -0.0
    x[:, 1::7] = 0.0
    x[:, 2::11] = np.nan
    x[:, 3::13] = np.inf
    x[:, 4::17] = -np.inf
    w = rng.choice([1_000.0, 3.0, 0.5], samples)
    with np.errstate(invalid="ignore"):
        want_col = x.sum(axis=0)
        want_w = (w[:, None] * x).sum(axis=0)
        got_col, got_w = _colsum(x), _wsum(w, x)
    assert got_col.tobytes() == want_col.tobytes()
    assert got_w.tobytes() == want_w.tobytes()


def _held_fleet(seed: int, n: int) -> tuple[Fleet, np.ndarray]:
    """Buffers on or near their bounds (+-0.0 bounds among them) and demands that push
    most of them past the bound they sit on all block long (with zeros, -0.0, tiny
    drains back and, for some GERs, a sample that leaves the bound)."""
    rng = np.random.default_rng(seed)
    lo = rng.choice([10.0, 0.0, -0.0], n)
    hi = np.full(n, 40.0)
    e = np.where(rng.random(n) < 0.5, lo, np.where(rng.random(n) < 0.7, hi, lo + 5.0))
    f = Fleet(e_b=e.copy(), e_min=lo, e_max=hi, p_bn=rng.uniform(20, 200, n),
              eta_ch=rng.uniform(0.85, 1.0, n), eta_dis=rng.uniform(0.85, 1.0, n),
              edges=np.zeros((0, 2), dtype=int), sample_ms=1_000)  # fmt: skip
    samples = 180
    outward = np.where(e == lo, 1.0, -1.0)  # discharge from E_min, charge at E_max
    demand = outward * (np.abs(rng.normal(0, 30, (samples, n))) + 1e-3)
    demand[rng.random(demand.shape) < 0.05] = 0.0
    demand[rng.random(demand.shape) < 0.03] = -0.0
    # a tiny drain back (or a sample that leaves), on a third of the GERs
    back = (rng.random(demand.shape) < 0.02) & (rng.random(n) < 0.3)[None, :]
    demand[back] = -outward[np.nonzero(back)[1]] * rng.choice([1e-13, 1e-9, 5.0], int(back.sum()))
    return f, demand


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40))
def test_gers_held_on_a_bound_equal_the_numpy_scalar_route_bit_for_bit(seed: int, n: int) -> None:
    """The GERs that start on a bound and stay on it the whole block, taken at once
    (``_parked``), and the rest by their route: the numpy scalar route's powers, to the bit."""
    f, demand = _held_fleet(seed, n)
    w = np.random.default_rng(seed).choice([1_000.0, 250.0, 17.0], demand.shape[0])
    got = f._deliverable(demand.copy(), w)
    ref = deliverable_numpy_scalars(f, demand, w)
    np.testing.assert_array_equal(got.view(np.int64), ref.view(np.int64))


@pytest.mark.spies
def test_held_gers_are_taken_at_once() -> None:
    """Most GERs of :func:`_held_fleet` are held on their bound all block: ``_parked``
    takes them, and only the others reach a route (else the test above tests little)."""
    import ger_abm.engine.fleet as fleet_module

    f, demand = _held_fleet(3, 200)
    w = np.full(demand.shape[0], 1_000.0)
    seen: list[int] = []
    before = fleet_module.Fleet._in_runs, fleet_module.Fleet._across

    def spy(self: Fleet, p: np.ndarray, cols: np.ndarray, *rest: object) -> None:
        seen.append(cols.size)
        route = before[0] if len(rest) == 3 else before[1]
        route(self, p, cols, *rest)  # type: ignore[arg-type]

    fleet_module.Fleet._in_runs = fleet_module.Fleet._across = spy  # type: ignore[method-assign]
    try:
        f._deliverable(demand.copy(), w)
    finally:
        fleet_module.Fleet._in_runs = before[0]  # type: ignore[method-assign]
        fleet_module.Fleet._across = before[1]  # type: ignore[method-assign]
    assert seen and 0 < seen[0] < 100  # of about 170 on a bound


@pytest.mark.parametrize("n", [1, 2, 129, 257, 300])
def test_chunked_and_within_sample_advances_book_as_before_bit_for_bit(n: int) -> None:
    """:meth:`Fleet.advance` in column chunks (a last chunk of one GER merged into the one
    before it) and within one sample books what the integration as it was books, to the
    bit: energy, ledger and averages, through bound crossings and GERs held on a bound."""
    rng = np.random.default_rng(n)
    f, _ = _held_fleet(n, n)
    m = max(n - 1, 0)
    edges = np.array([[i, i + 1] for i in range(m)], dtype=int).reshape(-1, 2)
    kw = {k: getattr(f, k) for k in ("e_min", "e_max", "p_bn", "eta_ch", "eta_dis")}
    pair = []
    for _ in range(2):
        g = Fleet(e_b=f.e_b.copy(), edges=edges, sample_ms=1_000, **kw)
        g.port_sched = np.random.default_rng(1).normal(0, 20, m)
        g.p_u_plan = np.where(f.e_b == f.e_min, -60.0, np.where(f.e_b == f.e_max, 60.0, 0.0))
        g.new_block(0, np.random.default_rng(2).normal(0, 20, (180, n)))
        pair.append(g)
    got, ref = pair
    times = [1, 999, 1_000, 1_500, 1_501, 2_345, 60_000, 60_999, 61_000, 179_999, 180_000,
             180_500, 190_000]  # fmt: skip
    for t in times:
        if t == 60_000:  # a compensation changes between events
            got.port_comp = ref.port_comp = rng.normal(0, 5, m)
        got.advance(t)
        _advance_as_before(ref, t)
        for a, b in ((got.e_b, ref.e_b), (got.acc_p_b, ref.acc_p_b), (got.acc_dp, ref.acc_dp),
                     *((getattr(got.ledger, k), getattr(ref.ledger, k))
                       for k in ("u_in", "port_in", "ext_in", "losses", "curtailed"))):  # fmt: skip
            np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64), err_msg=f"t={t}")
    assert got.acc_ms == ref.acc_ms


def test_row_by_row_cumsum_and_chunks() -> None:
    """``_cumrows`` is ``np.cumsum(axis=0)`` to the bit (signed zeros, NaN, infinities);
    ``_chunks`` covers every column once, with no chunk of one column unless n is 1."""
    from ger_abm.engine.fleet import _CHUNK, _ROWS_FROM, _chunks, _cumrows

    assert 50 < _ROWS_FROM <= 250

    rng = np.random.default_rng(5)
    x = rng.normal(0, 10, (37, 50))
    x[:, ::5] = -0.0
    x[::3, 1::7] = np.nan
    x[::4, 2::9] = np.inf
    x[::5, 3::9] = -np.inf
    wide = np.tile(x, (1, 5))  # (37, 250): the row by row route
    with np.errstate(invalid="ignore"):
        assert _cumrows(x).tobytes() == np.cumsum(x, axis=0).tobytes()
        assert _cumrows(wide).tobytes() == np.cumsum(wide, axis=0).tobytes()
    assert _cumrows(np.zeros((0, 3))).shape == (0, 3)
    for n in (1, 2, _CHUNK - 1, _CHUNK, _CHUNK + 1, _CHUNK + 2, 3 * _CHUNK + 1, 1000):
        parts = _chunks(n)
        cover = np.concatenate([np.arange(n)[p] for p in parts])
        assert cover.tolist() == list(range(n))
        assert n == 1 or min(p.stop - p.start for p in parts) >= 2
