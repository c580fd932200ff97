"""ger_abm.control.source: a GER's problem built from its source and a tick's data, and
again from its problem key alone (what the solve worker is handed): the same problem, bit
for bit; keys that tell every input apart."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ger_abm.control.source import ProblemSource, problem_key
from ger_abm.engine import GridModel
from tests.engine_helpers import random_scenario


def sources() -> list[tuple[ProblemSource, int]]:
    """Every agent's source of a few random networks (masters and slaves, grid ports)."""
    out = []
    for seed in range(3):
        model = GridModel(random_scenario(seed, n=8))
        out += [(a.source, model.scenario.horizon) for a in model.ger_agents]
    return out


def inputs(source: ProblemSource, horizon: int, rng: np.random.Generator) -> list[tuple]:
    """(slots, energy, given ports, port limits, buffer limit) of several kinds."""
    slots = int(rng.integers(0, 500)) + np.arange(horizon)
    e = float(rng.uniform(source.e_min, source.e_max))
    edges = [k for k, edge in zip(source.port_keys, source.edge_ports, strict=True) if edge]
    given = {k: rng.normal(0.0, 20.0, horizon) for k in edges[:2]}
    limits = {source.port_keys[0]: float(rng.uniform(0.0, 5.0))}
    return [(slots, e, {}, {}, None), (slots, e, given, {}, None), (slots, e, given,
            limits, 0.5 * source.p_bn), (slots, source.e_min, {}, limits, None)]  # fmt: skip


def test_a_problem_from_its_key_is_the_problem_to_the_bit() -> None:
    rng = np.random.default_rng(0)
    seen = 0
    for source, horizon in sources():
        again = pickle.loads(pickle.dumps(source))  # as the worker holds it
        for slots, e, given, limits, p_bn in inputs(source, horizon, rng):
            mine = source.problem(slots, e, given, limits, p_bn)
            key = problem_key(slots, e, given, limits, p_bn)
            assert again.problem_of(pickle.loads(pickle.dumps(key))).identical(mine)
            seen += 1
    assert seen > 80


def test_keys_tell_every_input_apart() -> None:
    slots = np.arange(24)
    given = {3: np.linspace(-5.0, 5.0, 24)}
    base = problem_key(slots, 20.0, given, {}, None)
    bumped = {3: given[3].copy()}
    bumped[3][7] = np.nextafter(bumped[3][7], np.inf)
    others = [problem_key(slots + 1, 20.0, given, {}, None),
              problem_key(slots, float(np.nextafter(20.0, 21.0)), given, {}, None),
              problem_key(slots, 20.0, bumped, {}, None),
              problem_key(slots, 20.0, {4: given[3]}, {}, None),
              problem_key(slots, 20.0, given, {3: 1.0}, None),
              problem_key(slots, 20.0, given, {}, 4.0)]  # fmt: skip
    assert all(k != base for k in others) and len(set(others)) == len(others)
    assert problem_key(np.arange(24), 20.0, {3: given[3].copy()}, {}, None) == base
    assert problem_key(slots, -0.0, {}, {}, None) != problem_key(slots, 0.0, {}, {}, None)


def test_the_agent_builds_by_its_source() -> None:
    """GerAgent.mmpc_problem is its source's problem with its own fault limits."""
    model = GridModel(random_scenario(1, n=6))
    slots = np.arange(model.scenario.horizon) + 5
    for a in model.ger_agents:
        a.port_limits = {a.ports[0][1]: 1.5}
        a.p_bn_limit = 0.25
        e = float(model.fleet.e_b[a.index])
        want = a.source.problem(slots, e, {}, a.port_limits, 0.25)
        assert a.mmpc_problem(slots, e, {}).identical(want)
        assert a.problem_key(slots, e, {}) == problem_key(slots, e, {}, a.port_limits, 0.25)


def test_a_problem_outside_its_bounds_is_refused_from_its_key_too() -> None:
    source, horizon = sources()[0]
    slots = np.arange(horizon)
    bad = problem_key(slots, source.e_max + 1.0, {}, {}, None)
    with pytest.raises(Exception) as mine:
        source.problem(slots, source.e_max + 1.0, {}, {}, None)
    with pytest.raises(type(mine.value)):
        source.problem_of(bad)
