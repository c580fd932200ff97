"""The distributed FCS over messages against the centralised fast_compensation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.control import fast_compensation
from ger_abm.engine import GridModel
from tests.engine_helpers import FixedPc, random_scenario


def _one_period(seed: int, p_c: np.ndarray, loss: float = 0.0, n: int = 6) -> GridModel:
    sc = random_scenario(seed, n=n, loss=loss, tracking="fixed", duration_ms=180_000)
    model = GridModel(sc, tracking={"fixed": FixedPc(tuple(p_c))})
    model.run()
    return model


@given(st.integers(0, 10_000), st.integers(2, 9))
@settings(max_examples=25, deadline=None)
def test_distributed_equals_centralised_exactly(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    p_c = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-60, 60, n))
    model = _one_period(seed, p_c, n=n)
    ref = fast_compensation(model.adjacency, p_c)
    np.testing.assert_array_equal(model.transfers, ref.transfer)
    rec = model.records[-1]
    np.testing.assert_array_equal(rec["mp_c_kw"], ref.mp_c)


@pytest.mark.parametrize("seed", range(5))
def test_with_loss_ledger_closes_and_buffers_stay_in_bounds(seed: int) -> None:
    sc = random_scenario(seed, n=7, loss=0.3, duration_ms=3_600_000, sigma_kw=25.0)
    model = GridModel(sc)
    res = model.run()
    assert res.messages["lost"] > 0
    assert res.energy_residual_kwh < 1e-6
    e_min = np.array([g.e_min_kwh for g in sc.gers])
    e_max = np.array([g.e_max_kwh for g in sc.gers])
    assert np.all(res.e_b_kwh >= e_min - 1e-9) and np.all(res.e_b_kwh <= e_max + 1e-9)
    # Whatever the buffers could not take is counted, not lost.
    led = res.ledger
    np.testing.assert_allclose(
        led["u_in"] + led["port_in"] + led["ext_in"],
        led["stored"] + led["losses"] + led["curtailed"],
        atol=1e-6,
    )


def test_lost_acceptance_leaves_the_other_buffer_to_absorb() -> None:
    # With every message lost nothing is agreed: no compensation flows at all.
    p_c = np.array([50.0, -50.0, 30.0, -30.0, 0.0, 10.0])
    model = _one_period(3, p_c, loss=1.0)
    assert np.all(model.transfers == 0)
