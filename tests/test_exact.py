"""The exact QP: feasibility, optimality against the GA and the relaxation bound, slaves."""

from __future__ import annotations

import numpy as np
import pytest

from ger_abm.control import MmpcProblem, solve_mmpc
from tests.conftest import TABLE3, random_master


@pytest.mark.parametrize("seed", range(8))
def test_exact_plans_are_feasible(seed: int) -> None:
    res = solve_mmpc(random_master(seed), "exact")
    assert res.success, res.message
    assert res.max_violation < 1e-5
    np.testing.assert_allclose(res.balance_residual, 0.0, atol=1e-6)
    assert res.e_ref.min() >= 10.0 - 1e-5 and res.e_ref.max() <= 40.0 + 1e-5  # kWh


@pytest.mark.parametrize("seed", [0, 2, 5, 9, 11])
def test_exact_not_above_ga(seed: int) -> None:
    prob = random_master(seed)
    ex = solve_mmpc(prob, "exact")
    ga = solve_mmpc(prob, "ga", seed=seed, pop_size=40, n_gen=60)
    assert ga.success and ex.success
    # Branch and bound proves optimality within 1e-4 relative / 1e-3 absolute.
    assert ex.extras["proven_optimal"]
    tol = max(1e-4 * ex.total_objective, 1e-3)
    assert ex.total_objective <= ga.total_objective + tol
    # (the QP solver's own accuracy is about 3e-6 kW^2 absolute at this scale)
    assert ex.extras["lower_bound"] <= ga.total_objective + 1e-5


def test_tight_relaxation_is_optimal_against_perturbations() -> None:
    """Where the relaxation is tight, no feasible nearby plan does better."""
    # Deficits only: E_max never binds, so burning energy cannot help the relaxation.
    rng = np.random.default_rng(0)
    prob = random_master(0, p_u_var=-np.abs(rng.normal(0, 40, 24)), e_init=25.0)
    ex = solve_mmpc(prob, "exact")
    assert "not tight" not in ex.message
    from ger_abm.control.ga import _prepare, decode, encode, fitness

    c = _prepare(prob)
    g0 = encode(prob, ex.p_b, c)
    rng = np.random.default_rng(1)
    genes = np.clip(g0 + rng.normal(0, 0.02, size=(200, g0.size)), 0, 1)
    p_b, p_r, short = decode(prob, genes, c)
    f = fitness(prob, p_b, p_r, c)
    assert np.all(short == 0)
    assert f.min() >= ex.total_objective * (1 - 1e-6)


def test_slave_follows_its_given_ports() -> None:
    t = 8
    p_ref = np.full((2, t), 50.0)
    given = p_ref + np.array([[10.0] * t, [-5.0] * t])  # the masters take 5 kW more net
    prob = MmpcProblem(
        p_ref=p_ref, p_u_var=np.zeros(t), e_init=25.0, role="slave", p_r_given=given, **TABLE3
    )
    res = solve_mmpc(prob, "exact")
    assert res.success, res.message
    np.testing.assert_allclose(res.p_b, -5.0, atol=1e-5)  # the buffer charges the 5 kW
    np.testing.assert_allclose(res.balance_residual, 0.0, atol=1e-5)
    np.testing.assert_array_equal(res.p_r, given)


def test_slave_mismatch_when_buffer_is_full() -> None:
    def slave(t: int) -> MmpcProblem:
        p_ref = np.full((1, t), 50.0)
        return MmpcProblem(
            p_ref=p_ref,
            alpha=[0.1],
            p_rn=[160.0],
            p_u_var=np.full(t, 100.0),
            e_init=40.0,
            e_min=10.0,
            e_max=40.0,
            p_bn=80.0,
            role="slave",
            p_r_given=p_ref,
        )

    # One interval: a full buffer cannot charge, so load control must cover all 100 kW.
    res = solve_mmpc(slave(1), "exact")
    np.testing.assert_allclose(res.balance_residual, 100.0, atol=1e-4)
    # Four: discharging first makes room to absorb later, which the quadratic rewards
    # (the relaxation alone would "absorb" by charging and discharging at once).
    res = solve_mmpc(slave(4), "exact")
    assert res.success, res.message
    assert res.objective < 4 * 100.0**2
    assert res.p_b[0] > 0  # it discharges first
    assert res.e_ref.max() <= 40.0 + 1e-6
    ga = solve_mmpc(slave(4), "ga", seed=0, pop_size=30, n_gen=60)
    assert res.objective <= ga.objective + 1e-6 * ga.objective
