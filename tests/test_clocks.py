"""Agents' own clocks (engine/timing.py) as the engine uses them: a GER's decisions follow
its own tick index, whatever its clock's drift (a review of the timing model, issue 10)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from ger_abm.engine import GridModel, NetworkScenario
from tests.engine_helpers import random_scenario


def _drifting(drift_ppm: float, who: int = 0, n: int = 3, hours: int = 1) -> NetworkScenario:
    sc = random_scenario(11, n=n, duration_ms=hours * 3_600_000)
    gers = tuple(dataclasses.replace(g, clock_drift_ppm=drift_ppm) if i == who else g
                 for i, g in enumerate(sc.gers))  # fmt: skip
    return dataclasses.replace(sc, gers=gers)


@pytest.mark.parametrize("drift_ppm", [0.0, 1.0, -1.0, -1000.0, 1000.0])
def test_a_drifting_clock_solves_for_the_slots_of_its_own_ticks(drift_ppm: float) -> None:
    """Tick k plans slots k, k+1, ... and the GA's warm start rolls one period a tick; a
    fast clock (ticks 899,999 ms apart at -1 ppm) solved with slot k-1's profiles and a
    warm start that never rolled."""
    model = GridModel(_drifting(drift_ppm))
    agent = model.ger_agents[0]
    slots_seen: list[int] = []
    since_seen: list[int] = []
    real_problem, real_solve = agent.mmpc_problem, agent.solve

    def problem(slots: Any, e_now: float, from_masters: Any) -> Any:
        slots_seen.append(int(slots[0]))
        np.testing.assert_array_equal(slots, slots[0] + np.arange(model.scenario.horizon))
        return real_problem(slots, e_now, from_masters)

    def solve(problem: Any, method: str, options: Any, seed: int, periods_since: int) -> Any:
        since_seen.append(periods_since)
        return real_solve(problem, method, options, seed, periods_since)

    agent.mmpc_problem = problem  # type: ignore[method-assign]
    agent.solve = solve  # type: ignore[method-assign]
    model.run()
    ticks = len(slots_seen)
    assert ticks >= 4
    assert slots_seen == list(range(ticks))
    assert since_seen == [0] + [1] * (ticks - 1)


class _SpyFlc:
    """The paper's FLC, keeping what it saw and gave per agent, one entry per tick."""

    def __init__(self) -> None:
        from ger_abm.control import FuzzyTracker
        from ger_abm.engine.protocol import FlcTracking

        g = GerSpecDefaults
        self.flc = FlcTracking(FuzzyTracker(g.e_bd_kwh, g.p_cn_kw))
        self.seen: dict[int, list[tuple[float, float, float, float]]] = {}

    def __call__(self, inputs: Any) -> Any:
        np_c, p_c = self.flc(inputs)
        for j, i in enumerate(inputs.index):
            self.seen.setdefault(int(i), []).append(
                (inputs.delta_e_ref_kwh[j], inputs.m_a[j], np_c[j], p_c[j]))
        return np_c, p_c


from ger_abm.engine import GerSpec as GerSpecDefaults  # noqa: E402  (its field defaults)


@pytest.mark.spies
@pytest.mark.parametrize("drift_ppm", [-1000.0, -1.0, 0.0, 1000.0])
def test_the_tracking_columns_hold_each_agents_own_tick_of_the_interval(drift_ppm: float) -> None:
    """Row k of dE_ref_in, m_a, NP_c, P_c and ME_ref holds each GER's tick k, whatever its
    clock: a fast clock's tick k+1 falls just before interval k ends and used to overwrite
    tick k's values in row k."""
    sc = _drifting(drift_ppm, who=1, n=3)
    sc = dataclasses.replace(sc, gers=tuple(dataclasses.replace(g, tracking="spy")
                                            for g in sc.gers))  # fmt: skip
    spy = _SpyFlc()
    model = GridModel(sc, tracking={"spy": spy})
    me_ref: dict[int, list[float]] = {}
    points_now = model.plans.points_now

    def points(now_ms: int, points: Any = None, rows: Any = None) -> Any:
        out = points_now(now_ms, points, rows)
        if points is None and rows is not None:  # the tracking's (11), for the agents ticking
            for j, i in enumerate(rows):
                me_ref.setdefault(int(i), []).append(float(out[j]))
        return out

    model.plans.points_now = points  # type: ignore[method-assign]
    res = model.run()
    rows = res.t_ms.size
    assert rows == 20
    for i in range(3):
        ticks = np.array(spy.seen[i][:rows])
        np.testing.assert_array_equal(res.delta_e_ref_in_kwh[:, i], ticks[:, 0])
        np.testing.assert_array_equal(res.m_a[:, i], ticks[:, 1])
        np.testing.assert_array_equal(res.np_c_kw[:, i], ticks[:, 2])
        np.testing.assert_array_equal(res.p_c_kw[:, i], ticks[:, 3])
        assert res.me_ref_kwh is not None
        np.testing.assert_array_equal(res.me_ref_kwh[:, i], me_ref[i][:rows])


def test_a_slow_clock_that_has_not_reached_the_rows_tick_keeps_its_latest() -> None:
    """+1000 ppm from 1999 ms: from row 989 on, the GER's tick k falls after interval k ends
    (50 h in); its row then holds the latest tick it has reached, k - 1."""
    sc = random_scenario(2, n=1, duration_ms=50 * 3_600_000)
    ger = dataclasses.replace(sc.gers[0], tracking="spy", clock_drift_ppm=1000.0,
                              clock_offset_ms=1999)  # fmt: skip
    sc = dataclasses.replace(sc, gers=(ger,), mmpc_period_ms=300 * 60_000, horizon=20)
    spy = _SpyFlc()
    res = GridModel(sc, tracking={"spy": spy}).run()
    ticks = np.array(spy.seen[0])
    rows = np.arange(res.t_ms.size)
    when = 1999 + np.round(np.arange(len(ticks)) * 180_180)
    reached = np.searchsorted(when, (rows + 1) * 180_000, side="right") - 1
    want = np.minimum(rows, reached)
    assert rows.size == 1000 and np.flatnonzero(want != rows).tolist() == list(range(989, 1000))
    np.testing.assert_array_equal(res.p_c_kw[:, 0], ticks[want, 3])
    np.testing.assert_array_equal(res.delta_e_ref_in_kwh[:, 0], ticks[want, 0])


def test_an_agents_mmpc_seeds_do_not_depend_on_the_others_solve_order() -> None:
    """The seeds an agent's solves get (the GA's) are its own: offsetting another GER's
    clock, which reorders the solves at each 15-min instant, leaves them alone."""

    def seeds(offset_ms: int) -> dict[int, list[int]]:
        sc = random_scenario(11, n=3, duration_ms=3_600_000)
        gers = tuple(dataclasses.replace(g, clock_offset_ms=offset_ms) if i == 0 else g
                     for i, g in enumerate(sc.gers))  # fmt: skip
        model = GridModel(dataclasses.replace(sc, gers=gers))
        seen: dict[int, list[int]] = {}
        for agent in model.ger_agents:
            real = agent.solve

            def solve(problem: Any, method: str, options: Any, seed: int, since: int,
                      _i: int = agent.index, _real: Any = real) -> Any:  # fmt: skip
                seen.setdefault(_i, []).append(seed)
                return _real(problem, method, options, seed, since)

            agent.solve = solve  # type: ignore[method-assign]
        model.run()
        return seen

    synced, offset = seeds(0), seeds(700)
    assert all(len(v) >= 4 for v in synced.values())
    assert synced == offset


@pytest.mark.parametrize(("offset_ms", "drift_ppm"), [(0, 0.0), (170_000, 0.0), (179_000, 0.0),
                                                      (0, -1000.0)])  # fmt: skip
def test_compensation_is_recorded_for_the_exchange_that_carried_it(offset_ms: int,
                                                                    drift_ppm: float) -> None:  # fmt: skip
    """Two GERs whose exchanges end after the interval's boundary (an offset of 179 s, the
    rounds over 500-ms links): the compensation carried out is recorded in its interval's
    row and in the energy agreed, as it is with the exchanges inside the interval (it was
    read at the boundary, after the reset of the next period: 0).  A fast clock (-1000 ppm)
    ends its periods just before the boundaries: the row read the next period's."""
    from ger_abm.engine import LinkSpec
    from ger_abm.engine.kernel import TRACKING_PERIOD_MS
    from ger_abm.engine.protocol import FcsTimings
    from tests.engine_helpers import FixedPc

    sc = random_scenario(3, n=2, tracking="fixed", duration_ms=5 * TRACKING_PERIOD_MS,
                         sigma_kw=0.0)  # fmt: skip
    link = LinkSpec(latency_ms=500, jitter="none")
    sc = dataclasses.replace(
        sc, gers=tuple(dataclasses.replace(g, clock_offset_ms=offset_ms, clock_drift_ppm=drift_ppm)
                       for g in sc.gers),
        edges=tuple(dataclasses.replace(e, link=link) for e in sc.edges),
        timings=FcsTimings(2000, 4000, 6000))  # fmt: skip
    res = GridModel(sc, tracking={"fixed": FixedPc((10.0, -10.0))}).run()
    assert res.network is not None
    carried = res.edge_kw - res.edge_sched_kw  # the mean compensation on the edge
    assert np.abs(carried[1:4]).max() > 5.0  # it was carried out
    np.testing.assert_allclose(np.abs(res.mp_c_kw[1:4]), 10.0)
    assert res.network["compensation_kwh"]["agreed"] > 1.0
