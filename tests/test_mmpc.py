"""(2)-(10): J, UC, the energy recursion, the objective, validation of MmpcProblem."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.control import (
    MmpcProblem,
    band_violation,
    energy_trajectory,
    shifted_plan,
    solve_mmpc,
    u_layer_power,
    uncomfortable_index,
)
from ger_abm.control.mmpc import finish_plan, objective_terms
from ger_abm.errors import ConfigError, GerAbmError

P_REF = np.array([[100.0, -50.0, 0.0], [80.0, 40.0, -20.0]])
P_R = np.array([[130.0, -30.0, 10.0], [70.0, 40.0, -25.0]])


def test_j_by_hand() -> None:
    # Port 0 bands: [80,120], [-60,-40], [0,0]; port 1: [76,84], [38,42], [-21,-19].
    j = band_violation(P_R, P_REF, [0.2, 0.05])
    np.testing.assert_allclose(j, [[10.0, 10.0, 10.0], [-6.0, 0.0, -4.0]], atol=1e-12)


def test_uc_by_hand() -> None:
    j = band_violation(P_R, P_REF, [0.2, 0.05])
    uc = uncomfortable_index(j, P_REF, [160.0, 160.0])
    # (10/100)^2 + (10/50)^2 + (10/160)^2 (P_ref = 0 divides by P_RN), (6/80)^2 + (4/20)^2
    np.testing.assert_allclose(uc, [0.01 + 0.04 + 0.00390625, 0.005625 + 0.04], rtol=1e-12)


def test_objective_by_hand(table3: dict[str, object]) -> None:
    prob = MmpcProblem(p_ref=P_REF, p_u_var=np.zeros(3), e_init=20.0, tie_break=0.0, **table3)
    obj, tie = objective_terms(prob, P_R, np.zeros(3))
    assert obj == pytest.approx(5 * 300 + 20 * (36 + 16))  # omega = 1/alpha = 5, 20
    assert tie == 0.0


def test_energy_recursion_both_efficiencies() -> None:
    e = energy_trajectory([40.0, -20.0, 0.0, 10.0], 20.0, 0.25, eta_ch=0.9, eta_dis=0.8)
    # 20 - .25*40/.8 = 7.5; + .25*20*.9 = 12; 12; - .25*10/.8 = 8.875
    np.testing.assert_allclose(e, [7.5, 12.0, 12.0, 8.875], rtol=1e-12)


def test_energy_recursion_batches() -> None:
    p_b = np.array([[10.0, -10.0], [0.0, 20.0]])
    e = energy_trajectory(p_b, np.array([20.0, 30.0]), 0.5, 0.9, 0.9)
    np.testing.assert_allclose(e[1], [30.0, 30.0 - 0.5 * 20 / 0.9])


def test_perfect_forecast_gives_zero_buffer_power(table3: dict[str, object]) -> None:
    # SPEC-NOTES' corrected (5): with P_R = P_ref and no variation, P_B = 0.
    p_u = u_layer_power(np.zeros(3), P_REF)
    np.testing.assert_allclose(-(P_REF.sum(axis=0) + p_u), 0.0)
    prob = MmpcProblem(p_ref=P_REF, p_u_var=np.zeros(3), e_init=20.0, **table3)
    res = solve_mmpc(prob, "exact")
    assert res.success, res.message
    np.testing.assert_allclose(res.p_b, 0.0, atol=1e-3)  # kW: interior-point accuracy
    np.testing.assert_allclose(res.p_r, P_REF, atol=1e-3)
    assert res.objective == pytest.approx(0.0, abs=1e-6)


def test_finish_plan_flags_an_infeasible_plan(table3: dict[str, object]) -> None:
    prob = MmpcProblem(p_ref=P_REF, p_u_var=np.zeros(3), e_init=11.0, **table3)
    res = finish_plan(
        prob,
        P_REF - 30.0,
        np.full(3, 60.0),
        method="test",
        solver_ok=True,
        solver_message="given",
        solve_time_s=0.0,
        n_evaluations=0,
    )
    assert not res.success
    assert "infeasible" in res.message
    assert res.max_violation > 1.0


def test_result_arrays_are_read_only(table3: dict[str, object]) -> None:
    prob = MmpcProblem(p_ref=P_REF, p_u_var=np.zeros(3), e_init=20.0, **table3)
    res = solve_mmpc(prob, "exact")
    with pytest.raises(ValueError):
        res.p_b[0] = 1.0


def test_shifted_plan() -> None:
    np.testing.assert_array_equal(shifted_plan(np.array([1.0, 2.0, 3.0])), [2.0, 3.0, 3.0])


@given(
    st.lists(st.floats(-80, 80), min_size=1, max_size=30),
    st.floats(0.5, 1.0),
    st.floats(0.5, 1.0),
)
@settings(max_examples=60, deadline=None)
def test_energy_recursion_matches_a_plain_loop(
    p_b: list[float], eta_ch: float, eta_dis: float
) -> None:
    e = energy_trajectory(p_b, 25.0, 0.25, eta_ch, eta_dis)
    ref, x = [], 25.0
    for p in p_b:
        x = x - 0.25 * p / eta_dis if p > 0 else x - 0.25 * p * eta_ch
        ref.append(x)
    np.testing.assert_allclose(e, ref, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------- validation

GOOD = dict(
    p_ref=P_REF,
    alpha=[0.2, 0.05],
    p_rn=[160.0, 160.0],
    p_u_var=[0.0, 0.0, 0.0],
    e_init=20.0,
    e_min=10.0,
    e_max=40.0,
    p_bn=80.0,
)


@pytest.mark.parametrize(
    ("change", "field", "value"),
    [
        ({"alpha": [0.2, 0.0]}, "alpha[1]", "0.0"),
        ({"alpha": [-0.1, 0.05]}, "alpha[0]", "-0.1"),
        ({"e_min": 40.0, "e_max": 10.0}, "e_min", "40.0"),
        ({"e_init": 45.0}, "e_init", "45.0"),
        ({"e_init": 5.0}, "e_init", "5.0"),
        ({"eta_ch": 0.0}, "eta_ch", "0.0"),
        ({"eta_dis": 1.2}, "eta_dis", "1.2"),
        ({"p_u_var": [0.0, 0.0]}, "p_u_var.shape", "(2,)"),
        ({"alpha": [0.2]}, "alpha.shape", "(1,)"),
        ({"p_u_var": [0.0, np.nan, 0.0]}, "p_u_var[1]", "nan"),
        ({"p_ref": [[100.0, np.inf, 0.0], [1.0, 2.0, 3.0]]}, "p_ref[0,1]", "inf"),
        ({"e_init": float("nan")}, "e_init", "nan"),
        ({"p_bn": -5.0}, "p_bn", "-5.0"),
        ({"p_rn": [160.0, 0.0]}, "p_rn[1]", "0.0"),
        ({"role": "boss"}, "role", "'boss'"),
        ({"role": "slave"}, "p_r_given", "None"),
    ],
)
def test_bad_input_names_field_and_value(change: dict[str, object], field: str, value: str) -> None:
    with pytest.raises(ValueError, match="MmpcProblem") as info:
        MmpcProblem(**{**GOOD, **change})  # type: ignore[arg-type]
    assert isinstance(info.value, ConfigError) and isinstance(info.value, GerAbmError)
    assert f"{field} = {value}" in str(info.value)


def test_every_problem_is_reported_at_once() -> None:
    with pytest.raises(ConfigError) as info:
        MmpcProblem(**{**GOOD, "eta_ch": 2.0, "p_bn": 0.0, "alpha": [0.1, -1.0]})  # type: ignore[arg-type]
    assert len(info.value.problems) == 3


def test_slave_alpha_zero_allowed() -> None:
    prob = MmpcProblem(**{**GOOD, "alpha": [0.0, 0.1], "role": "slave", "p_r_given": P_REF})  # type: ignore[arg-type]
    assert prob.role == "slave"


def test_unknown_method() -> None:
    prob = MmpcProblem(**GOOD)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="method"):
        solve_mmpc(prob, "simplex")  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [3, 7, 11])
def test_solve_closed_forms_equals_one_by_one(seed: int) -> None:
    """The batched closed forms give each problem solve_closed_form's result, bit for bit
    (but solve_time_s), in chunks of every size a worker or the engine uses, on a run's
    problems (masters and slaves of several port counts, decoupled plans and taut strings
    and trees) and on problems changed to need the QPs or to fail the decoupled test."""
    import dataclasses

    from ger_abm.control.mmpc import solve_closed_form, solve_closed_forms
    from tests.engine_helpers import assert_same_result, captured_problems

    probs: list[MmpcProblem] = captured_problems(seed)  # type: ignore[assignment]
    rng = np.random.default_rng(seed)
    extra = []
    for p in probs[:: 7]:  # squeezed bounds (taut strings, trees, QPs) and no tie-break
        span = p.e_max - p.e_min
        e_min = p.e_min + float(rng.uniform(0.3, 0.48)) * span
        e_max = p.e_max - float(rng.uniform(0.3, 0.48)) * span
        e0 = float(np.clip(p.e_init, e_min, e_max))
        extra.append(dataclasses.replace(p, e_min=e_min, e_max=e_max, e_init=e0))
        if p.role == "master":
            extra.append(dataclasses.replace(p, tie_break=0.0))
    probs = probs + extra
    order = rng.permutation(len(probs))  # roles and shapes mixed in each chunk
    probs = [probs[i] for i in order]
    want = [solve_closed_form(p) for p in probs]
    routes = {None if w is None else w.extras["closed_form"] for w in want}
    assert {"decoupled", "taut string", None} <= routes
    assert len({p.p_ref.shape[0] for p in probs}) >= 3 and {p.role for p in probs} == {"master", "slave"}
    for k in (1, 3, 16, len(probs)):
        got = []
        for s in range(0, len(probs), k):
            got += solve_closed_forms(probs[s : s + k])
        for a, b in zip(got, want, strict=True):
            assert_same_result(a, b, skip=("solve_time_s",))
