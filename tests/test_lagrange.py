"""The closed-form MMPC plans of ``ger_abm.control.lagrange`` against the QP route."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.control import MmpcProblem, solve_mmpc
from ger_abm.control.lagrange import decoupled_plan, slave_plan
from ger_abm.control.mmpc import energy_trajectory, objective_terms
from tests.conftest import random_master
from tests.test_exact import _enumerated_optimum


def random_slave(seed: int, t: int = 24, *, drain: float = 0.0, e_init: float | None = None,
                 p_bn: float = 80.0, etas: tuple[float, float] = (0.9, 0.9)) -> MmpcProblem:  # fmt: skip
    """A slave with random given ports; ``drain`` kW shifts its U-layer balance (> 0: the
    buffer must discharge on average, so E_min binds; < 0: E_max)."""
    rng = np.random.default_rng(seed)
    given_ = np.vstack([rng.uniform(-60, 60, t), rng.uniform(-40, 40, t)])
    return MmpcProblem(
        p_ref=given_,
        alpha=[0.1, 0.1],
        p_rn=[160.0, 160.0],
        p_u_var=rng.normal(0.0, 30.0, t) - drain,
        e_init=float(rng.uniform(12, 38) if e_init is None else e_init),
        e_min=10.0,
        e_max=40.0,
        p_bn=p_bn,
        eta_ch=etas[0],
        eta_dis=etas[1],
        role="slave",
        p_r_given=given_,
    )


def _reference(prob: MmpcProblem):  # -> MmpcResult
    return solve_mmpc(prob, "exact", closed_form=False)


def _check_against_the_qps(prob: MmpcProblem, p_b: np.ndarray, value: float, bound: float,
                           *, unique: bool = True) -> None:  # fmt: skip
    """A closed-form plan: feasible, its value (2), its bound below it and below the QP
    route's proven optimum, and not worse than that optimum; with ``unique`` (a convex
    instance: E_min alone binds) the same plan as the QP route's."""
    ref = _reference(prob)
    assert ref.success and ref.extras["proven_optimal"], ref.message
    assert np.all(np.abs(p_b) <= prob.p_bn)
    e = energy_trajectory(p_b, prob.e_init, prob.dt_h, prob.eta_ch, prob.eta_dis)
    tol_e = 1e-9 * prob.e_max
    assert e.min() >= prob.e_min - tol_e and e.max() <= prob.e_max + tol_e
    assert value == pytest.approx(objective_terms(prob, prob.p_r_given, p_b)[0], rel=1e-12, abs=1e-12)
    scale = max(value, 1.0)
    assert bound <= value
    # Weak duality: the bound is below every plan's value, the QP route's optimum included;
    # and proven to round-off, the plan no worse than that optimum.  The QP route's plans
    # may leave the energy bounds by its feasibility tolerance (~1e-8 kWh), which can buy
    # ~1e-7 kW^2: hence 1e-6 relative.
    assert bound <= ref.objective + 1e-6 * scale
    assert value <= ref.objective + 1e-6 * scale
    assert value >= float(ref.extras["lower_bound"]) - 1e-9 * scale  # type: ignore[arg-type]
    if unique:  # strictly convex in P_B: the plans agree to Clarabel's accuracy
        np.testing.assert_allclose(p_b, ref.p_b, rtol=0, atol=2e-3)


@pytest.mark.parametrize("seed", range(40))
def test_the_taut_string_is_the_qp_route_s_optimum_where_e_min_binds(seed: int) -> None:
    prob = random_slave(seed, drain=25.0, e_init=float(np.random.default_rng(seed).uniform(11, 30)))
    assert decoupled_plan(prob) is None  # E_min binds: the decoupled plan leaves the bounds
    out = slave_plan(prob)
    assert out is not None, "E_min alone binds: the problem is convex, the bound must prove it"
    _check_against_the_qps(prob, *out)


@pytest.mark.parametrize("seed", range(24))
def test_where_e_max_binds_a_proven_plan_is_the_optimum_and_the_rest_go_to_the_qps(seed: int) -> None:
    prob = random_slave(seed, drain=-25.0, e_init=float(np.random.default_rng(seed).uniform(25, 39)))
    out = slave_plan(prob)
    if out is not None:
        _check_against_the_qps(prob, *out, unique=False)
    res = solve_mmpc(prob, "exact")
    ref = _reference(prob)
    assert res.success == ref.success and res.extras["proven_optimal"]
    assert res.objective <= ref.objective + 1e-9 * max(ref.objective, 1.0)


def test_some_e_max_instances_are_proven_too() -> None:
    """Where E_max binds, the per-interval problems are not convex (lam < 0 rewards burning
    energy: discharging while the balance wants a charge, to make room) and the sweep's
    linear pieces miss the jump between charge and discharge: a quarter of these instances
    prove (6 of 24 when written), the rest go to the QPs."""
    proven = sum(
        slave_plan(random_slave(s, drain=-25.0, e_init=float(np.random.default_rng(s).uniform(25, 39))))
        is not None
        for s in range(24)
    )
    assert proven >= 5


def test_small_horizons_match_the_enumerated_optimum() -> None:
    """Against all 2^T charge/discharge patterns (the true, non-convex problem)."""
    proven = 0
    for seed in range(16):
        rng = np.random.default_rng(50 + seed)
        prob = random_slave(seed, t=6, drain=float(rng.choice([-40.0, 40.0])),
                            e_init=float(rng.uniform(12, 38)))  # fmt: skip
        out = slave_plan(prob)
        if out is None:
            continue
        proven += 1
        best = _enumerated_optimum(prob)
        _p_b, value, bound = out
        assert bound <= best + 1e-9 * max(best, 1.0)
        assert abs(value - best) <= 1e-6 * max(best, 1.0)
    assert proven >= 10  # 14 of 16 when written


#: The ratings and efficiencies the hypothesis tests draw from (lossless, lopsided, tiny).
_P_BN = st.sampled_from([0.5, 5.0, 30.0, 80.0, 400.0])
_ETAS = st.sampled_from([(0.9, 0.9), (1.0, 1.0), (0.8, 0.95), (0.5, 1.0)])


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    t=st.integers(1, 30),
    drain=st.floats(-60.0, 60.0),
    e_init=st.floats(10.0, 40.0),
    p_bn=_P_BN,
    etas=_ETAS,
)
def test_every_plan_it_returns_is_feasible_and_proven(seed, t, drain, e_init, p_bn, etas) -> None:
    """Whatever it returns is feasible, its bound a valid one and its value no worse
    (checked against the QP route's proven optimum); where it returns nothing the QP
    route solves it."""
    prob = random_slave(seed, t=t, drain=drain, e_init=e_init, p_bn=p_bn, etas=etas)
    out = slave_plan(prob)
    if out is not None:
        # Where E_max binds the problem is not convex and two plans may be optimal (found:
        # P_BN = 0.5 kW, eta_ch = 0.5, one plan charging 0.5 kW where the other idles).
        _check_against_the_qps(prob, *out, unique=False)


@pytest.mark.parametrize("seed", range(12))
def test_the_decoupled_plan_is_the_qp_route_s_optimum(seed: int) -> None:
    prob = random_slave(seed, drain=0.0, e_init=25.0)
    rng = np.random.default_rng(seed)
    # tau = -(sum P_R + P_U) = -p_u_var here (P_ref = the given ports): a small balance
    prob = dataclasses.replace(prob, p_u_var=rng.normal(0.0, 3.0, 24))
    out = decoupled_plan(prob)
    assert out is not None
    p_r, p_b, value = out
    _check_against_the_qps(prob, p_b, value, value)
    np.testing.assert_array_equal(p_r, prob.p_r_given)


def _quiet_master(seed: int) -> MmpcProblem:
    """A master whose buffer can take the balance with every port at its reference."""
    rng = np.random.default_rng(seed)
    t = 24
    p_ref = np.vstack([rng.uniform(-50, 50, t), rng.uniform(-50, 50, t)])
    # P_B = -(sum P_ref + P_U) = -p_u_var (P_U = p_u_var - sum P_ref): a small balance
    return random_master(seed, p_ref=p_ref, p_u_var=rng.normal(0, 3.0, t), e_init=25.0)


@pytest.mark.parametrize("seed", range(8))
def test_a_master_s_decoupled_plan_is_the_two_stage_optimum(seed: int) -> None:
    prob = _quiet_master(seed)
    out = decoupled_plan(prob)
    assert out is not None
    p_r, p_b, value = out
    assert value == 0.0
    np.testing.assert_array_equal(p_r, prob.p_ref)
    ref = _reference(prob)
    assert ref.extras["proven_optimal"] and ref.objective <= 1e-6
    np.testing.assert_allclose(p_r, ref.p_r, atol=2e-3)
    np.testing.assert_allclose(p_b, ref.p_b, atol=2e-3)
    res = solve_mmpc(prob, "exact")
    assert res.extras["closed_form"] == "decoupled" and res.extras["qp_solves"] == 0
    assert res.success and res.objective == 0.0 and res.objective_tie_break == 0.0


def test_a_master_without_a_tie_break_or_with_a_reference_past_its_rating_takes_the_qps() -> None:
    prob = _quiet_master(0)
    assert decoupled_plan(dataclasses.replace(prob, tie_break=0.0)) is None
    over = prob.p_ref.copy()
    over[0, 3] = 1.5 * prob.p_rn[0]
    assert decoupled_plan(dataclasses.replace(prob, p_ref=over)) is None


def test_solve_exact_names_the_closed_form_and_can_be_told_not_to_use_it() -> None:
    prob = random_slave(3, drain=25.0, e_init=15.0)
    res = solve_mmpc(prob, "exact")
    assert res.extras["closed_form"] == "taut string" and res.extras["qp_solves"] == 0
    assert res.extras["proven_optimal"] and "taut string" in res.message
    ref = solve_mmpc(prob, "exact", closed_form=False)
    assert "closed_form" not in ref.extras and int(ref.extras["qp_solves"]) >= 1  # type: ignore[call-overload]


def _busy_master(seed: int, drain: float = 8.0, e_init: float = 14.0) -> MmpcProblem:
    """A master whose ports can stay in their bands but not on their references: the
    balance at the references drains the buffer (``drain`` kW on average) into E_min."""
    rng = np.random.default_rng(seed)
    t = 24
    p_ref = np.vstack([rng.uniform(-60, 60, t), rng.uniform(-60, 60, t), rng.uniform(-30, 30, t)])
    return MmpcProblem(p_ref=p_ref, alpha=[0.2, 0.3, 0.5], p_rn=[160.0, 160.0, 200.0],
                       p_u_var=rng.normal(0.0, 10.0, t) - drain, e_init=e_init, e_min=10.0,
                       e_max=40.0, p_bn=80.0)  # fmt: skip


def _check_master_against_the_qps(prob: MmpcProblem, p_r: np.ndarray, p_b: np.ndarray,
                                  value: float) -> None:  # fmt: skip
    """Every port in its band (so (2) = 0, its least value), the plan feasible, its
    tie-break value that term of the plan, and no worse than the QP route's plan (within
    the QP route's gap where it proved its tie-break)."""
    res = dataclasses.replace(solve_mmpc(prob, "exact", closed_form=False))
    ref_tie = res.objective_tie_break / prob.tie_break
    from ger_abm.control.problem import band_violation, finish_plan

    assert np.abs(band_violation(p_r, prob.p_ref, prob.alpha)).max() <= 1e-9
    done = finish_plan(prob, p_r, p_b, method="exact", solver_ok=True, solver_message="",
                       solve_time_s=0.0, n_evaluations=0)  # fmt: skip
    assert done.success, done.message
    assert done.objective_tie_break / prob.tie_break == pytest.approx(value, rel=1e-12)
    assert value <= ref_tie + 1e-6 * max(ref_tie, 1.0)
    if res.extras.get("tie_break_proven"):
        assert value >= ref_tie - max(1e-4 * ref_tie, 1e-3)


@pytest.mark.parametrize("seed", range(16))
def test_a_busy_master_s_taut_string_is_no_worse_than_the_qp_route(seed: int) -> None:
    from ger_abm.control.lagrange import master_plan

    prob = _busy_master(seed)
    assert decoupled_plan(prob) is None
    out = master_plan(prob)
    assert out is not None, "E_min alone binds and the bands can take it: it must prove"
    _check_master_against_the_qps(prob, *out)


def test_where_the_qp_route_s_tie_break_is_unproven_the_taut_string_is_better() -> None:
    """The QP route's tie-break stage has no tree (its best rounding where its relaxation
    burns energy): on such instances the taut string's proven plan costs less."""
    from ger_abm.control.lagrange import master_plan

    better = 0
    for seed in range(30):
        prob = _busy_master(seed, drain=-5.0, e_init=38.0)  # near E_max: the relaxation burns
        out = master_plan(prob)
        ref = solve_mmpc(prob, "exact", closed_form=False)
        if out is None or ref.extras.get("tie_break_proven"):
            continue
        _check_master_against_the_qps(prob, *out)
        better += out[2] < ref.objective_tie_break / prob.tie_break - 1e-3
    assert better >= 6  # 12 of 30 when written


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10_000), drain=st.floats(-60.0, 60.0), e_init=st.floats(10.0, 40.0),
       spike=st.floats(-500.0, 500.0), at=st.integers(0, 23))  # fmt: skip
def test_every_master_plan_it_returns_is_feasible_in_band_and_no_worse(
    seed, drain, e_init, spike, at
) -> None:
    """With a U-layer spike of up to 500 kW in one interval (beyond what the bands and the
    buffer can take: then no closed form)."""
    from ger_abm.control.lagrange import master_plan

    prob = _busy_master(seed, drain=drain, e_init=e_init)
    v = prob.p_u_var.copy()
    v[at] += spike
    prob = dataclasses.replace(prob, p_u_var=v)
    out = master_plan(prob)
    if out is not None:
        _check_master_against_the_qps(prob, *out)


def test_a_master_with_a_band_it_cannot_keep_goes_to_the_qps() -> None:
    from ger_abm.control.lagrange import master_plan

    prob = _busy_master(1, drain=30.0, e_init=16.0)  # more than the bands can take
    assert master_plan(prob) is None
    res = solve_mmpc(prob, "exact")
    assert "closed_form" not in res.extras and res.objective > 0.0


def test_a_master_interval_no_buffer_power_can_balance_goes_to_the_qps() -> None:
    """A U-layer deficit of 400 kW in one interval: the ports in their bands and the buffer
    at its rating cannot take it, so (2) > 0 and the closed form must not answer (it once
    returned a plan off the balance (4) by 387 kW, its bound infinite)."""
    from ger_abm.control.lagrange import master_plan

    prob = _busy_master(2)
    assert master_plan(prob) is not None
    v = prob.p_u_var.copy()
    v[5] -= 400.0
    hard = dataclasses.replace(prob, p_u_var=v)
    assert master_plan(hard) is None
    res = solve_mmpc(hard, "exact")
    assert res.success and "closed_form" not in res.extras and res.objective > 0.0


def test_a_master_needing_more_than_its_buffer_s_rating_at_its_references_is_not_decoupled() -> None:
    """P_B at the references is 90 kW in one interval (P_BN 80), the energy within its
    bounds: the decoupled plan must not answer (a review's mutant without the rating check
    returned a plan 10 kW over it)."""
    t = 4
    prob = MmpcProblem(p_ref=np.array([[50.0] * t, [-20.0] * t]), alpha=[0.5, 0.5],
                       p_rn=[160.0, 160.0], p_u_var=np.array([0.0, -90.0, 60.0, 0.0]),
                       e_init=25.0, e_min=0.0, e_max=100.0, p_bn=80.0)  # fmt: skip
    assert decoupled_plan(prob) is None
    res = solve_mmpc(prob, "exact")
    assert res.success and res.max_violation <= 1e-6


def test_a_master_s_ports_stay_within_their_ratings_where_a_band_reaches_past_one() -> None:
    """(1 + alpha) P_ref = 195 kW on a 160 kW port, and E_min holds the buffer below the
    balance at the references: within its rating the port cannot rise far enough (it
    would need 162 kW), so no plan keeps every port in its band and the closed form must
    not answer (a review's mutant that dropped the rating from the ports' range answered,
    the port at 161.9 kW)."""
    from ger_abm.control.lagrange import master_plan

    t = 4
    prob = MmpcProblem(p_ref=np.array([[150.0] * t, [10.0] * t]), alpha=[0.3, 0.01],
                       p_rn=[160.0, 160.0], p_u_var=np.full(t, -40.0), e_init=31.1,
                       e_min=0.0, e_max=40.0, p_bn=80.0)  # fmt: skip
    assert master_plan(prob) is None
    res = solve_mmpc(prob, "exact")
    assert res.success and "closed_form" not in res.extras and res.objective > 0.0
    assert np.all(np.abs(res.p_r) <= prob.p_rn[:, None] + 1e-6)
    # with room for the buffer (E_init 40 kWh) the port stays in band and within rating
    roomy = dataclasses.replace(prob, e_init=40.0)
    out = master_plan(roomy)
    assert out is not None and np.all(np.abs(out[0]) <= prob.p_rn[:, None])
    _check_master_against_the_qps(roomy, *out)
    res = solve_mmpc(roomy, "exact")
    assert res.extras["closed_form"] == "taut string"
    assert res.extras["tie_break_proven"] and res.extras["proven_optimal"]


def _swinging(t: int, seed: int = 0) -> tuple[MmpcProblem, MmpcProblem]:
    """A slave and a master over ``t`` intervals whose balance swings every 2 h, touching
    both bounds again and again (a review's instances of long horizons)."""
    rng = np.random.default_rng(seed)
    k = np.arange(t)
    given_ = np.vstack([rng.uniform(-20, 20, t), rng.uniform(-20, 20, t)])
    slave = MmpcProblem(p_ref=given_, alpha=[0.1, 0.1], p_rn=[160.0, 160.0],
                        p_u_var=60 * np.sin(2 * np.pi * k / 8) + rng.normal(0, 5, t) - 3,
                        e_init=20.0, e_min=10.0, e_max=30.0, p_bn=80.0, role="slave",
                        p_r_given=given_)  # fmt: skip
    p_ref = np.vstack([rng.uniform(-60, 60, t), rng.uniform(-60, 60, t), rng.uniform(-30, 30, t)])
    master = MmpcProblem(p_ref=p_ref, alpha=[0.2, 0.3, 0.5], p_rn=[160.0, 160.0, 200.0],
                         p_u_var=25 * np.sin(2 * np.pi * k / 8) - 4, e_init=20.0, e_min=10.0,
                         e_max=30.0, p_bn=80.0)  # fmt: skip
    return slave, master


def test_a_long_horizon_s_master_touching_both_bounds_again_and_again() -> None:
    """96 intervals, a dozen stretches: the windowed sweep's plan is the QP route's."""
    from ger_abm.control.lagrange import master_plan

    _, master = _swinging(96)
    out = master_plan(master)
    assert out is not None
    _check_master_against_the_qps(master, *out)


def test_horizons_past_the_sweeps_limit_go_to_the_qps() -> None:
    from ger_abm.control.lagrange import _SWEEP_MAX_T, master_plan

    slave, master = _swinging(_SWEEP_MAX_T + 1)
    assert slave_plan(slave) is None and master_plan(master) is None


# --- the branch and bound with taut strings (E_max binding, a duality gap) ---------------


def _e_max_slave(seed: int, t: int = 24, **kw) -> MmpcProblem:  # type: ignore[no-untyped-def]
    """A slave whose balance charges it (25 kW on average) from near E_max."""
    return random_slave(seed, t=t, drain=-25.0,
                        e_init=float(np.random.default_rng(seed).uniform(25, 39)), **kw)  # fmt: skip


def _gap(value: float) -> float:
    """kW^2: the QP route's and the branch and bound's default gaps at a value."""
    return max(1e-4 * abs(value), 1e-3)


def test_the_jump_price_is_where_both_sides_cost_the_same() -> None:
    """Below it discharging is better, above it charging; both cost the same at it, the
    ratings clipping a side or not; none where the balance wants a discharge or the buffer
    is lossless."""
    from ger_abm.control.lagrange import _jump_price, _response

    tau = np.array([-1.0, -30.0, -300.0, -2000.0, 0.0, 5.0])
    for bn, ec, ed in ((80.0, 0.9, 0.9), (5.0, 0.8, 0.95), (400.0, 0.5, 1.0), (0.5, 0.9, 0.9)):
        lam = _jump_price(tau, bn, ec, ed)
        assert np.all(np.isnan(lam[4:])) and np.all(lam[:4] < 0)

        def on(side: int, at: np.ndarray, bn=bn, ec=ec, ed=ed) -> np.ndarray:  # type: ignore[no-untyped-def]
            return _response(tau[:4], at, bn, ec, ed, np.full(4, side))[1]

        scale = np.maximum(tau[:4] ** 2, 1.0)
        np.testing.assert_allclose(on(1, lam[:4]) / scale, on(0, lam[:4]) / scale, rtol=0, atol=1e-9)
        step = 1e-6 * np.abs(lam[:4]) + 1e-9
        assert np.all(on(1, lam[:4] - step) <= on(0, lam[:4] - step))
        assert np.all(on(0, lam[:4] + step) <= on(1, lam[:4] + step))
    assert np.all(np.isnan(_jump_price(tau, 80.0, 1.0, 1.0)))


def test_the_root_s_bound_is_the_hull_relaxation_s() -> None:
    """The root's relaxation (each interval's cost at its convex envelope in the drain)
    is the QP route's hull relaxation: their bounds agree (to the hull's throughput term,
    at most 2.5e-4 kW^2, and Clarabel's accuracy), and so do their plans' net powers."""
    from ger_abm.control.exact import _MU_SLACK_KW2, _base, _hull_model, _Qp
    from ger_abm.control.lagrange import _SlaveTree

    checked = mixed = 0
    for seed in range(24):
        prob = _e_max_slave(seed)
        if slave_plan(prob) is not None:
            continue
        tree = _SlaveTree(prob)
        found = tree.node(np.full(prob.horizon, -1))
        assert found is not None
        hull = _hull_model(prob)
        qp = _Qp(hull, 200)
        x, _, _, _ = qp.solve(hull.b)
        hull_value = float(hull.q @ x) / hull.scale * _base(prob) ** 2
        assert found[0] == pytest.approx(hull_value, rel=1e-6, abs=2 * _MU_SLACK_KW2 + 1e-6)
        # and its plan, the sides mixed where it sits inside a jump's window (2e-4 kW apart
        # at most when written)
        net = (x[hull.d] - x[hull.c]) * _base(prob)
        np.testing.assert_allclose(found[2], net, rtol=0, atol=1e-3)
        checked += 1
        mixed += bool(found[1].any())  # the relaxation mixes an interval's sides
    # (the others: slave_plan's grid holds no jump, and its sweep interpolated across one)
    assert checked >= 10 and mixed >= 5


def test_the_branch_and_bound_proves_what_the_taut_string_cannot() -> None:
    """Every E_max instance whose taut string is unproven: the tree's plan is feasible,
    its value no worse than the QP route's proven optimum (within the gap both prove to)
    and its bound below both; solve_exact takes it, with no QP."""
    from ger_abm.control.lagrange import slave_branch_and_bound

    hard = 0
    for seed in range(24):
        prob = _e_max_slave(seed)
        if slave_plan(prob) is not None:
            continue
        hard += 1
        out = slave_branch_and_bound(prob, 1e-4, 1e-3)
        assert out is not None
        p_b, value, bound, sweeps = out
        assert 1 <= sweeps <= 100 and bound <= value <= bound + _gap(value)
        ref = _reference(prob)
        assert ref.success and ref.extras["proven_optimal"]
        e = energy_trajectory(p_b, prob.e_init, prob.dt_h, prob.eta_ch, prob.eta_dis)
        assert e.min() >= prob.e_min - 1e-9 and e.max() <= prob.e_max + 1e-9
        assert np.all(np.abs(p_b) <= prob.p_bn)
        assert value == pytest.approx(objective_terms(prob, prob.p_r_given, p_b)[0], rel=1e-12)
        assert value <= ref.objective + _gap(ref.objective)
        assert value >= float(ref.extras["lower_bound"]) - 1e-6  # type: ignore[arg-type]
        assert bound <= ref.objective + 1e-6 * max(ref.objective, 1.0)
        res = solve_mmpc(prob, "exact")
        assert res.extras["closed_form"] == "branch and bound" and res.extras["qp_solves"] == 0
        assert res.success and res.extras["proven_optimal"] and res.extras["sweeps"] == sweeps
        np.testing.assert_array_equal(res.p_b, p_b)
    assert hard >= 10


def test_the_branch_and_bound_matches_the_enumerated_optimum() -> None:
    """Against all 2^T charge/discharge patterns of small E_max instances."""
    from ger_abm.control.lagrange import slave_branch_and_bound

    hard = 0
    for seed in range(40):
        prob = _e_max_slave(seed, t=7)
        if slave_plan(prob) is not None:
            continue
        hard += 1
        best = _enumerated_optimum(prob)
        out = slave_branch_and_bound(prob, 1e-4, 1e-3)
        assert out is not None
        _p_b, value, bound, _ = out
        assert bound <= best + 1e-7 * max(best, 1.0)
        assert best - 1e-6 * max(best, 1.0) <= value <= best + _gap(best)
    assert hard >= 5


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    t=st.integers(1, 30),
    drain=st.floats(-80.0, 0.0),
    e_init=st.floats(20.0, 40.0),
    p_bn=_P_BN,
    etas=_ETAS,
)
def test_whatever_the_branch_and_bound_returns_is_feasible_and_within_the_gap(
    seed, t, drain, e_init, p_bn, etas
) -> None:  # fmt: skip
    """Random instances charged towards E_max (and some towards E_min): a plan it returns
    is feasible, and within the gap of the QP route's proven optimum; none where the QP
    route finds the problem infeasible."""
    from ger_abm.control.lagrange import slave_branch_and_bound

    prob = random_slave(seed, t=t, drain=drain, e_init=e_init, p_bn=p_bn, etas=etas)
    out = slave_branch_and_bound(prob, 1e-4, 1e-3)
    ref = _reference(prob)
    if out is None:
        return
    p_b, value, bound, _ = out
    assert bound <= value <= bound + _gap(value)
    e = energy_trajectory(p_b, prob.e_init, prob.dt_h, prob.eta_ch, prob.eta_dis)
    tol_e = 1e-9 * prob.e_max
    assert e.min() >= prob.e_min - tol_e and e.max() <= prob.e_max + tol_e
    assert np.all(np.abs(p_b) <= prob.p_bn)
    assert ref.success, ref.message  # it found a plan: the problem has one
    if ref.extras["proven_optimal"]:
        assert value <= ref.objective + _gap(ref.objective) + 1e-6 * max(ref.objective, 1.0)
        assert bound <= ref.objective + 1e-6 * max(ref.objective, 1.0)


def test_where_a_sweep_finds_no_multipliers_the_qps_solve_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every node holds plans (P_B = 0 is on both sides), so a sweep that finds none is
    round-off or a fault: the problem goes to the QP route, no node is closed for it."""
    import ger_abm.control.lagrange as lg

    prob = next(p for p in (_e_max_slave(s) for s in range(24)) if slave_plan(p) is None)
    assert lg.slave_branch_and_bound(prob, 1e-4, 1e-3) is not None
    monkeypatch.setattr(lg, "_sweep", lambda *a, **k: None)
    assert lg.slave_branch_and_bound(prob, 1e-4, 1e-3) is None
    res = solve_mmpc(prob, "exact")
    assert "closed_form" not in res.extras and res.success and res.extras["proven_optimal"]


def test_a_plan_that_leaves_the_bounds_is_no_incumbent(monkeypatch: pytest.MonkeyPatch) -> None:
    import ger_abm.control.lagrange as lg

    prob = next(p for p in (_e_max_slave(s) for s in range(24)) if slave_plan(p) is None)
    tree = lg._SlaveTree(prob)
    side = (tree.tau >= 0).astype(int)
    assert tree.plan(side) is not None
    # multipliers of 0: every interval takes its own balance, which charges past E_max
    monkeypatch.setattr(lg, "_sweep", lambda grid, drains, *a: np.zeros(drains.shape[0]))
    assert tree.plan(side) is None


def _small_slave(seed: int) -> MmpcProblem:
    """A small slave of the review's kinds: charged towards E_max or not, exact zeros and
    duplicates in the balance, lossless to very lossy buffers, E_init at a bound, a
    narrow energy range, dt of 3 min to 1 h."""
    rng = np.random.default_rng(seed)
    t = int(rng.integers(1, 6))
    kind = int(rng.integers(0, 5))
    scale = float(rng.choice([1.0, 10.0, 30.0, 100.0, 300.0]))
    tau = rng.normal(0, scale, t) + float(rng.uniform(-3, 1)) * scale
    if kind == 1:
        tau = -np.abs(tau)
    elif kind == 2:
        tau = np.round(tau / scale) * scale
    elif kind == 3:
        tau[rng.random(t) < 0.4] = 0.0
    e_min, e_max = 10.0, 40.0
    r = float(rng.random())
    e_init = e_max if r < 0.15 else e_min if r < 0.25 else float(rng.uniform(35.0, e_max))
    if kind == 4:
        e_max = e_min + float(rng.choice([1e-3, 0.1, 1.0]))
        e_init = float(rng.uniform(e_min, e_max))
    etas = [(0.9, 0.9), (1.0, 1.0), (0.5, 1.0), (1.0, 0.5), (0.3, 0.3)][int(rng.integers(0, 5))]
    zero = np.zeros((1, t))
    return MmpcProblem(p_ref=zero, alpha=[0.1], p_rn=[160.0], p_u_var=-tau, e_init=e_init,
                       e_min=e_min, e_max=e_max, p_bn=float(rng.choice([0.5, 5.0, 30.0, 400.0])),
                       eta_ch=etas[0], eta_dis=etas[1], dt_h=float(rng.choice([0.05, 0.25, 1.0])),
                       role="slave", p_r_given=zero.copy())  # fmt: skip


def _degenerate_slave() -> MmpcProblem:
    """The review's instance where a node's sweep ends on a free tail at B with a negative
    level before it (a tie the sweep resolves against the multipliers' signs): no interval
    mixes its sides, the rounding does not meet the bound, and the tree must not close the
    node as if it did (it hands the problem to the QPs)."""
    zero = np.zeros((1, 4))
    return MmpcProblem(p_ref=zero, alpha=[0.1], p_rn=[160.0],
                       p_u_var=[331.91599782001066, 2.9063852273606017, 381.53929472106074,
                                233.0477053192886],
                       e_init=39.191264527991436, e_min=10.0, e_max=40.0, p_bn=30.0,
                       eta_ch=1.0, eta_dis=0.5, dt_h=1.0, role="slave", p_r_given=zero.copy())  # fmt: skip


def test_the_tree_s_plans_and_bounds_against_enumeration_on_small_odd_instances() -> None:
    """Whatever the tree returns on 150 small instances (and the degenerate one): its bound
    at most the enumerated optimum, its plan within the gap of it."""
    from ger_abm.control.lagrange import slave_branch_and_bound

    returned = 0
    for prob in [_degenerate_slave(), *(_small_slave(s) for s in range(150))]:
        out = slave_branch_and_bound(prob, 1e-4, 1e-3)
        if out is None:
            continue
        returned += 1
        best = _enumerated_optimum(prob)
        p_b, value, bound, _ = out
        scale = max(best, 1.0)
        assert bound <= best + 1e-7 * scale, (bound, best)
        assert bound <= value <= bound + _gap(value), (bound, value)  # what it claims
        # (the enumeration's QPs are Clarabel's: a few 1e-6 kW^2 off near 0)
        assert best - 1e-6 * scale - 1e-5 <= value <= best + _gap(best), (value, best)
        e = energy_trajectory(p_b, prob.e_init, prob.dt_h, prob.eta_ch, prob.eta_dis)
        tol_e = 1e-9 * prob.e_max
        assert e.min() >= prob.e_min - tol_e and e.max() <= prob.e_max + tol_e
        # A loose gap stops the tree with nodes open below its incumbent: its bound must
        # still be one (the least of the open and closed nodes'), below the optimum.
        loose = slave_branch_and_bound(prob, 0.3, 0.0)
        if loose is not None:
            assert loose[2] <= best + 1e-7 * scale
            assert loose[2] <= loose[1] and loose[1] - loose[2] <= 0.3 * loose[1] + 1e-9
    assert returned >= 120


def test_the_tree_leaves_horizons_past_96_intervals_to_the_qps() -> None:
    """Past 96 intervals a sweep costs too much for a tree of them (at 288 it was twice
    as slow as the QP route): those problems go to the QPs at once."""
    from ger_abm.control.lagrange import _BB_MAX_T, slave_branch_and_bound

    for t, expect in ((_BB_MAX_T, True), (_BB_MAX_T + 1, False)):
        probs = [random_slave(s, t=t, drain=-25.0, e_init=38.0) for s in range(6)]
        hard = [p for p in probs if slave_plan(p) is None]
        assert hard
        assert any(slave_branch_and_bound(p, 1e-4, 1e-3) is not None for p in hard) == expect


def test_a_master_s_tree_closes_the_tie_break_s_dual_gap_near_e_max() -> None:
    """Near E_max (the tie-break's intervals not convex in the drain) the sweep's bound
    falls short; the tree's plan keeps every port in its band, is feasible, its bound is
    a bound (no plan of the QP route's lies below it) and its value is within the gap of
    the QP route's tie-break (on these instances never proven, and up to 1.5 times the tree's)."""
    from ger_abm.control.lagrange import master_branch_and_bound, master_plan
    from ger_abm.control.problem import band_violation, finish_plan

    gap = [p for p in (_busy_master(s, drain=-5.0, e_init=38.0) for s in range(30))
           if master_plan(p) is None]  # fmt: skip
    assert len(gap) >= 10
    for prob in gap:
        out = master_branch_and_bound(prob, 1e-4, 1e-3)
        assert out is not None
        p_r, p_b, value, bound, sweeps = out
        assert 1 <= sweeps <= 100 and bound <= value + 1e-9
        ref = solve_mmpc(prob, "exact", closed_form=False)
        ref_tie = ref.objective_tie_break / prob.tie_break
        assert bound <= ref_tie + 1e-6 * max(ref_tie, 1.0)  # a lower bound of every plan
        assert np.abs(band_violation(p_r, prob.p_ref, prob.alpha)).max() <= 1e-9
        done = finish_plan(prob, p_r, p_b, method="exact", solver_ok=True, solver_message="",
                           solve_time_s=0.0, n_evaluations=0)  # fmt: skip
        assert done.success, done.message
        assert done.objective == 0.0
        assert done.objective_tie_break / prob.tie_break == pytest.approx(value, rel=1e-12)
        assert value <= ref_tie + max(1e-4 * ref_tie, 1e-3)
        res = solve_mmpc(prob, "exact")
        assert res.extras["closed_form"] == "branch and bound" and res.extras["qp_solves"] == 0
        assert res.extras["tie_break_proven"] and res.extras["proven_optimal"]
        assert res.objective_tie_break == done.objective_tie_break


def _enumerated_tie_break(prob: MmpcProblem) -> float:
    """The tie-break stage with J = 0 (every port in its band) minimised over every
    charge/discharge pattern: 2^T convex QPs of the QP route's model (small T only),
    its value ``sum omega (P_R - P_ref)^2`` in kW^2 from the QP's port powers."""
    import itertools

    from ger_abm.control.exact import _capped, _master_model, _Qp

    model = _master_model(prob, j_fixed=np.zeros(prob.p_ref.shape))
    base = max(float(prob.p_rn.max()), prob.p_bn)
    qp = _Qp(model, 200)
    best = np.inf
    ns, t = prob.p_ref.shape
    for bits in itertools.product((0, 1), repeat=t):
        x, ok, _, _ = qp.solve(_capped(model, np.array(bits), prob.p_bn / base))
        if ok:
            p_r = x[: ns * t].reshape(ns, t) * base
            best = min(best, float(np.sum(prob.omega[:, None] * (p_r - prob.p_ref) ** 2)))
    return best


def test_a_master_s_tree_matches_the_enumerated_tie_break() -> None:
    """Differential test of the master's tree against all 2^T direction patterns (T = 8,
    near E_max, where the sweep's bound falls short)."""
    from ger_abm.control.lagrange import master_branch_and_bound, master_plan

    checked = 0
    for seed in range(16):
        rng = np.random.default_rng(seed)
        t = 8
        p_ref = np.vstack([rng.uniform(-60, 60, t), rng.uniform(-60, 60, t),
                           rng.uniform(-30, 30, t)])  # fmt: skip
        prob = MmpcProblem(p_ref=p_ref, alpha=[0.2, 0.3, 0.5], p_rn=[160.0, 160.0, 200.0],
                           p_u_var=rng.normal(0.0, 10.0, t) + 10.0, e_init=38.0, e_min=10.0,
                           e_max=40.0, p_bn=80.0)  # fmt: skip
        if master_plan(prob) is not None:
            continue
        out = master_branch_and_bound(prob, 1e-4, 1e-3)
        if out is None:
            continue
        best = _enumerated_tie_break(prob)
        _, _, value, bound, _ = out
        assert bound <= best + 1e-6 * max(best, 1.0), (seed, bound, best)
        # the root's bound, the dual function at its multipliers, bounds every pattern
        from ger_abm.control.lagrange import _MasterTree, _Ports
        from ger_abm.control.problem import u_layer_power

        tree = _MasterTree(prob, _Ports(prob), u_layer_power(prob.p_u_var, prob.p_ref))
        root = tree.node(tree.start)
        assert root is not None and root[0] <= best + 1e-6 * max(best, 1.0), (seed, root[0], best)
        assert value <= best + max(1e-4 * best, 1e-3) + 1e-6 * max(best, 1.0), (seed, value, best)
        checked += 1
    assert checked >= 5


def test_a_master_s_tree_closes_a_child_that_holds_no_plan() -> None:
    """An interval the root fixes to one side can leave a child with no buffer power its
    ports can balance: that child is empty and closed, not the end of the tree (a
    review's instance; the 2^T enumeration's optimum 3749.1794 kW^2)."""
    from ger_abm.control.lagrange import master_branch_and_bound, master_plan

    r = 138.21381033098925
    prob = MmpcProblem(
        p_ref=[[-r, r, -r, r, r, -r, r, r, -r]], alpha=[1.0], p_rn=[r],
        p_u_var=[24.295652995431883, 45.66534655273439, 12.168260943443306, 18.024811859749533,
                 23.53347760419091, 9.933637799809832, 44.31260473091828, 8.556103224956694,
                 38.592750535165806],
        e_init=35.8998913477499, e_min=10.0, e_max=40.0, p_bn=80.0, eta_ch=0.5, eta_dis=0.5,
    )  # fmt: skip
    assert master_plan(prob) is None
    out = master_branch_and_bound(prob, 1e-4, 1e-3)
    assert out is not None
    best = _enumerated_tie_break(prob)
    assert best == pytest.approx(3749.1794, rel=1e-7)
    assert out[3] <= best + 1e-6 * best and out[2] <= best + max(1e-4 * best, 1e-3)


def _master_sides_one_at_a_time(ports, p_u, lam, problem):  # type: ignore[no-untyped-def]
    """The reference: ``_master_sides`` as it was, one side per pass."""
    from ger_abm.control.problem import buffer_drain

    bn, ec, ed = problem.p_bn, problem.eta_ch, problem.eta_dis
    s_min, s_max = ports.s_kinks[:, :1], ports.s_kinks[:, -1:]
    p_lo = np.maximum(-bn, -p_u[:, None] - s_max)
    p_hi = np.minimum(bn, -p_u[:, None] - s_min)
    out = []
    for c, lo, hi in ((lam * ec, p_lo, np.minimum(0.0, p_hi)),
                      (lam / ed, np.maximum(0.0, p_lo), p_hi)):  # fmt: skip
        p = np.clip(-p_u[:, None] - ports.supply(c), lo, hi)
        p_r = ports.take(ports.price(-p_u[:, None] - p))
        q = ports.cost(p_r) + lam * buffer_drain(p, ec, ed)
        out.append((p, np.where(lo <= hi, q, np.inf), p_r))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_a_master_s_sides_side_by_side_are_one_side_at_a_time_bit_for_bit(seed: int) -> None:
    """``_master_sides`` takes both sides in one pass (side by side along the last axis):
    the same bits as one side per pass, at the kinks (with 0 beside them, as master_plan
    and the tree ask), at zero and at a sweep's multipliers; and master_plan, its tree
    and the decoupled plans give what they gave with the reference in its place."""
    from ger_abm.control import lagrange
    from ger_abm.control.problem import u_layer_power

    for prob in (_busy_master(seed), _busy_master(seed, drain=-5.0, e_init=38.0), _quiet_master(seed)):
        ports = lagrange._Ports(prob)
        p_u = u_layer_power(prob.p_u_var, prob.p_ref)
        t = prob.horizon
        kinks = lagrange._master_kinks(prob, ports, p_u)
        rng = np.random.default_rng(seed)
        for lam in (np.concatenate([kinks, np.zeros((t, 1))], axis=1), np.zeros((t, 1)),
                    rng.normal(0, 5, (t, 1)), np.full((t, 3), -0.0)):  # fmt: skip
            got = lagrange._master_sides(ports, p_u, lam, prob)
            want = _master_sides_one_at_a_time(ports, p_u, lam, prob)
            for g, w in zip(got, want, strict=True):
                for a, b in zip(g, w, strict=True):
                    assert a.shape == b.shape and a.tobytes() == b.tobytes()
        plan = lagrange.master_plan(prob)
        tree = lagrange.master_branch_and_bound(prob, 1e-4, 1e-3)
        before = lagrange._master_sides
        lagrange._master_sides = _master_sides_one_at_a_time  # type: ignore[assignment]
        try:
            plan_ref = lagrange.master_plan(prob)
            tree_ref = lagrange.master_branch_and_bound(prob, 1e-4, 1e-3)
        finally:
            lagrange._master_sides = before  # type: ignore[assignment]
        for x, y in ((plan, plan_ref), (tree, tree_ref)):
            assert (x is None) == (y is None)
            if x is not None and y is not None:
                for a, b in zip(x, y, strict=True):
                    assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
