"""The exact QP: feasibility, optimality against the GA and the relaxation bound, slaves."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from ger_abm.control import MmpcProblem, solve_mmpc
from ger_abm.control.mmpc import objective_terms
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
    # Branch and bound proves (2) optimal within 1e-4 relative / 1e-3 absolute.  The
    # tie-break is the exact solve's second stage, so (2) is what compares with the GA.
    assert ex.extras["proven_optimal"]
    tol = max(1e-4 * ex.objective, 1e-3)
    assert ex.objective <= ga.objective + tol
    # (the QP solver's own accuracy is about 3e-6 kW^2 absolute at this scale)
    assert ex.extras["lower_bound"] <= ga.objective + 1e-5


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


def _enumerated_optimum(prob: MmpcProblem) -> float:
    """(2) minimised over every charge/discharge pattern: 2^T convex QPs (small T only)."""
    from ger_abm.control.exact import _capped, _master_model, _Qp, _slave_model

    model = _master_model(prob) if prob.role == "master" else _slave_model(prob)
    base = max(float(prob.p_rn.max()), prob.p_bn)
    qp = _Qp(model, 200)
    best = np.inf
    for bits in itertools.product((0, 1), repeat=prob.horizon):
        x, ok, _, _ = qp.solve(_capped(model, np.array(bits), prob.p_bn / base))
        if ok:
            mu = model.mu * float(np.sum(x[model.d] + x[model.c]))
            best = min(best, (qp.value(x) - mu + model.const) * base**2)
    return best


def _surplus_master(seed: int, t: int = 6) -> MmpcProblem:
    """A master near E_max with U-layer surpluses: the split relaxation burns energy."""
    rng = np.random.default_rng(100 + seed)
    return random_master(
        seed, t=t, p_u_var=np.abs(rng.normal(0.0, 60.0, t)), e_init=float(rng.uniform(33, 39))
    )


@pytest.mark.parametrize("seed", range(6))
def test_branch_and_bound_matches_enumeration(seed: int) -> None:
    """Differential test of the proof against all 2^T direction patterns."""
    prob = _surplus_master(seed)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact")
    assert res.success and res.extras["proven_optimal"], res.message
    tol = max(1e-4 * best, 1e-3)
    assert abs(res.objective - best) <= tol
    assert res.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)


def test_enumeration_instances_need_the_tree() -> None:
    """The instances above are not solved by the split relaxation alone."""
    messages = [solve_mmpc(_surplus_master(seed), "exact").message for seed in range(6)]
    assert sum("not tight" in m for m in messages) >= 3


@pytest.mark.parametrize("seed", range(4))
def test_slave_branch_and_bound_matches_enumeration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = 6
    p_ref = np.vstack([rng.uniform(-60, 60, t)])
    prob = MmpcProblem(
        p_ref=p_ref,
        alpha=[0.1],
        p_rn=[160.0],
        p_u_var=np.abs(rng.normal(0.0, 60.0, t)),
        e_init=float(rng.uniform(33, 39)),
        e_min=10.0,
        e_max=40.0,
        p_bn=80.0,
        role="slave",
        p_r_given=p_ref,
    )
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact")
    assert res.success and res.extras["proven_optimal"], res.message
    assert abs(res.objective - best) <= max(1e-4 * best, 1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_hull_bound_is_valid_and_tighter(seed: int) -> None:
    """The hull relaxation lies between the split relaxation and the true optimum."""
    from ger_abm.control.exact import _hull_model, _master_model, _Qp

    prob = _surplus_master(seed)
    base = max(float(prob.p_rn.max()), prob.p_bn)
    best = _enumerated_optimum(prob)
    split = _master_model(prob)
    qs = _Qp(split, 200)
    xs, ok_s, _, _ = qs.solve()
    split_bound = (qs.value(xs) - split.mu * float(np.sum(xs[split.d] + xs[split.c]))) * base**2
    hull = _hull_model(prob)
    qh = _Qp(hull, 200)
    xh, ok_h, msg, _ = qh.solve()
    assert ok_s and ok_h, msg
    mu_term = hull.mu * float(np.sum(xh[hull.d] + xh[hull.c]))
    hull_bound = (float(hull.q @ xh) / hull.scale - mu_term) * base**2
    scale = max(best, 1.0)
    assert split_bound - 1e-6 * scale <= hull_bound <= best + 1e-6 * scale


def test_tie_break_stage_keeps_the_proven_objective() -> None:
    """Stage 2 changes the ports only where (2) does not see it, and moves them to P_ref."""
    for seed in range(4):
        prob = random_master(seed)
        with_tie = solve_mmpc(prob, "exact")
        without = solve_mmpc(dataclasses.replace(prob, tie_break=0.0), "exact")
        assert with_tie.objective == pytest.approx(without.objective, rel=1e-6, abs=1e-5)
        assert with_tie.objective_tie_break <= (
            objective_terms(prob, without.p_r, without.p_b)[1] + 1e-6
        )


def test_fast_path_is_feasible_without_proof() -> None:
    prob = _surplus_master(0, t=24)
    fast = solve_mmpc(prob, "exact", max_nodes=2)
    full = solve_mmpc(prob, "exact")
    assert fast.success and fast.max_violation < 1e-5
    assert fast.objective >= full.objective - max(1e-4 * full.objective, 1e-3)


def _wide_instance(seed: int) -> MmpcProblem:
    """Random small problems over wide ranges: 1-3 ports, T 4-6, eta in [0.7, 1], E_init on
    either bound a quarter of the time each, tight port ratings, masters and slaves."""
    rng = np.random.default_rng(seed)
    t, ns = int(rng.integers(4, 7)), int(rng.integers(1, 4))
    role = "master" if rng.random() < 0.6 else "slave"
    p_ref = rng.uniform(-100, 120, (ns, t))
    p_rn = rng.uniform(40, 200, ns) if rng.random() < 0.3 else np.full(ns, 160.0)
    if rng.random() < 0.7:
        p_rn = np.maximum(p_rn, np.abs(p_ref).max(axis=1) * 1.01)
    sign = rng.choice([-1.0, 1.0, 0.0])
    p_u = rng.normal(0, rng.uniform(20, 120), t)
    p_u = sign * np.abs(p_u) if sign else p_u
    e_min = float(rng.uniform(0, 20))
    e_max = e_min + float(rng.uniform(2, 40))
    r = rng.random()
    e_init = e_max if r < 0.25 else e_min if r < 0.45 else float(rng.uniform(e_min, e_max))
    kw: dict[str, object] = dict(
        p_ref=p_ref,
        alpha=rng.uniform(0.02, 0.5, ns),
        p_rn=p_rn,
        p_u_var=p_u,
        e_init=e_init,
        e_min=e_min,
        e_max=e_max,
        p_bn=float(rng.uniform(10, 120)),
        eta_ch=float(rng.uniform(0.7, 1.0)),
        eta_dis=float(rng.uniform(0.7, 1.0)),
        dt_h=float(rng.choice([0.25, 0.5, 1.0])),
        role=role,
    )
    if role == "slave":
        kw["p_r_given"] = p_ref + rng.normal(0, 20, (ns, t))
    return MmpcProblem(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(0, 60, 3))
def test_exact_matches_enumeration_over_wide_ranges(seed: int) -> None:
    """Every feasible instance is solved, proven and within the gap; bounds are valid."""
    prob = _wide_instance(seed)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact")
    assert res.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)  # type: ignore[operator]
    if not np.isfinite(best):
        assert not res.success
        return
    assert res.success and res.extras["proven_optimal"], res.message
    assert res.objective <= best + max(1e-4 * best, 1e-3)


@pytest.mark.parametrize("seed", range(1, 60, 3))
def test_solve_limit_never_claims_a_proof(seed: int) -> None:
    """With 3 solves allowed, a proof is claimed only where it holds; the bound stays valid."""
    prob = _wide_instance(seed)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact", max_nodes=3)
    assert res.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)  # type: ignore[operator]
    if res.success and res.extras["proven_optimal"]:
        assert res.objective <= best + max(1e-4 * best, 1e-3)


def test_max_nodes_below_two_is_refused() -> None:
    from ger_abm.errors import ConfigError

    with pytest.raises(ConfigError, match="max_nodes = 1 must be an int >= 2"):
        solve_mmpc(random_master(0), "exact", max_nodes=1)


def _full_buffer_master(seed: int, t: int = 24) -> MmpcProblem:
    """A master like the hard ones of the scale runs (``benchmarks/bench_hard_mmpc.py``):
    its buffer full (E_init = E_max), smooth references, a small U-layer variation, so (2)
    is small (0-30 kW^2) and many intervals' directions nearly indifferent."""
    rng = np.random.default_rng(seed)
    k = np.arange(t)
    p_ref = np.vstack(
        [
            rng.uniform(-20, 0) + rng.uniform(-1, 1) * k,
            rng.uniform(-5, 5) + 4 * np.sin(k / rng.uniform(3, 8)),
            np.full(t, rng.choice([20.0, -15.0])),
        ]
    )
    return MmpcProblem(
        p_ref=p_ref,
        alpha=[0.15] * 3,
        p_rn=[160.0, 160.0, 200.0],
        p_u_var=rng.normal(0, 5, t),
        e_init=40.0,
        e_min=10.0,
        e_max=40.0,
        p_bn=80.0,
        eta_ch=0.9,
        eta_dis=0.9,
        dt_h=0.25,
        role="master",
    )


@pytest.mark.parametrize("seed", [13, 14, 28])
def test_hard_full_buffer_masters_are_proven_within_the_budget(seed: int) -> None:
    """With the hull's objective in base units these spent all 400 solves, unproven (the
    solver's dual ~0.01 kW^2 short, above gap_abs); scaled, they prove in tens."""
    res = solve_mmpc(_full_buffer_master(seed), "exact", max_nodes=400)
    assert res.extras["proven_optimal"], res.message
    assert res.extras["qp_solves"] <= 100
    assert res.extras["lower_bound"] <= res.objective


@pytest.mark.parametrize("seed", [14, 28, 33])
def test_strong_branching_tries_the_earliest_intervals_first(seed: int) -> None:
    """On full-buffer masters the first interval's direction is the one that raises the
    bound; tried in order of overlap, last, these took 36-41 solves; earliest first, 10-11."""
    res = solve_mmpc(_full_buffer_master(seed), "exact", max_nodes=400)
    assert res.extras["proven_optimal"], res.message
    assert res.extras["qp_solves"] <= 20


def test_strong_branching_stops_at_a_candidate_with_a_pruned_child() -> None:
    """A plateau (every node's bound ~0, the first incumbents 30-90 kW^2): trying every
    interval at every node took 156 solves; a candidate with a child to prune ends the
    search, and the tree dives to the zero optimum."""
    res = solve_mmpc(_full_buffer_master(39), "exact", max_nodes=400)
    assert res.extras["proven_optimal"], res.message
    assert res.objective <= 1e-3
    assert res.extras["qp_solves"] <= 30


def test_the_lower_bound_never_falls_as_the_tree_grows(monkeypatch: pytest.MonkeyPatch) -> None:
    """A node's bound is at least its parent's, so more solves never lower the reported
    bound.  The hull unscaled keeps this instance in the tree for hundreds of solves,
    where a node's own dual bound came out up to 0.02 kW^2 below its parent's."""
    from ger_abm.control import exact

    monkeypatch.setattr(exact, "_HULL_SCALE", 1.0)
    prob = _full_buffer_master(13)
    lbs = [solve_mmpc(prob, "exact", max_nodes=k).extras["lower_bound"] for k in range(8, 48, 3)]
    assert all(b >= a for a, b in itertools.pairwise(lbs)), lbs


@pytest.mark.parametrize("seed", range(6))
def test_full_buffer_masters_match_enumeration(seed: int) -> None:
    """Differential test of the proof on small full-buffer masters, all 2^8 patterns."""
    prob = _full_buffer_master(seed, t=8)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact")
    assert res.success and res.extras["proven_optimal"], res.message
    assert abs(res.objective - best) <= max(1e-4 * best, 1e-3)
    assert res.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)  # type: ignore[operator]


def _scipy_csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]):
    """The reference: scipy's COO route."""
    from scipy import sparse

    return sparse.csc_matrix((vals, (rows, cols)), shape=shape)


def _same_arrays(fast, ref) -> None:
    assert fast.shape == ref.shape
    np.testing.assert_array_equal(fast.indptr, ref.indptr)
    np.testing.assert_array_equal(fast.indices, ref.indices)
    assert fast.data.tobytes() == ref.data.tobytes()  # bit for bit, explicit zeros kept


@pytest.mark.parametrize("seed", range(20))
def test_csc_builder_equals_scipys(seed: int) -> None:
    """The numpy CSC builder against scipy's COO -> CSC: same arrays, bit for bit, with
    duplicate pairs summed, explicit zeros kept, empty rows and columns."""
    from ger_abm.control.exact import _csc

    rng = np.random.default_rng(seed)
    m, n = int(rng.integers(1, 30)), int(rng.integers(1, 30))
    k = int(rng.integers(0, 60))
    rows, cols = rng.integers(0, m, k), rng.integers(0, n, k)
    vals = np.where(rng.random(k) < 0.2, 0.0, rng.normal(0.0, 3.0, k))
    # Duplicates of at most two entries: their sum is exact in either order (scipy's sort
    # within a column is not stable, so three or more could differ in the last bit; the
    # models below have none, which the next test checks).
    _, first = np.unique(rows * n + cols, return_index=True)
    rows, cols, vals = rows[first], cols[first], vals[first]
    twice = np.flatnonzero(rng.random(first.size) < 0.3)
    rows, cols = (np.concatenate([a, a[twice]]) for a in (rows, cols))
    vals = np.concatenate([vals, rng.normal(0.0, 3.0, twice.size)])
    order = rng.permutation(rows.size)
    rows, cols, vals = rows[order], cols[order], vals[order]
    _same_arrays(_csc(rows, cols, vals, (m, n)), _scipy_csc(rows, cols, vals, (m, n)))


@pytest.mark.parametrize("seed", range(6))
def test_models_are_built_as_scipy_would_and_p_is_upper(seed: int) -> None:
    """Every model's A (stacked blocks) and P equal scipy's construction of the same
    triplets; P is its own upper triangle (Clarabel is given it as is); no model has a
    duplicate entry."""
    from scipy import sparse

    from ger_abm.control import exact

    built: list[tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]] = []

    def spy(rows, cols, vals, shape):
        built.append((rows.copy(), cols.copy(), vals.copy(), shape))
        return fast(rows, cols, vals, shape)

    fast = exact._csc
    prob = _surplus_master(seed)
    j = np.zeros((prob.n_ports, prob.horizon))
    rng = np.random.default_rng(seed)
    p_ref = rng.uniform(-60, 60, (2, 6))
    sl = MmpcProblem(
        p_ref=p_ref, alpha=[0.1, 0.1], p_rn=[160.0, 160.0],
        p_u_var=np.abs(rng.normal(0.0, 60.0, 6)), e_init=float(rng.uniform(11, 39)),
        e_min=10.0, e_max=40.0, p_bn=80.0, role="slave", p_r_given=p_ref,
    )  # fmt: skip
    try:
        exact._csc = spy
        models = [
            exact._master_model(prob),
            exact._master_model(prob, j_fixed=j),
            exact._hull_model(prob),
            exact._slave_model(sl),
            exact._hull_model(sl),
        ]
    finally:
        exact._csc = fast
    for rows, cols, vals, shape in built:
        _same_arrays(fast(rows, cols, vals, shape), _scipy_csc(rows, cols, vals, shape))
        assert np.unique(rows * shape[1] + cols).size == rows.size
    for model in models:
        upper = sparse.triu(model.p_mat, format="csc")
        _same_arrays(model.p_mat, upper)


def _same_structure_variants(seed: int, k: int = 4) -> list[MmpcProblem]:
    """A wide instance and ``k - 1`` more with new data (references, ratings, P_U, E_init,
    bounds, given ports) and its structure (sizes, efficiencies, dt, and a master's weights
    omega = 1 / alpha: a GER's ports keep their alpha from period to period)."""
    base = _wide_instance(seed)
    rng = np.random.default_rng(1000 + seed)
    out = [base]
    ns, t = base.n_ports, base.horizon
    for _ in range(k - 1):
        p_ref = rng.uniform(-100, 120, (ns, t))
        e_min = float(rng.uniform(0, 20))
        e_max = e_min + float(rng.uniform(2, 40))
        kw: dict[str, object] = dict(
            p_ref=p_ref,
            p_rn=np.maximum(rng.uniform(40, 200, ns), np.abs(p_ref).max(axis=1) * 1.01),
            p_u_var=rng.normal(0, rng.uniform(20, 120), t), e_min=e_min, e_max=e_max,
            e_init=float(rng.choice([e_min, e_max, rng.uniform(e_min, e_max)])),
            p_bn=float(rng.uniform(10, 120)),
        )  # fmt: skip
        if base.role == "slave":
            kw["p_r_given"] = p_ref + rng.normal(0, 20, (ns, t))
        out.append(dataclasses.replace(base, **kw))  # type: ignore[arg-type]
    return out


@pytest.mark.parametrize("seed", range(0, 40, 3))
def test_a_cached_model_has_the_matrices_of_a_fresh_one(seed: int) -> None:
    """Where the cache reuses a model's matrices, a fresh build has those very matrices and
    the same q, b and caps: the structure key holds everything the matrices depend on."""
    from ger_abm.control.exact import _master_model, _slave_model, _structure

    probs = _same_structure_variants(seed)
    builders = [(0, lambda p, like: _slave_model(p, like))] if probs[0].role == "slave" else [
        (1, lambda p, like: _master_model(p, like=like)),
        (2, lambda p, like: _master_model(p, j_fixed=np.ones((p.n_ports, p.horizon)), like=like)),
    ]  # fmt: skip
    for stage, build in builders:
        first = build(probs[0], None)
        for p in probs[1:]:
            assert _structure(p, stage, 200) == _structure(probs[0], stage, 200)
            fresh, like = build(p, None), build(p, first)
            _same_arrays(fresh.a, first.a)
            _same_arrays(fresh.p_mat, first.p_mat)
            for name in ("q", "b", "cap_d", "cap_c", "d", "c", "floor_d", "floor_c"):
                np.testing.assert_array_equal(getattr(like, name), getattr(fresh, name), name)
            assert like.const == fresh.const


@pytest.mark.parametrize("seed", range(0, 60, 4))
def test_reused_solvers_prove_the_same_optimum_as_fresh_ones(seed: int) -> None:
    """A differential test of the cache against fresh solvers on random instances that
    share a structure: each solved and proven alike, within the gap of the enumerated
    optimum, the plans equal to the solver's accuracy where the optimum is unique."""
    from ger_abm.control.exact import SolverCache

    cache = SolverCache()
    for prob in _same_structure_variants(seed):
        fresh = solve_mmpc(prob, "exact", closed_form=False)
        reused = solve_mmpc(prob, "exact", cache=cache, closed_form=False)
        assert reused.success == fresh.success
        assert reused.extras["proven_optimal"] == fresh.extras["proven_optimal"]
        if not fresh.success:
            continue
        best = _enumerated_optimum(prob)
        assert reused.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)  # type: ignore[operator]
        assert reused.objective <= best + max(1e-4 * best, 1e-3)
        assert abs(reused.objective - fresh.objective) <= max(1e-4 * best, 1e-3)
    assert cache.builds <= 3 and cache.reuses >= 3  # one structure: set up once a stage


@pytest.mark.parametrize("seed", range(0, 48, 3))
def test_the_released_bound_of_a_direction_fixed_solve_is_a_valid_lower_bound(seed: int) -> None:
    """The dual of a solve with every direction fixed, released to the relaxation's caps,
    bounds the relaxation (and the enumerated optimum) from below, for any directions."""
    from ger_abm.control.exact import (
        _base,
        _capped,
        _master_model,
        _Qp,
        _released_bound,
        _slave_model,
    )

    prob = _wide_instance(seed)
    model = _master_model(prob) if prob.role == "master" else _slave_model(prob)
    base = _base(prob)
    bn = prob.p_bn / base
    qp = _Qp(model, 200)
    x, ok, _, _ = qp.solve(model.b)
    relaxed = (qp.value(x) + model.const) * base**2 if ok else -np.inf
    best = _enumerated_optimum(prob)
    rng = np.random.default_rng(seed)
    for _ in range(4):
        fixed = rng.integers(0, 2, prob.horizon)
        _, ok_f, _, _ = qp.solve(_capped(model, fixed, bn))
        if not ok_f:
            continue
        bound = _released_bound(qp, model, fixed, bn) * base**2
        slack = 1e-6 * max(abs(relaxed), 1.0)
        assert bound <= relaxed + slack
        assert bound <= best + slack


@pytest.mark.parametrize("seed", range(0, 60, 5))
def test_a_wrong_guess_goes_on_to_the_tree_and_still_finds_the_optimum(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every direction guessed wrong: the first solve is not taken, the stage goes on as
    without a guess, and the result is the enumerated optimum, proven."""
    import ger_abm.control.exact as ex

    prob = _wide_instance(seed)
    right = ex._guess(prob)
    monkeypatch.setattr(ex, "_guess", lambda p: 1 - right)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact")
    if not np.isfinite(best):
        assert not res.success
        return
    assert res.success and res.extras["proven_optimal"], res.message
    assert res.objective <= best + max(1e-4 * best, 1e-3)
    assert res.extras["lower_bound"] <= best + 1e-6 * max(best, 1.0)  # type: ignore[operator]


@pytest.mark.parametrize(("seed", "max_nodes"), [(34, 4), (35, 4), (1, 3)])
def test_a_small_solve_budget_is_not_spent_on_a_guess(seed: int, max_nodes: int) -> None:
    """Instances a review found proven within 3-4 solves before guesses and not after (a
    guess that does not prove took a node of the budget): proven again, at the optimum."""
    prob = _wide_instance(seed)
    best = _enumerated_optimum(prob)
    res = solve_mmpc(prob, "exact", max_nodes=max_nodes)
    assert res.success and res.extras["proven_optimal"], res.message
    assert res.objective <= best + max(1e-4 * best, 1e-3)


def test_no_stage_solves_the_same_qp_twice(monkeypatch: pytest.MonkeyPatch) -> None:
    """A guess that does not prove is the first incumbent, and its directions are not
    solved again (stage 2's start is its guess: a review counted 159 repeats in 457
    stages)."""
    import ger_abm.control.exact as ex

    seen: set[tuple[int, bytes]] | None = None
    repeats = 0
    real_solve, real_bb = ex._Qp.solve, ex._branch_and_bound

    def solve(self, b=None):  # type: ignore[no-untyped-def]
        nonlocal repeats
        if seen is not None and b is not None:
            key = (id(self), b.tobytes())
            repeats += key in seen
            seen.add(key)
        return real_solve(self, b)

    def stage(*args, **kwargs):  # type: ignore[no-untyped-def]
        nonlocal seen
        seen = set()
        try:
            return real_bb(*args, **kwargs)
        finally:
            seen = None

    monkeypatch.setattr(ex._Qp, "solve", solve)
    monkeypatch.setattr(ex, "_branch_and_bound", stage)
    for seed in range(0, 120, 2):
        solve_mmpc(_wide_instance(seed), "exact")
    assert repeats == 0
