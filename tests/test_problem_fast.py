"""The engine's fast problem path against its references: :meth:`MmpcProblem.prechecked`
against the validating constructor, and the agents' cached port data and problems against
the per-port loop they replaced."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from ger_abm.control import MmpcProblem
from ger_abm.control.problem import _FIELDS
from ger_abm.engine import GridModel
from ger_abm.engine.spec import MIN_RATING
from ger_abm.errors import ConfigError
from tests.engine_helpers import random_scenario


def _random_fields(seed: int) -> dict[str, Any]:
    """Fields of a random master or slave problem, as the engine passes them."""
    rng = np.random.default_rng(seed)
    ns, t = int(rng.integers(1, 5)), int(rng.integers(1, 30))
    role = "master" if rng.random() < 0.5 else "slave"
    e_min = float(rng.uniform(0, 20))
    e_max = e_min + float(rng.uniform(1, 40))
    p_ref = rng.uniform(-100, 120, (ns, t))
    kw: dict[str, Any] = dict(
        p_ref=p_ref, alpha=rng.uniform(1e-3, 0.5, ns), p_rn=rng.uniform(1e-3, 200, ns),
        p_u_var=rng.normal(0, 40, t), e_min=e_min, e_max=e_max,
        e_init=float(rng.choice([e_min, e_max, rng.uniform(e_min, e_max)])),
        p_bn=float(rng.uniform(1e-3, 120)), eta_ch=float(rng.uniform(0.5, 1.0)),
        eta_dis=float(rng.uniform(0.5, 1.0)), dt_h=0.25, role=role,
    )  # fmt: skip
    if role == "slave":
        kw["alpha"][rng.random(ns) < 0.3] = 0.0
        kw["p_r_given"] = p_ref + rng.normal(0, 20, (ns, t))
    return kw


def _copied(kw: dict[str, Any]) -> dict[str, Any]:
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in kw.items()}


def _assert_same_problem(fast: MmpcProblem, ref: MmpcProblem) -> None:
    """Every field equal, bit for bit, of the same type; arrays float64 and read-only."""
    for name in _FIELDS:
        a, b = getattr(fast, name), getattr(ref, name)
        if isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray), name
            assert a.dtype == b.dtype == np.float64 and a.shape == b.shape, name
            assert np.array_equal(a, b), name
            assert not a.flags.writeable and not b.flags.writeable, name
        else:
            assert type(a) is type(b) and a == b, name


@pytest.mark.parametrize("seed", range(40))
def test_prechecked_equals_the_validated_problem(seed: int) -> None:
    kw = _random_fields(seed)
    _assert_same_problem(MmpcProblem.prechecked(**_copied(kw)), MmpcProblem(**_copied(kw)))


@pytest.mark.parametrize(
    "change",
    [
        {"e_init": -1.0},
        {"e_init": 1e9},
        {"e_init": float("nan")},
        {"p_ref": "nan"},
        {"p_u_var": "nan"},
        {"p_r_given": "nan"},
        {"p_r_given": "missing"},
        {"p_r_given": "on a master"},
        {"role": "neither"},
    ],
)
def test_prechecked_reports_bad_period_data_as_the_validated_constructor(
    change: dict[str, Any],
) -> None:
    """Data that change per period are checked: where bad, the same error as the validating
    constructor's, naming the field."""
    seed = next(s for s in range(100) if _random_fields(s)["role"] == "slave")
    kw = _random_fields(seed)
    (name, value), = change.items()
    if value == "nan":
        kw[name][..., -1] = np.nan
    elif value == "missing":
        kw["p_r_given"] = None
    elif value == "on a master":
        kw["role"] = "master"
        kw["alpha"] = np.maximum(kw["alpha"], 0.1)
    else:
        kw[name] = value
    with pytest.raises(ConfigError) as ref:
        MmpcProblem(**_copied(kw))
    with pytest.raises(ConfigError) as fast:
        MmpcProblem.prechecked(**_copied(kw))
    assert str(fast.value) == str(ref.value)


def _reference_port_data(agent: Any, slots: np.ndarray) -> tuple[np.ndarray, ...]:
    """``GerAgent.port_data`` as it was: a loop over the ports, every call."""
    refs, alphas, rns = [], [], []
    for kind, k, sign in agent.ports:
        if kind == "edge":
            e = agent.model.scenario.edges[k]
            refs.append(sign * np.asarray(e.p_ref_kw, dtype=float)[slots % np.size(e.p_ref_kw)])
            alphas.append(e.alpha_a if e.a == agent.index else e.alpha_b)
            rns.append(e.p_rn_kw)
        else:
            grid = agent.spec.grid
            refs.append(np.asarray(grid.p_ref_kw, dtype=float)[slots % np.size(grid.p_ref_kw)])
            alphas.append(grid.alpha)
            rns.append(grid.p_rn_kw)
        if agent.port_limits and k in agent.port_limits:
            rns[-1] = max(min(rns[-1], agent.port_limits[k]), MIN_RATING)
    return np.array(refs), np.array(alphas), np.array(rns)


def _reference_problem(agent: Any, slots: np.ndarray, e_now: float,
                       from_masters: dict[int, np.ndarray]) -> MmpcProblem:  # fmt: skip
    """``GerAgent.mmpc_problem`` as it was: the validating constructor."""
    g = agent.spec
    p_ref, alpha, p_rn = _reference_port_data(agent, slots)
    kwargs: dict[str, Any] = dict(
        p_ref=p_ref, alpha=alpha, p_rn=p_rn,
        p_u_var=np.asarray(g.p_u_var_kw, dtype=float)[slots % np.size(g.p_u_var_kw)],
        e_init=e_now, e_min=g.e_min_kwh, e_max=g.e_max_kwh,
        p_bn=g.p_bn_kw if agent.p_bn_limit is None else max(agent.p_bn_limit, MIN_RATING),
        eta_ch=g.eta_ch, eta_dis=g.eta_dis, dt_h=0.25, role=g.role,
    )  # fmt: skip
    if g.role == "slave":
        given = np.clip(p_ref, -p_rn[:, None], p_rn[:, None])
        for row, (kind, k, _sign) in enumerate(agent.ports):
            if kind == "edge" and k in from_masters:
                given[row] = from_masters[k]
        kwargs.update(p_r_given=given, alpha=np.maximum(alpha, 0.0))
    return MmpcProblem(**kwargs)


@pytest.mark.parametrize("seed", range(12))
def test_engine_problems_equal_the_validated_ones(seed: int) -> None:
    """On random networks (profiles of one length, or of several), with and without
    converter faults, every agent's port data and problem equal the reference loop's and
    the validating constructor's, bit for bit, period after period."""
    rng = np.random.default_rng(seed)
    sc = random_scenario(seed, n=int(rng.integers(3, 9)), master=seed % 4 != 3)
    if seed % 2:  # profiles of several lengths (the cyclic fallback)
        edges = tuple(dataclasses.replace(e, p_ref_kw=rng.normal(0, 15, int(rng.choice([48, 96,
                      7])))) for e in sc.edges)  # fmt: skip
        sc = dataclasses.replace(sc, edges=edges)
    model = GridModel(sc)
    for period in range(4):
        slots = int(rng.integers(0, 500)) + np.arange(int(rng.integers(1, 30)))
        for agent in model.ger_agents:
            if period >= 2 and rng.random() < 0.5:  # a converter's fault
                k = agent.ports[int(rng.integers(len(agent.ports)))][1]
                agent.port_limits[k] = float(rng.choice([0.0, rng.uniform(0, 300)]))
                agent.p_bn_limit = float(rng.uniform(0, 100))
            got = agent.port_data(slots)
            for a, b in zip(got, _reference_port_data(agent, slots), strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            g = agent.spec
            e_now = float(rng.uniform(g.e_min_kwh, g.e_max_kwh))
            masters = {k: rng.normal(0, 30, slots.size) for kind, k, _ in agent.ports
                       if kind == "edge" and rng.random() < 0.7}  # fmt: skip
            _assert_same_problem(agent.mmpc_problem(slots, e_now, masters),
                                 _reference_problem(agent, slots, e_now, masters))  # fmt: skip
