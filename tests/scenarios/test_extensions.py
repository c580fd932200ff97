"""Extension points: a user's tracking policy and sharing protocol, without engine edits."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from ger_abm.control import fast_compensation
from ger_abm.engine import (
    EdgeSpec,
    FcsTimings,
    GerSpec,
    GridModel,
    LinkSpec,
    NetworkScenario,
    TrackingInputs,
)
from tests.engine_helpers import FixedPc, random_scenario

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scenarios"))

from iterative_fcs import IterativeFcs  # noqa: E402


def _star() -> NetworkScenario:
    # Givers 0 and 1; receivers 2 and 3; 0 is adjacent to 2 and 3, 1 only to 2.
    gers = tuple(GerSpec(name=f"G{i}", p_u_var_kw=np.zeros(96), sigma_kw=0.0, tracking="fixed")
                 for i in range(4))  # fmt: skip
    link = LinkSpec(latency_ms=10, jitter="none")
    edges = tuple(EdgeSpec(a=a, b=b, p_ref_kw=np.zeros(96), link=link)
                  for a, b in ((0, 2), (0, 3), (1, 2)))  # fmt: skip
    return NetworkScenario(name="star", gers=gers, edges=edges, duration_ms=180_000)


def test_iterative_fcs_matches_what_one_round_leaves() -> None:
    sc = _star()
    p_c = (40.0, 40.0, -40.0, -40.0)
    policy = {"fixed": FixedPc(p_c)}
    single = GridModel(sc, tracking=policy)
    single.run()
    np.testing.assert_array_equal(
        single.transfers, fast_compensation(single.adjacency, np.array(p_c)).transfer
    )
    multi = GridModel(sc, tracking=policy, protocol=lambda i: IterativeFcs(FcsTimings(), rounds=3))
    multi.run()
    assert multi.transfers.sum() > single.transfers.sum() + 1.0
    # The second exchange gives GER 3 what GER 0 had left: 40 - 20 - 40/3.
    assert multi.transfers[3, 0] > single.transfers[3, 0]
    mp = multi.transfers.sum(axis=0) - multi.transfers.sum(axis=1)
    p = np.array(p_c)
    assert abs(mp.sum()) < 1e-9
    assert np.all(mp[p > 0] <= p[p > 0] + 1e-9) and np.all(mp[p < 0] >= p[p < 0] - 1e-9)


@dataclasses.dataclass(frozen=True)
class Proportional:
    """A user's policy: P_c = -gain * dE_ref, clipped to the buffer rating."""

    gain_kw_per_kwh: float
    calls: list[np.ndarray]

    def __call__(self, inputs: TrackingInputs) -> tuple[np.ndarray, np.ndarray]:
        self.calls.append(inputs.index.copy())
        np_c = -self.gain_kw_per_kwh * inputs.delta_e_ref_kwh
        return np_c, np.clip(np_c, -inputs.p_bn_kw, inputs.p_bn_kw)


def test_a_users_tracking_policy_on_some_agents() -> None:
    sc = random_scenario(4, n=6, duration_ms=900_000)
    gers = tuple(
        dataclasses.replace(g, tracking="mine") if i < 3 else g for i, g in enumerate(sc.gers)
    )
    sc = dataclasses.replace(sc, gers=gers)
    pol = Proportional(5.0, [])
    res = GridModel(sc, tracking={"mine": pol}).run()
    assert len(pol.calls) == 5  # once per 3-min period, for its agents only
    assert all(list(c) == [0, 1, 2] for c in pol.calls)
    np.testing.assert_allclose(res.np_c_kw[:, :3], -5.0 * res.delta_e_ref_in_kwh[:, :3])
    assert res.energy_residual_kwh < 1e-6
