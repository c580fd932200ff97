"""One seed per run: the same seed gives the same arrays bit for bit; another does not."""

from __future__ import annotations

import numpy as np

from ger_abm.engine import simulate
from tests.engine_helpers import random_scenario


def test_same_seed_same_arrays_other_seed_different() -> None:
    sc = random_scenario(11, n=6, loss=0.1, duration_ms=1_800_000)
    a, b, c = simulate(sc, seed=5), simulate(sc, seed=5), simulate(sc, seed=6)
    for name, arr in a.arrays().items():
        np.testing.assert_array_equal(arr, b.arrays()[name], err_msg=name)
    assert a.messages == b.messages
    assert not np.array_equal(a.dp_kw, c.dp_kw)
    assert not np.array_equal(a.e_b_kwh, c.e_b_kwh)
