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
from tests.engine_helpers import assert_same_result, random_scenario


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


# ------------------------------------------------------------------ finish_plan

def _finish_as_before(problem: MmpcProblem, p_r: Any, p_b: Any, *, method: str,
                      solver_ok: bool, solver_message: str, solve_time_s: float,
                      n_evaluations: int, extras: dict[str, object] | None = None) -> Any:  # fmt: skip
    """``finish_plan`` as it was before the problem's terms were kept (and its helpers as
    they were: the band, J, E_ref, the shift and UC computed in full every time)."""
    from ger_abm.control.problem import MmpcResult
    from ger_abm.control.shift import ShiftResult

    def band(p_ref: Any, alpha: Any) -> tuple[Any, Any]:
        a = np.asarray(alpha, dtype=float)[:, None]
        b1, b2 = (1.0 - a) * p_ref, (1.0 + a) * p_ref
        return np.minimum(b1, b2), np.maximum(b1, b2)

    def shift(e_ref: Any, j: Any, *, e_min: float, e_max: float, dt_h: float,
              eta_ch: float, eta_dis: float, tol_kwh: float) -> ShiftResult:  # fmt: skip
        at_min = e_ref <= e_min + tol_kwh
        at_max = e_ref >= e_max - tol_kwh
        hit = at_min | at_max
        if not hit.any():
            return ShiftResult(None, None, None, 0.0, 0.0, e_ref.copy())
        t_a = int(hit.argmax())
        window = e_ref[: t_a + 1]
        j_sum = float(j[:, : t_a + 1].sum())
        if at_min[t_a]:
            branch, t_b = "min", int(np.argmax(window))
            delta_e_res = e_max - float(e_ref[t_b])
            delta_e_sh = max(0.0, min(dt_h * j_sum / eta_dis, delta_e_res))
        else:
            branch, t_b = "max", int(np.argmin(window))
            delta_e_res = e_min - float(e_ref[t_b])
            delta_e_sh = min(0.0, max(eta_ch * dt_h * j_sum, delta_e_res))
        me_ref = e_ref.copy()
        me_ref[: t_a + 1] += delta_e_sh
        return ShiftResult(t_a, t_b, branch, delta_e_res, delta_e_sh, me_ref)

    p_r = np.array(p_r, dtype=float)
    p_b = np.array(p_b, dtype=float)
    p_u = np.asarray(problem.p_u_var, dtype=float) - np.asarray(problem.p_ref).sum(axis=0)
    drain = np.maximum(p_b, 0.0) / problem.eta_dis + np.minimum(p_b, 0.0) * problem.eta_ch
    e_ref = np.asarray(problem.e_init, dtype=float)[..., None] - problem.dt_h * drain.cumsum(axis=-1)
    lo, hi = band(problem.p_ref, problem.alpha)
    j = p_r - p_r.clip(lo, hi)
    residual = p_r.sum(axis=0) + p_b + p_u
    if problem.role == "slave":
        obj, tie = float((residual**2).sum()), 0.0
    else:
        w = problem.omega[:, None]
        dev = p_r - problem.p_ref
        obj, tie = float((w * j**2).sum()), float(problem.tie_break * (w * dev**2).sum())
    violations = [
        float((e_ref - problem.e_max).max(initial=0.0)),
        float((problem.e_min - e_ref).max(initial=0.0)),
        float((np.abs(p_b) - problem.p_bn).max(initial=0.0)),
    ]
    if problem.role == "master":
        violations.append(float((np.abs(p_r) - problem.p_rn[:, None]).max(initial=0.0)))
        violations.append(float(np.abs(residual).max(initial=0.0)))
    max_violation = max(violations)
    feas_tol = 1e-6 * max(problem.p_bn, float(problem.p_rn.max()), problem.e_max)
    feasible = max_violation <= feas_tol
    if feasible:
        e_ref = e_ref.clip(problem.e_min, problem.e_max)
    message = solver_message
    if not feasible:
        message += f"; plan infeasible: worst violation {max_violation:.3g}"
    s = shift(e_ref, j, e_min=problem.e_min, e_max=problem.e_max, dt_h=problem.dt_h,
              eta_ch=problem.eta_ch, eta_dis=problem.eta_dis, tol_kwh=problem.bound_tol)  # fmt: skip
    p_ref = problem.p_ref
    base = np.where(p_ref != 0.0, np.abs(p_ref), np.asarray(problem.p_rn, dtype=float)[:, None])
    uc = np.asarray(((j / base) ** 2).sum(axis=1))
    arrays = {"p_r": p_r, "p_b": p_b, "e_ref": e_ref, "j": j, "uc": uc, "p_u": p_u}
    for a in (*arrays.values(), residual, s.me_ref):
        a.setflags(write=False)
    return MmpcResult(objective=obj, objective_tie_break=tie, t_a=s.t_a, t_b=s.t_b,
                      branch=s.branch, delta_e_res=s.delta_e_res, delta_e_sh=s.delta_e_sh,
                      me_ref=s.me_ref, balance_residual=residual, max_violation=max_violation,
                      success=bool(solver_ok and feasible), message=message, method=method,
                      solve_time_s=solve_time_s, n_evaluations=n_evaluations,
                      extras=dict(extras or {}), **arrays)  # fmt: skip


def _plans(problem: MmpcProblem, rng: np.random.Generator) -> list[tuple[Any, Any]]:
    """Plans to finish: the solver's, the nominal one, random ones (some past every bound),
    ones with -0.0 and exact zeros, and one that drains the buffer to a bound."""
    from ger_abm.control.mmpc import solve_mmpc

    ns, t = problem.p_ref.shape
    out = []
    res = solve_mmpc(problem, "exact")
    out.append((res.p_r, res.p_b))
    given = problem.p_ref if problem.p_r_given is None else problem.p_r_given
    out.append((np.clip(given, -problem.p_rn[:, None], problem.p_rn[:, None]),
                np.zeros(t)))  # fmt: skip
    for scale in (1.0, 30.0, 300.0):
        out.append((rng.normal(0, scale, (ns, t)), rng.normal(0, scale, t)))
    z = rng.normal(0, 10, (ns, t))
    z[rng.random((ns, t)) < 0.5] = -0.0
    out.append((z, np.where(rng.random(t) < 0.5, -0.0, 0.0)))
    span = problem.e_max - problem.e_min
    drain = (problem.e_init - problem.e_min + rng.uniform(-0.1, 0.1) * span) / (t * problem.dt_h)
    out.append((given, np.full(t, drain * problem.eta_dis)))
    return out


@pytest.mark.parametrize("seed", range(40))
def test_finish_plan_equals_the_full_computation(seed: int) -> None:
    """finish_plan with the problem's kept terms against the computation in full (the code
    it replaced), bit for bit, on random problems and plans, twice on one problem (the
    terms kept from the first), on a copy of the problem (its own terms) and on a pickled
    and unpickled one (terms not carried, made anew)."""
    import pickle

    from ger_abm.control.problem import finish_plan

    rng = np.random.default_rng(seed)
    problem = MmpcProblem(**_random_fields(seed))
    kw = dict(method="exact", solver_ok=bool(seed % 3), solver_message="m", solve_time_s=0.5,
              n_evaluations=3, extras={"route": "x"})  # fmt: skip
    for p_r, p_b in _plans(problem, rng):
        want = _finish_as_before(problem, p_r, p_b, **kw)
        for prob in (problem, problem, dataclasses.replace(problem),
                     pickle.loads(pickle.dumps(problem))):  # fmt: skip
            assert_same_result(finish_plan(prob, p_r, p_b, **kw), want)
    assert "_terms" in vars(problem) and "_terms" not in pickle.loads(pickle.dumps(problem)).__dict__


def test_finish_plan_equals_the_full_computation_on_a_run() -> None:
    """The same on every plan a 12-GER, 2 h run finishes (its solvers' and the engine's)."""
    from ger_abm.control import problem as prob_mod

    seen: list[tuple[Any, ...]] = []
    real = prob_mod.finish_plan

    def spy(problem: MmpcProblem, p_r: Any, p_b: Any, **kw: Any) -> Any:
        seen.append((problem, np.array(p_r), np.array(p_b), kw))
        return real(problem, p_r, p_b, **kw)

    sc = random_scenario(7, n=12, duration_ms=2 * 3_600_000)
    with pytest.MonkeyPatch.context() as mp:
        import ger_abm.control.mmpc as mmpc_mod

        mp.setattr(mmpc_mod, "finish_plan", spy)
        GridModel(sc, solve_workers=0).run()
    assert len(seen) >= 12 * 8
    hits = 0
    for problem, p_r, p_b, kw in seen:
        want = _finish_as_before(problem, p_r, p_b, **kw)
        assert_same_result(real(problem, p_r, p_b, **kw), want)
        hits += want.t_a is not None
    assert 0 < hits < len(seen)  # plans that reach a bound, and plans that do not


def test_buffer_shift_with_nan_and_empty() -> None:
    """The shift's no-bound test on its extremes passes over NaN as the comparisons did,
    and an empty reference reaches nothing."""
    from ger_abm.control import buffer_shift

    kw = dict(e_min=10.0, e_max=40.0, dt_h=0.25, eta_ch=0.9, eta_dis=0.9, tol_kwh=0.15)
    s = buffer_shift(np.array([np.nan, 10.05, 20.0]), np.ones((1, 3)), **kw)
    assert (s.t_a, s.branch) == (1, "min")
    s = buffer_shift(np.array([np.nan, 20.0]), np.ones((1, 2)), **kw)
    assert s.t_a is None and np.isnan(s.me_ref[0])
    assert buffer_shift(np.array([np.nan]), np.ones((1, 1)), **kw).t_a is None
    assert buffer_shift(np.zeros(0), np.ones((1, 0)), **kw).t_a is None


@pytest.mark.parametrize("seed", range(6))
def test_finish_plans_equals_finish_plan(seed: int) -> None:
    """finish_plans against finish_plan, bit for bit (but solve_time_s), on mixed batches:
    masters and slaves of 1 to 9 ports, arrays in C and in Fortran order (the engine's
    problems are Fortran), plans with J = 0 and with J != 0, feasible and not, reaching a
    bound and not; and a row's arrays read-only."""
    from ger_abm.control.problem import finish_plan, finish_plans

    rng = np.random.default_rng(seed)
    probs, plans = [], []
    for k in range(60):
        kw = _random_fields(1000 * seed + k)
        ns = int(rng.integers(1, 10))
        t = kw["p_ref"].shape[1] if seed % 2 else 24
        f = {**kw, "p_ref": rng.uniform(-100, 120, (ns, t)), "alpha": rng.uniform(1e-3, 0.5, ns),
             "p_rn": rng.uniform(50, 200, ns), "p_u_var": rng.normal(0, 40, t)}  # fmt: skip
        if kw["role"] == "slave":
            f["p_r_given"] = f["p_ref"] + rng.normal(0, 20, (ns, t)) * (rng.random() < 0.5)
        if rng.random() < 0.5:  # the engine's layout
            f = {k_: np.asfortranarray(v) if isinstance(v, np.ndarray) and v.ndim == 2 else v
                 for k_, v in f.items()}  # fmt: skip
        prob = MmpcProblem.prechecked(**f)
        probs.append(prob)
        given = prob.p_ref if prob.p_r_given is None else prob.p_r_given
        p_r = given if rng.random() < 0.7 else given + rng.normal(0, 5, given.shape)
        if rng.random() < 0.5:
            p_r = np.asfortranarray(p_r)
        p_b = rng.normal(0, float(rng.choice([1.0, 40.0, 400.0])), t)
        plans.append((p_r, p_b))
    msgs = [f"m{k}" for k in range(len(probs))]
    infos = [{"k": k} for k in range(len(probs))]
    got = finish_plans(probs, plans, method="exact", messages=msgs, infos=infos, solve_time_s=0.25)
    zero_j = 0
    for k, (prob, (p_r, p_b), res) in enumerate(zip(probs, plans, got, strict=True)):
        want = finish_plan(prob, p_r, p_b, method="exact", solver_ok=True, solver_message=msgs[k],
                           solve_time_s=0.25, n_evaluations=0, extras=infos[k])  # fmt: skip
        assert_same_result(res, want)
        assert res.p_r.flags.f_contiguous == want.p_r.flags.f_contiguous
        zero_j += not want.j.any()
    assert 0 < zero_j < len(probs)


def test_finish_plans_clips_a_zero_as_finish_plan_does() -> None:
    """A review's finding: NumPy's clip picks the sign of a zero against a zero bound of the
    other sign by its loop (bounds as arrays or as scalars, the batch's shape), so each row
    is clipped with its own scalar bounds, as finish_plan clips.  An energy that reaches
    0.0 exactly under a bound of -0.0, and an energy of -0.0 under a bound of 0.0, in batches
    of 1 to 16."""
    from ger_abm.control.mmpc import solve_closed_form, solve_closed_forms

    common = dict(p_ref=np.zeros((1, 3)), alpha=np.zeros(1), p_rn=np.ones(1) * 100, p_bn=50.0,
                  eta_ch=1.0, eta_dis=1.0, dt_h=0.25, role="slave", p_r_given=np.zeros((1, 3)))  # fmt: skip
    probs = [
        MmpcProblem(**common, p_u_var=np.array([-40.0, 0.0, 0.0]), e_init=10.0, e_min=-0.0,
                    e_max=20.0),
        MmpcProblem.prechecked(**{**common, "p_ref": np.zeros((1, 3)),
                                  "p_r_given": np.zeros((1, 3))},
                               p_u_var=np.zeros(3), e_init=-0.0, e_min=0.0, e_max=20.0),
    ]
    for p in probs:
        want = solve_closed_form(p)
        assert want is not None and want.extras["closed_form"] == "decoupled"
        for k in (1, 2, 3, 7, 16):
            for got in solve_closed_forms([p] * k):
                assert_same_result(got, want, skip=("solve_time_s",))


def test_terms_are_kept_only_for_read_only_arrays_and_p_u_stays_read_only() -> None:
    """A review's findings: a problem whose arrays are writable (a deep copy's) keeps no
    terms, so an in-place change is seen; a result's P_U cannot be made writable (a view of
    the problem's kept array), so it cannot change the problem's terms or another
    result's."""
    import copy

    from ger_abm.control.mmpc import solve_closed_form

    prob = MmpcProblem(**_random_fields(3))
    res = solve_closed_form(prob) or solve_mmpc_exact(prob)
    with pytest.raises(ValueError):
        res.p_u.setflags(write=True)
    assert "_terms" in vars(prob)
    twin = copy.deepcopy(prob)
    assert twin.p_ref.flags.writeable
    before = twin.terms().p_u.copy()
    twin.p_ref[0, 0] += 99.0
    assert "_terms" not in vars(twin)
    from ger_abm.control.problem import u_layer_power

    assert np.array_equal(twin.terms().p_u, u_layer_power(twin.p_u_var, twin.p_ref))
    assert twin.terms().p_u[0] != before[0]


def solve_mmpc_exact(prob: MmpcProblem) -> Any:
    from ger_abm.control.mmpc import solve_mmpc

    return solve_mmpc(prob, "exact")
