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
