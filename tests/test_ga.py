"""The GA: feasible by construction, deterministic, elitist from its seeds; the exact split."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.control import solve_mmpc
from ger_abm.control.ga import _prepare, decode, encode, fitness, split_ports
from tests.conftest import random_master


@pytest.mark.parametrize("seed", range(4))
def test_ga_plans_are_feasible(seed: int) -> None:
    res = solve_mmpc(random_master(seed), "ga", seed=seed, pop_size=30, n_gen=30)
    assert res.success, res.message
    assert res.max_violation < 1e-9
    np.testing.assert_allclose(res.balance_residual, 0.0, atol=1e-9)


def test_ga_is_deterministic_per_seed() -> None:
    prob = random_master(3)
    a = solve_mmpc(prob, "ga", seed=7, pop_size=20, n_gen=15)
    b = solve_mmpc(prob, "ga", seed=7, pop_size=20, n_gen=15)
    c = solve_mmpc(prob, "ga", seed=8, pop_size=20, n_gen=15)
    np.testing.assert_array_equal(a.p_r, b.p_r)
    np.testing.assert_array_equal(a.p_b, b.p_b)
    assert not np.array_equal(a.p_b, c.p_b)


def test_warm_start_is_never_lost() -> None:
    """The warm start is in the first population and survival is elitist."""
    prob = random_master(1)
    ex = solve_mmpc(prob, "exact")
    ga = solve_mmpc(prob, "ga", seed=0, warm_start=ex, pop_size=20, n_gen=5)
    c = _prepare(prob)
    p_b, p_r, _ = decode(prob, encode(prob, ex.p_b, c)[None, :], c)
    assert ga.total_objective <= float(fitness(prob, p_b, p_r, c)[0]) + 1e-9


def test_encode_decode_round_trip() -> None:
    prob = random_master(4)
    ex = solve_mmpc(prob, "exact")
    p_b, _, short = decode(prob, encode(prob, ex.p_b)[None, :])
    np.testing.assert_allclose(p_b[0], ex.p_b, atol=1e-6)
    assert short[0] == 0.0


@given(st.floats(-320, 320), st.integers(0, 2**31))
@settings(max_examples=40, deadline=None)
def test_split_ports_is_the_optimal_split(total_kw: float, seed: int) -> None:
    """Against a dense 1-D search: with two ports, P_1 = S - P_0."""
    prob = random_master(seed % 1000, t=1)
    c = _prepare(prob)
    p = split_ports(np.array([total_kw]), c)[0]  # (Ns,)
    np.testing.assert_allclose(p.sum(), np.clip(total_kw, -320, 320), atol=1e-6)
    assert np.all(np.abs(p) <= 160 + 1e-9)

    def cost(p0: np.ndarray) -> np.ndarray:
        p1 = np.clip(total_kw, -320, 320) - p0
        cand = np.stack([p0, p1], axis=-1)[..., None]  # (n, Ns, T=1)
        out = fitness(prob, np.zeros((p0.size, 1)), cand, c)
        return np.where(np.abs(p1) <= 160, out, np.inf)

    grid = np.linspace(-160, 160, 6401)
    best = cost(grid).min()
    mine = fitness(prob, np.zeros((1, 1)), p.reshape(1, 2, 1), c)[0]
    assert mine <= best + 1e-6 * max(1.0, best)
