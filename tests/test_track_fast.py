"""The tracking's and the variation's fast paths against the routes they replaced.

:class:`ReferenceModel` keeps :meth:`GridModel.run_tracking` and
:meth:`GridModel._variation` as they were (one generator call per GER and block, the
policies grouped per agent in a dict, a compute time drawn per agent); the runs must agree
to the bit in every recorded field, the ledger and the message log.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import ger_abm.variation as variation
from ger_abm.control import FuzzyTracker, delta_e_ref
from ger_abm.engine import GridModel
from ger_abm.engine.fleet import ar1_filter
from ger_abm.engine.kernel import MMPC_PERIOD_MS, TRACKING_PERIOD_MS, Priority
from ger_abm.engine.protocol import FlcTracking, TrackingInputs
from ger_abm.io.network_toml import load_network
from tests.engine_helpers import assert_same_run

ROOT = Path(__file__).resolve().parents[1]
H = 3_600_000


class ReferenceModel(GridModel):
    """The model with its tracking and variation as they were before their fast paths."""

    def _variation(self) -> Generator[Any, Any, None]:
        sc = self.scenario
        n_s = TRACKING_PERIOD_MS // sc.sample_ms
        sig = np.array([g.sigma_kw for g in sc.gers])
        tau = np.array([g.tau_s for g in sc.gers]) * 1000.0
        a = np.where(tau > 0, np.exp(-sc.sample_ms / np.maximum(tau, 1e-300)), 0.0)
        gain = sig * np.sqrt(1.0 - a**2)
        first = True
        while True:
            t0 = time.perf_counter()
            now = self.kernel.now_ms
            self.advance_to_now()
            if not first:
                self._close_period()
            noise = np.empty((n_s, self.n_agents))
            for i, rng in enumerate(self.var_rngs):  # each agent's own stream, in its order
                noise[:, i] = rng.standard_normal(n_s)
                if first:  # start in the stationary distribution
                    self.var_state[i] = sig[i] * rng.standard_normal()
            block = ar1_filter(noise * gain, a, self.var_state)
            self.var_state = block[-1].copy()
            for i, g in enumerate(sc.gers):  # profiles from files (io.profiles): their dP
                if g.dp_source is not None:
                    seq: Any = self.var_rngs[i].bit_generator.seed_seq
                    block[:, i] += g.dp_source(seq, now // sc.sample_ms, n_s)
            first = False
            self.invariants.finite("dP (the real-time variation)", block, now)
            self.fleet.new_block(now, block)
            if now % MMPC_PERIOD_MS == 0:
                self.fleet.p_u_plan = self._u_layer_forecast(now)
            self.timings["variation"] += time.perf_counter() - t0
            yield self.kernel.timeout(TRACKING_PERIOD_MS, Priority.MEASURE)

    def run_tracking(self, agents: np.ndarray | None = None, ks: np.ndarray | None = None) -> None:
        now = self.kernel.now_ms
        if agents is None:
            agents = np.arange(self.n_agents)
        if ks is None:
            ks = np.full(agents.size, now // TRACKING_PERIOD_MS)
        self.advance_to_now()
        self._keep_compensation(agents, ks)
        self.ports.start_exchange_period(agents)
        me_ref = self.plans.points_now(now, rows=agents)
        e_read = self.faults.measured(self.fleet.e_b, rows=agents)
        if self.faults._measuring:
            self.faults.note_misread(agents, self.fleet.e_b[agents], e_read)
        de = delta_e_ref(me_ref, e_read)
        m_a = self.plans.m_a(now, rows=agents)
        np_c, p_c = np.empty(agents.size), np.empty(agents.size)
        groups: dict[int, list[int]] = {}
        for pos, i in enumerate(agents):
            groups.setdefault(id(self.ger_agents[i].tracking), []).append(pos)
        for members in groups.values():
            at = np.array(members)
            idx = agents[at]
            pol = self.ger_agents[int(idx[0])].tracking
            out_np, out_p = pol(TrackingInputs(idx, de[at], m_a[at], self.p_b_plan[idx],
                                               self.fleet.p_bn[idx]))  # fmt: skip
            np_c[at], p_c[at] = out_np, out_p
        self.invariants.finite("P_c (the FLC's output)", p_c, now, rows=agents)
        self.invariants.finite("NP_c (the FLC's output)", np_c, now, rows=agents)
        off = self.offline[agents]
        if off.any():
            np_c[off] = 0.0
            p_c[off] = 0.0
            for i in agents[off]:
                self.faults.count(int(i), "tracking_ticks_skipped")
        self._tracking_ticks.append((agents, ks, {"delta_e_ref": de, "m_a": m_a, "np_c": np_c,
                                                  "p_c": p_c, "me_ref": me_ref}))  # fmt: skip
        compute = self.scenario.timing.flc_compute
        for pos, (i, k) in enumerate(zip(agents, ks, strict=True)):
            if off[pos]:
                continue
            c = compute.draw(self.flc_compute_rngs[i])
            if c == 0:
                self._start_exchange(int(i), int(k), float(p_c[pos]))
            else:
                self.kernel.call_at(now + c, Priority.TRACKING, functools.partial(
                    self._start_exchange, int(i), int(k), float(p_c[pos])))  # fmt: skip


def _day(hours: float = 1.0) -> Any:
    return load_network(str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"))


def _dp_source(seq: np.random.SeedSequence, first: int, count: int) -> np.ndarray:
    rng = np.random.default_rng([int(seq.generate_state(1)[0]), first])
    return rng.standard_normal(count)


def _mixed() -> Any:
    """The ten-GER day with three tracking policies (two FLC parameter sets and none),
    an added variation from a source on two GERs and one GER without variation."""
    sc = _day()
    gers = list(sc.gers)
    gers[2] = dataclasses.replace(gers[2], tracking="none")
    gers[5] = dataclasses.replace(gers[5], e_bd_kwh=20.0, dp_source=_dp_source)
    gers[7] = dataclasses.replace(gers[7], sigma_kw=0.0)
    gers[8] = dataclasses.replace(gers[8], dp_source=_dp_source)
    return dataclasses.replace(sc, gers=tuple(gers))


@pytest.mark.parametrize("ahead", [None, 1, 180 * 10 * 3, 180 * 10 * 7])
def test_mixed_policies_and_sources_run_as_the_reference(ahead: int | None,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Groups of policies, a dP source, sigma 0; the draws one block at a time (``ahead``
    1) or several blocks a call (3 or 7 blocks ahead, the last call cut at the run's end)."""
    if ahead is not None:
        monkeypatch.setattr(variation, "DRAWS_AHEAD", ahead)
    sc = _mixed()
    assert_same_run(GridModel(sc).run(until_ms=H), ReferenceModel(sc).run(until_ms=H))


def test_clocks_apart_and_compute_times_run_as_the_reference() -> None:
    """feeder_lte: clock offsets and drift (agents tick apart, in several batches), compute
    times with jitter (drawn per agent; the exchanges start later)."""
    sc = load_network(str(ROOT / "ger_abm" / "scenarios" / "feeder_lte.toml"))
    assert sc.timing.flc_compute.jitter != "none"
    assert_same_run(GridModel(sc).run(until_ms=H), ReferenceModel(sc).run(until_ms=H))


def test_a_fixed_compute_time_runs_as_the_reference() -> None:
    """A compute time without jitter (the same for every agent, drawn once): the exchanges
    start after it, as when each agent drew it."""
    sc = _day()
    timing = dataclasses.replace(sc.timing, flc_compute=dataclasses.replace(
        sc.timing.flc_compute, ms=250.0, jitter="none"))  # fmt: skip
    sc = dataclasses.replace(sc, timing=timing)
    assert_same_run(GridModel(sc).run(until_ms=H), ReferenceModel(sc).run(until_ms=H))


def test_policy_groups_keep_the_order_of_first_agents() -> None:
    """The groups as the per-agent dict made them: by the policy's first agent."""
    model = GridModel(_mixed())
    agents = np.array([9, 2, 5, 0, 2, 7])
    ref: dict[int, list[int]] = {}
    for pos, i in enumerate(agents):
        ref.setdefault(id(model.ger_agents[i].tracking), []).append(pos)
    got = model._policy_groups(agents)
    assert [g.tolist() for g in got] == list(ref.values())
    assert all(g.dtype == np.array([0]).dtype for g in got)
    one = GridModel(_day())._policy_groups(np.array([3, 1, 4]))
    assert [g.tolist() for g in one] == [[0, 1, 2]]
    assert isinstance(one[0], np.ndarray)


@pytest.mark.spies
def test_the_flc_route_is_one_policy_call() -> None:
    """All GERs of the day share one FLC: one group, one call of its vectorised route."""
    model = GridModel(_day())
    calls = []
    pol = model.ger_agents[0].tracking
    assert isinstance(pol, FlcTracking) and isinstance(pol.flc, FuzzyTracker)
    orig = FlcTracking.__call__

    def spy(self: FlcTracking, inputs: TrackingInputs) -> Any:
        calls.append(inputs.index.copy())
        return orig(self, inputs)

    FlcTracking.__call__ = spy  # type: ignore[method-assign]
    try:
        model.run(until_ms=TRACKING_PERIOD_MS)
    finally:
        FlcTracking.__call__ = orig  # type: ignore[method-assign]
    assert len(calls) == 1 and calls[0].tolist() == list(range(model.n_agents))
