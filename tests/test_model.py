"""The model (engine/model.py): the plan carried out slot by slot, port ratings, failed solves,
stopping early."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ger_abm._gc as gc_mod
import ger_abm.engine.model as model_mod
from ger_abm.control import fast_compensation
from ger_abm.engine import GridModel, LinkSpec, NetworkScenario
from ger_abm.engine.kernel import MMPC_PERIOD_MS, TRACKING_PERIOD_MS
from ger_abm.engine.timing import Delay, TimingSpec
from tests.engine_helpers import FixedPc, random_scenario


def _calm(sc: NetworkScenario, period_min: int, horizon: int) -> NetworkScenario:
    """No real-time variation, no sharing, mild profiles: the plan alone moves the buffers."""
    gers = tuple(
        dataclasses.replace(g, sigma_kw=0.0, tracking="none", p_u_var_kw=0.3 * g.p_u_var_kw)
        for g in sc.gers
    )
    instant = LinkSpec(latency_ms=0, jitter="none")  # the plans reach the slaves at once
    edges = tuple(dataclasses.replace(e, p_ref_kw=0.3 * e.p_ref_kw, link=instant)
                  for e in sc.edges)  # fmt: skip
    return dataclasses.replace(
        sc, gers=gers, edges=edges, horizon=horizon, mmpc_period_ms=period_min * 60_000
    )


class _PlanLog(GridModel):
    """Keeps every plan put in force: (agent, start of its slots, E_ref)."""

    def __init__(self, *a: Any, **k: Any) -> None:
        super().__init__(*a, **k)
        self.plan_log: list[tuple[int, int, np.ndarray]] = []

    def _put_in_force(self, agent: Any, res: Any, t0: int, e_init: float, k: Any = None) -> None:
        super()._put_in_force(agent, res, t0, e_init, k)
        self.plan_log.append((agent.index, t0, np.array(res.e_ref)))


@pytest.mark.parametrize(("period_min", "horizon"), [(15, 8), (30, 8), (300, 20)])
def test_every_slot_of_the_plan_is_carried_out(period_min: int, horizon: int) -> None:
    """Without variation and sharing, E_B follows the plan's E_ref at every 15-min boundary."""
    sc = _calm(random_scenario(4, n=5, duration_ms=300 * 60_000), period_min, horizon)
    model = _PlanLog(sc)
    res = model.run()
    assert res.success, res.message
    checked = 0
    for r, t_end in enumerate(res.t_ms + TRACKING_PERIOD_MS):
        if t_end % MMPC_PERIOD_MS:
            continue
        for i in range(5):
            t0, e_ref = max(((t, e) for j, t, e in model.plan_log if j == i and t < t_end),
                            key=lambda p: p[0])  # fmt: skip
            k = (t_end - t0) // MMPC_PERIOD_MS - 1
            # 1e-6 kWh, and 1e-7 relative for the solver's own tolerance over hours
            np.testing.assert_allclose(res.e_b_kwh[r, i], e_ref[k], rtol=1e-7, atol=1e-6,
                                       err_msg=f"t = {t_end} ms, GER {i}")  # fmt: skip
            checked += 1
    assert checked == 20 * 5


def _port_powers_in_force(model: GridModel) -> list[np.ndarray]:
    """Wraps the fleet's integrator: the edge powers in force over every span it integrates."""
    seen: list[np.ndarray] = []
    advance = model.fleet.advance

    def spy(t_ms: int) -> None:
        if t_ms > model.fleet.t_last:
            seen.append(model.fleet.port_sched + model.fleet.port_comp)
        advance(t_ms)

    model.fleet.advance = spy  # type: ignore[method-assign]
    return seen


@pytest.mark.spies
@given(st.integers(0, 10_000), st.integers(3, 8), st.floats(5.0, 40.0))
@settings(max_examples=15, deadline=None)
def test_port_ratings_bound_compensation(seed: int, n: int, p_rn: float) -> None:
    """|scheduled + compensation| <= P_RN on every edge at every instant."""
    sc = random_scenario(seed, n=n, duration_ms=1_800_000, tracking="fixed")
    edges = tuple(
        dataclasses.replace(e, p_rn_kw=p_rn, p_ref_kw=np.clip(e.p_ref_kw, -p_rn, p_rn))
        for e in sc.edges
    )
    sc = dataclasses.replace(sc, edges=edges)
    p_c = np.random.default_rng(seed).uniform(-80.0, 80.0, n)
    model = GridModel(sc, tracking={"fixed": FixedPc(tuple(p_c))})
    seen = _port_powers_in_force(model)
    model.run()
    assert seen
    worst = max(float(np.max(np.abs(s))) for s in seen)
    assert worst <= p_rn + 1e-9


def test_rated_ports_distributed_equals_centralised() -> None:
    """With ratings binding, the distributed FCS still equals the centralised one."""
    rng = np.random.default_rng(3)
    bound = 0
    for seed in range(6):
        n = 6
        sc = random_scenario(seed, n=n, tracking="fixed", duration_ms=180_000)
        sc = dataclasses.replace(
            sc, edges=tuple(dataclasses.replace(e, p_rn_kw=25.0) for e in sc.edges)
        )
        p_c = rng.uniform(-80, 80, n)
        model = GridModel(sc, tracking={"fixed": FixedPc(tuple(p_c))})
        model.run()
        head = model.headroom_matrix(np.zeros(len(model.edge_list)))
        ref = fast_compensation(model.adjacency, p_c, headroom=head)
        np.testing.assert_array_equal(model.transfers, ref.transfer)
        bound += int(np.sum((ref.transfer > 0) & (ref.transfer == head)))
    assert bound > 0  # ratings did bind


def test_failed_solve_keeps_the_previous_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    """A failed MMPC solve is not applied: the last feasible plan, shifted to now, stays;
    the failure is logged with the agent and the time, and the run is not a success."""
    sc = _calm(random_scenario(4, n=4, duration_ms=3_600_000), 15, 8)
    real = model_mod.solve_mmpc
    calls = {"n": 0}

    def flaky(problem: Any, *a: Any, **k: Any) -> Any:
        calls["n"] += 1
        res = real(problem, *a, **k)
        if calls["n"] == 5:  # the master's (GER 0) second solve, at 15 min
            return dataclasses.replace(res, success=False, message="injected failure",
                                       p_r=res.p_r * 0 + 1e6)  # fmt: skip
        return res

    monkeypatch.setattr(model_mod, "solve_mmpc", flaky)
    model = _PlanLog(sc)
    first: dict[str, Any] = {}
    orig = model.run_mmpc

    def spy(agents: Any = None, ks: Any = None) -> None:
        orig(agents, ks)
        if model.kernel.now_ms == 0:
            first["p_r"] = model.ger_agents[0].plan.p_r.copy()  # type: ignore[union-attr]

    def spy_slots() -> None:
        orig_slots()
        if model.kernel.now_ms == MMPC_PERIOD_MS:
            first["sched"] = model.fleet.ext.copy()

    orig_slots = model.apply_slots
    model.run_mmpc = spy  # type: ignore[method-assign]
    model.apply_slots = spy_slots  # type: ignore[method-assign]
    res = model.run()
    assert not res.success
    assert res.mmpc_failures == (
        {"ger": "G0", "t_ms": MMPC_PERIOD_MS, "message": "injected failure",
         "kept": "the plan of t = 0 ms, shifted by 1 slot"},
    )  # fmt: skip
    grid_row = len(model.ports_of(0)) - 1
    assert first["sched"][0] == first["p_r"][grid_row, 1]  # slot 1 of the previous plan
    assert "1 not successful" in res.message


def test_should_stop_ends_at_a_tracking_boundary_with_partial_results() -> None:
    sc = random_scenario(2, n=4, duration_ms=3_600_000)
    calls = {"n": 0}

    def stop() -> bool:
        calls["n"] += 1
        return calls["n"] >= 4

    res = GridModel(sc).run(should_stop=stop)
    assert res.partial and not res.success
    assert res.sim_ms == 4 * TRACKING_PERIOD_MS and res.t_ms.size == 4
    full = GridModel(sc).run()
    assert not full.partial and full.success and full.t_ms.size == 20
    np.testing.assert_array_equal(res.e_b_kwh, full.e_b_kwh[:4])
    assert res.energy_residual_kwh < 1e-9


def test_events_are_counted_by_the_kernel() -> None:
    """The kernel counts its own events (no SimPy internals): a process start, its
    timeouts and the callbacks."""
    from ger_abm.engine.kernel import Kernel, Priority

    k = Kernel()

    def proc() -> Any:
        yield k.timeout(5, Priority.MMPC)
        yield k.timeout(5, Priority.MMPC)

    k.process(proc())
    k.call_at(3, Priority.MESSAGE, lambda: None)
    k.run(100)
    k.run(200)
    assert k.events_scheduled() == 4
    model = GridModel(random_scenario(1, n=3, duration_ms=900_000))
    res = model.run()
    assert res.events == model.kernel.events_scheduled() > 0


def test_a_stale_exchange_is_recognised_by_its_id_not_its_send_time() -> None:
    """Two exchanges of one period started at the same millisecond: a message of the first
    arriving after the second began is stale, though it was sent at the second's start."""
    from ger_abm.engine.network import Message

    model = GridModel(random_scenario(1, n=3, duration_ms=180_000))
    proto = model.ger_agents[0].protocol
    j = model.neighbours[0][0]
    proto.start(0, -10.0, exchange=0)
    proto.start(0, -10.0, exchange=1)
    proto.on_message(Message("pc", j, 0, 0, 0, 25.0, exchange=0))
    assert proto.state is not None and proto.state.pc_of == {}
    proto.on_message(Message("pc", j, 0, 0, 0, 25.0, exchange=1))
    assert proto.state.pc_of == {j: 25.0}


@pytest.mark.spies
def test_clock_offsets_spread_the_tracking_and_the_fcs_still_matches_exchanges() -> None:
    """Agents tick at their own offsets; early messages wait for their exchange, so
    without loss the outcome equals the centralised FCS."""
    n = 6
    offsets = [0, 450, 120, 300, 75, 499]
    for seed in range(4):
        sc = random_scenario(seed, n=n, tracking="fixed", duration_ms=2 * TRACKING_PERIOD_MS)
        gers = tuple(dataclasses.replace(g, clock_offset_ms=o)
                     for g, o in zip(sc.gers, offsets, strict=True))  # fmt: skip
        sc = dataclasses.replace(sc, gers=gers)
        p_c = np.random.default_rng(seed).uniform(-60, 60, n)
        model = GridModel(sc, tracking={"fixed": FixedPc(tuple(p_c))})
        starts: list[tuple[int, int, int]] = []
        for a in model.ger_agents:
            real = a.protocol.start

            def spy(period: int, p: float, exchange: int = 0, a: Any = a, real: Any = real,
                    log: Any = starts, k: Any = model.kernel) -> None:  # fmt: skip
                log.append((a.index, period, k.now_ms))
                real(period, p, exchange)

            a.protocol.start = spy  # type: ignore[method-assign]
        model.run()
        expected = {(i, k, o + k * TRACKING_PERIOD_MS) for i, o in enumerate(offsets)
                    for k in range(2)}  # fmt: skip
        assert set(starts) == expected
        ref = fast_compensation(model.adjacency, p_c,
                                headroom=model.headroom_matrix(np.zeros(len(model.edge_list))))  # fmt: skip
        np.testing.assert_allclose(model.transfers, ref.transfer, atol=1e-12)
        assert model.net.totals()["lost"] == 0


def _master_slave_link(sc: NetworkScenario) -> int:
    return next(k for k, e in enumerate(sc.edges) if 0 in (e.a, e.b))


def test_a_slave_that_loses_its_masters_plan_uses_the_previous_one_shifted() -> None:
    """The link from the master to one slave is down at the second dispatch: that slave
    solves at its deadline with the plan of 15 min before, shifted by one slot, and says so."""
    sc = random_scenario(5, n=4, duration_ms=1_800_000)
    k = _master_slave_link(sc)
    e = sc.edges[k]
    slave = e.b if e.a == 0 else e.a
    down = LinkSpec(latency_ms=20, jitter="none", down=((899_000, 901_000),))
    edges = tuple(dataclasses.replace(x, link=down) if j == k else x
                  for j, x in enumerate(sc.edges))  # fmt: skip
    sc = dataclasses.replace(sc, edges=edges, timing=TimingSpec(plan_deadline_ms=5_000))
    model = GridModel(sc)
    seen: dict[int, tuple[int, dict[int, np.ndarray]]] = {}
    real = model.ger_agents[slave].mmpc_problem

    def spy(slots: Any, e_now: float, from_masters: Any) -> Any:
        seen[model.kernel.now_ms] = (int(slots[0]), dict(from_masters))
        return real(slots, e_now, from_masters)

    model.ger_agents[slave].mmpc_problem = spy  # type: ignore[method-assign]
    first: dict[str, np.ndarray] = {}
    orig = model._send_plans

    def keep(master: Any, period: int) -> None:
        if model.kernel.now_ms == 0:
            row = next(r for r, p in enumerate(master.ports) if p[1] == k)
            first["into_slave"] = -master.plan.p_r[row]
        orig(master, period)

    model._send_plans = keep  # type: ignore[method-assign]
    res = model.run()
    assert res.plans is not None
    assert res.plans["missing_used_previous"] == 1 and res.plans["missing_used_own_ref"] == 0
    assert res.plans["not_this_period"] == [
        {"ger": sc.gers[slave].name, "master": sc.gers[0].name, "t_ms": 905_000,
         "used": "previous, shifted"}
    ]  # fmt: skip
    assert sorted(seen) == [20, 905_000]  # at the plan's arrival, then at the deadline
    t = first["into_slave"]
    np.testing.assert_array_equal(seen[905_000][1][k], np.concatenate([t[1:], t[-1:]]))
    assert res.messages["dropped_down"] >= 1


def test_a_plan_after_the_deadline_is_counted_late() -> None:
    sc = random_scenario(6, n=4, duration_ms=900_000)
    slow = LinkSpec(latency_ms=400, jitter="none")
    sc = dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, link=slow) for e in sc.edges),
                             timing=TimingSpec(plan_deadline_ms=100))  # fmt: skip
    res = GridModel(sc).run()
    assert res.plans is not None
    n_slaves_next_to_master = res.plans["sent"]
    assert res.plans["late"] == n_slaves_next_to_master > 0
    assert res.plans["missing_used_own_ref"] == n_slaves_next_to_master  # no plan before
    assert res.plans["on_time"] == 0


@pytest.mark.spies
def test_compute_time_delays_the_plan_and_the_exchange() -> None:
    """A 2 s MMPC compute time: the new plan is in force 2 s after its instant; a 300 ms
    FLC compute time: the FCS exchange starts 300 ms after the tracking instant."""
    sc = random_scenario(2, n=4, duration_ms=1_800_000)
    sc = dataclasses.replace(sc, timing=TimingSpec(mmpc_compute=Delay(2_000.0),
                                                   flc_compute=Delay(300.0)))  # fmt: skip
    model = GridModel(sc)
    adopted: list[tuple[int, int, int]] = []
    real = model._put_in_force

    def spy(agent: Any, res: Any, t0: int, e_init: float, k: Any = None) -> None:
        adopted.append((agent.index, t0, model.kernel.now_ms))
        real(agent, res, t0, e_init, k)

    model._put_in_force = spy  # type: ignore[method-assign]
    starts: list[int] = []
    proto = model.ger_agents[0].protocol
    start = proto.start
    proto.start = lambda *a, **k: (starts.append(model.kernel.now_ms), start(*a, **k))[1]  # type: ignore[method-assign]
    model.run()
    master = [(t0, now) for i, t0, now in adopted if i == 0]
    assert master == [(0, 2_000), (900_000, 902_000)]
    assert all(now - t0 >= 2_000 for _, t0, now in adopted)  # slaves: 2 s after their plans
    assert starts[:2] == [300, 180_300]


def test_network_report_sees_loss_and_incomplete_exchanges() -> None:
    clean = GridModel(random_scenario(8, n=6, duration_ms=1_800_000)).run()
    lossy = GridModel(random_scenario(8, n=6, duration_ms=1_800_000, loss=0.3)).run()
    assert clean.network is not None and lossy.network is not None
    assert clean.network["fcs_exchanges"]["share_complete"] == 1.0
    assert lossy.network["fcs_exchanges"]["share_complete"] < 1.0
    pk = lossy.network["per_kind"]
    assert sum(v["lost"] for v in pk.values()) == lossy.messages["lost"] > 0
    assert sum(v["sent"] for v in pk.values()) == lossy.messages["sent"]
    c = clean.network["compensation_kwh"]
    assert 0 < c["agreed"] <= min(c["asked_to_receive"], c["offered"]) + 1e-9


@pytest.mark.spies
def test_before_the_first_plan_ports_carry_their_reference_and_the_u_layer_its_forecast() -> None:
    """The U-layer's forecast power (5) is the environment: it does not wait for a plan;
    ports carry their references until the GER controlling them has a plan in force."""
    from ger_abm.control import u_layer_power

    sc = random_scenario(3, n=4, duration_ms=180_000)
    sc = dataclasses.replace(sc, timing=TimingSpec(mmpc_compute=Delay(5_000.0)))
    model = GridModel(sc)
    seen: dict[str, np.ndarray] = {}
    real = model.fleet.advance

    def spy(t_ms: int) -> None:
        if t_ms == 4_000 or (t_ms > 4_000 and "sched" not in seen):
            seen["sched"], seen["p_u"] = model.fleet.port_sched.copy(), model.fleet.p_u_plan.copy()
        real(t_ms)

    model.fleet.advance = spy  # type: ignore[method-assign]
    model.run()
    slot0 = np.array([0])
    for a in model.ger_agents:
        p_ref = a.port_data(slot0)[0]
        assert seen["p_u"][a.index] == u_layer_power(a.spec.p_u_var_kw[:1], p_ref)[0]
        for row, (kind, k, sign) in enumerate(a.ports):
            if kind == "edge" and model.ports.controller[k] == a.index:
                assert seen["sched"][k] == np.clip(sign * p_ref[row, 0], -160.0, 160.0)


# ---------------------------------------------------------------- from a review of the timing model


def _two_ger(compute_ms: int) -> NetworkScenario:
    from ger_abm.engine import EdgeSpec, GerSpec, GridPortSpec

    link = LinkSpec(latency_ms=20, jitter="none")
    gers = (GerSpec("M", role="master", e_init_kwh=11.0, p_u_var_kw=np.full(96, -25.0),
                    sigma_kw=0.0, tracking="fixed",
                    grid=GridPortSpec(p_ref_kw=np.zeros(96), alpha=0.001)),
            GerSpec("S", role="slave", e_init_kwh=35.0, sigma_kw=0.0, tracking="fixed"))  # fmt: skip
    edges = (EdgeSpec(0, 1, p_ref_kw=np.full(96, 20.0), p_rn_kw=30.0, alpha_a=0.5, alpha_b=0.5,
                      link=link),)  # fmt: skip
    return NetworkScenario("r", gers, edges, duration_ms=1_800_000, horizon=8,
                           timing=TimingSpec(mmpc_compute=Delay(float(compute_ms))))  # fmt: skip


@pytest.mark.spies
@pytest.mark.parametrize("compute_ms", [0, 120_000])
def test_a_plan_taking_effect_mid_exchange_keeps_the_rating(compute_ms: int) -> None:
    """A plan in force 2 min into an exchange period raises the schedule under compensation
    already agreed: the compensation is trimmed (it carried 40 kW on a 30 kW port)."""
    model = GridModel(_two_ger(compute_ms), tracking={"fixed": FixedPc((-40.0, 40.0))})
    seen = _port_powers_in_force(model)
    res = model.run()
    assert max(float(np.max(np.abs(s))) for s in seen) <= 30.0 + 1e-9
    assert res.energy_residual_kwh < 1e-9


def test_a_solve_overtaken_by_a_later_one_is_not_put_in_force() -> None:
    sc = random_scenario(4, n=3, duration_ms=8 * 3_600_000)
    sc = dataclasses.replace(sc, horizon=8, timing=TimingSpec(
        mmpc_compute=Delay(0.0, "exponential", 900_000.0)))  # fmt: skip
    model = GridModel(sc)
    older: list[tuple[int, int]] = []
    real = model._put_in_force

    def spy(agent: Any, res: Any, t0: int, e_init: float, k: Any = None) -> None:
        if t0 < int(model.plans.t0_ms[agent.index]):
            older.append((agent.index, t0))
        real(agent, res, t0, e_init, k)

    model._put_in_force = spy  # type: ignore[method-assign]
    res = model.run()
    assert older == []
    assert res.network is not None and res.network["mmpc_solves_superseded"] > 0


@pytest.mark.parametrize(("compute_ms", "slot_after"), [(899_999, 0), (900_000, 0),
                                                        (1_000_000, 1), (1_800_000, 1)])  # fmt: skip
def test_a_late_plan_starts_in_the_slot_its_ticks_reached(compute_ms: int, slot_after: int) -> None:
    """Counted in the agent's own 15-min ticks: a compute time ending on a tick adopts the
    slot before it (the tick then moves it on), not one slot too far."""
    sc = random_scenario(1, n=3, duration_ms=3_600_000)
    sc = dataclasses.replace(sc, horizon=8, timing=TimingSpec(mmpc_compute=Delay(float(compute_ms))))
    model = GridModel(sc)
    adopted: list[int] = []
    real = model._put_in_force

    def spy(agent: Any, res: Any, t0: int, e_init: float, k: Any = None) -> None:
        real(agent, res, t0, e_init, k)
        if agent.index == 0 and t0 == 0:
            adopted.append(int(model.plans.slot[0]))

    model._put_in_force = spy  # type: ignore[method-assign]
    model.run()
    assert adopted == [slot_after]


@pytest.mark.spies
def test_an_exchange_overtaken_by_a_later_one_does_not_start() -> None:
    sc = random_scenario(7, n=5, duration_ms=3 * 3_600_000)
    sc = dataclasses.replace(sc, timing=TimingSpec(flc_compute=Delay(0.0, "exponential", 120_000.0)))
    model = GridModel(sc)
    started: dict[int, list[int]] = {}
    for a in model.ger_agents:
        real = a.protocol.start

        def spy(period: int, p: float, exchange: int = 0, i: int = a.index, real: Any = real,
                log: Any = started) -> None:  # fmt: skip
            log.setdefault(i, []).append(period)
            real(period, p, exchange)

        a.protocol.start = spy  # type: ignore[method-assign]
    res = model.run()
    assert all(ks == sorted(ks) and len(set(ks)) == len(ks) for ks in started.values())
    assert res.network is not None and res.network["fcs_exchanges"]["starts_overtaken"] > 0
    assert res.energy_residual_kwh < 1e-9


def test_a_receiver_without_neighbours_completes_its_exchange() -> None:
    sc = random_scenario(2, n=1, duration_ms=3_600_000)
    sc = dataclasses.replace(sc, gers=(dataclasses.replace(sc.gers[0], tracking="fixed"),))
    res = GridModel(sc, tracking={"fixed": FixedPc((-30.0,))}).run()
    assert res.network is not None
    ex = res.network["fcs_exchanges"]
    assert ex["taking_part"] == ex["complete"] == 20


@pytest.mark.parametrize(
    ("p_c", "offset_ms", "late", "complete", "shares"),
    [
        # G0 gives, G1 (5 s behind) receives: G1's P_c reaches G0 after G0's offers went out
        # at its 2-s deadline (none to G1); G1 waits for that offer until its own deadline.
        ((10.0, -10.0), 5_000, {"pc": 3}, 0, False),
        # G0 receives, G1 (3 s behind) gives: G1 has G0's P_c when it begins, offers at once,
        # and the offer reaches G0 before its 4-s accept deadline: the centralised outcome.
        ((-10.0, 10.0), 3_000, {}, 6, True),
        # The same 5 s behind: G0 accepted nothing at its deadline; G1's P_c and offer are late.
        ((-10.0, 10.0), 5_000, {"pc": 3, "offer": 3}, 3, False),
        # Almost a whole period behind: still matched by exchange, never to G0's next one.
        ((-10.0, 10.0), 170_000, {"pc": 3, "offer": 3}, 3, False),
    ],
)
def test_clock_offsets_beyond_the_offer_deadline_make_messages_late_never_mismatched(
    p_c: tuple[float, float], offset_ms: int, late: dict[str, int], complete: int, shares: bool
) -> None:
    """A neighbour's P_c that arrives after a GER's offers went out (its clock runs behind
    by more than the offer deadline) counts as late and the exchange as incomplete; what
    still arrives in time is used; nothing is matched to another exchange."""
    sc = random_scenario(3, n=2, tracking="fixed", duration_ms=3 * TRACKING_PERIOD_MS,
                         sigma_kw=0.0)  # fmt: skip
    link = LinkSpec(latency_ms=20, jitter="none")
    sc = dataclasses.replace(
        sc,
        gers=(sc.gers[0], dataclasses.replace(sc.gers[1], clock_offset_ms=offset_ms)),
        edges=tuple(dataclasses.replace(e, link=link) for e in sc.edges),
    )
    model = GridModel(sc, tracking={"fixed": FixedPc(p_c)})
    res = model.run()
    assert res.network is not None
    got_late = {k: v["late"] for k, v in res.network["per_kind"].items() if v["late"]}
    assert got_late == late
    assert res.network["fcs_exchanges"]["taking_part"] == 6
    assert res.network["fcs_exchanges"]["complete"] == complete
    ref = fast_compensation(model.adjacency, np.array(p_c),
                            headroom=model.headroom_matrix(np.zeros(len(model.edge_list))))  # fmt: skip
    expected = ref.transfer if shares else np.zeros((2, 2))
    assert not shares or ref.transfer.max() > 0
    np.testing.assert_allclose(model.transfers, expected, atol=1e-12)
    assert res.energy_residual_kwh < 1e-9


class _Alternating:
    """P_c of agent i at its k-th tracking: ``base[i] * (-1) ** k`` (so a message used in
    the wrong exchange would carry the wrong sign); logs every value by (agent, k)."""

    def __init__(self, base: np.ndarray) -> None:
        self.base = base
        self.calls = np.zeros(base.size, dtype=int)
        self.log: dict[tuple[int, int], float] = {}

    def __call__(self, inputs: Any) -> tuple[np.ndarray, np.ndarray]:
        k = self.calls[inputs.index]
        v = self.base[inputs.index] * np.where(k % 2 == 0, 1.0, -1.0)
        self.log.update({(int(i), int(kk)): float(x) for i, kk, x in zip(inputs.index, k, v,
                                                                          strict=True)})  # fmt: skip
        self.calls[inputs.index] += 1
        return v, v.copy()


@pytest.mark.parametrize("seed", range(5))
def test_clock_offsets_up_to_ten_seconds_every_value_used_is_of_its_own_exchange(seed: int) -> None:
    """Seven GERs with clocks up to 10 s apart (five times the offer deadline) and P_c
    changing sign every period: every P_c and offer a GER acts on is the one its neighbour
    sent for that same exchange, and the ledger closes."""
    from ger_abm.engine.protocol import SharingProtocol

    rng = np.random.default_rng(100 + seed)
    sc = random_scenario(seed, n=7, tracking="fixed", duration_ms=8 * TRACKING_PERIOD_MS,
                         sigma_kw=0.0)  # fmt: skip
    offsets = rng.integers(0, 10_000, 7)
    sc = dataclasses.replace(sc, gers=tuple(
        dataclasses.replace(g, clock_offset_ms=int(o)) for g, o in zip(sc.gers, offsets,
                                                                      strict=True)))  # fmt: skip
    policy = _Alternating(rng.uniform(-60, 60, 7))
    sent: dict[tuple[str, int, int, int], float] = {}
    used: list[tuple[str, int, int, int, float]] = []

    class Spy(SharingProtocol):
        def send(self, kind: str, dst: int, value: float) -> None:
            assert self.state is not None
            sent[(kind, self.index, dst, self.state.period)] = float(value)
            super().send(kind, dst, value)

        def _record(self) -> None:
            st = self.state
            assert st is not None
            used.extend(("pc", j, self.index, st.period, v) for j, v in st.pc_of.items())
            used.extend(("offer", j, self.index, st.period, v) for j, v in st.offers_in.items())

        def _send_offers(self) -> None:
            self._record()
            super()._send_offers()

        def _accept(self) -> None:
            self._record()
            super()._accept()

    timings = sc.timings
    model = GridModel(sc, tracking={"fixed": policy}, protocol=lambda i: Spy(timings))
    res = model.run()
    assert res.network is not None
    assert res.network["per_kind"]["pc"]["late"] > 0  # the offsets do bite
    assert used
    for kind, src, dst, period, value in used:
        assert sent[(kind, src, dst, period)] == value, (kind, src, dst, period)
        if kind == "pc":
            assert policy.log[(src, period)] == value
    assert res.energy_residual_kwh < 1e-9


def test_with_the_timing_model_off_a_run_equals_the_engine_before_it() -> None:
    """Zero latency, jitter, loss, compute time and offsets: the same run as the engine
    before the timing model (commit cb26012).  The figures were printed by that commit's
    code for this scenario (sums of |array|; the arrays matched bit for bit there and up to
    the per-edge port sums, and so did the ten-GER day's).  Since the fleet sums each GER's
    port powers per edge (a bincount in edge order) rather than by a dense BLAS product, the
    same terms add in another order: the last bits move and the MMPC's solves carry that on
    (mp_c_kw's sum by 2.0e-13 relative, the others <= 5e-14); rtol 1e-12 covers it.  That
    engine built every MMPC solver afresh and solved every problem by the QPs: so does this
    run (``reuse_solvers = false``, ``closed_form = false``; their own effects are bounded by
    ``test_reusing_solvers_moves_a_run_within_the_solver_s_accuracy`` and
    ``tests/scenarios/test_closed_form.py::test_the_ten_ger_day_with_and_without_the_closed_forms``)."""
    sc = random_scenario(21, n=6, duration_ms=2 * 3_600_000, sigma_kw=40.0)
    instant = LinkSpec(latency_ms=0, jitter="none")
    sc = dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, link=instant) for e in sc.edges),
                             mmpc_options={**sc.mmpc_options, "reuse_solvers": False,
                                           "closed_form": False})  # fmt: skip
    res = GridModel(sc).run()
    before = {"e_b_kwh": 7716.738404861655, "p_b_kw": 4300.775994473046,
              "mp_c_kw": 38.226559298075166, "edge_kw": 4454.010133385713,
              "p_c_kw": 426.481266435712, "delta_e_ref_kwh": 553.6648835587292}  # fmt: skip
    for name, total in before.items():
        np.testing.assert_allclose(np.abs(getattr(res, name)).sum(), total, rtol=1e-12, err_msg=name)


def test_reusing_solvers_moves_a_run_within_the_solver_s_accuracy() -> None:
    """Each GER re-solves its own MMPC solvers with new data (the default) or builds them
    afresh (``reuse_solvers = false``): the same events, messages and plans' proofs; the
    powers and energies equal to Clarabel's accuracy in the plans (its 1e-10 gap leaves
    a plan's flat directions to ~1e-5 per unit: the ten-GER day moves by <= 8.7e-5 kW)."""
    sc = random_scenario(21, n=6, duration_ms=2 * 3_600_000, sigma_kw=40.0)
    # every problem by the QPs (the closed forms would leave some GERs none to reuse)
    sc = dataclasses.replace(sc, mmpc_options={**sc.mmpc_options, "closed_form": False})
    fresh_sc = dataclasses.replace(sc, mmpc_options={**sc.mmpc_options, "reuse_solvers": False})
    reused_model, fresh_model = GridModel(sc), GridModel(fresh_sc)
    reused, fresh = reused_model.run(), fresh_model.run()
    caches = [a.solver_cache for a in reused_model.ger_agents]
    assert all(c is not None and c.reuses > 0 for c in caches)
    assert all(a.solver_cache is None for a in fresh_model.ger_agents)
    assert reused.events == fresh.events and reused.messages == fresh.messages
    for name in ("e_b_kwh", "p_b_kw", "edge_kw", "mp_c_kw", "p_c_kw"):
        np.testing.assert_allclose(getattr(reused, name), getattr(fresh, name), rtol=0,
                                   atol=1e-3, err_msg=name)  # fmt: skip
    assert reused.energy_residual_kwh < 1e-9


def test_a_link_down_for_an_hour_carries_nothing_and_the_ledger_closes() -> None:
    """Down from 10 ms after a tracking instant for an hour: nothing sent in the hour is
    delivered, nor is anything sent before it and still on the way when it begins."""
    sc = random_scenario(9, n=5, duration_ms=3 * 3_600_000, sigma_kw=30.0)
    k, lo, hi = 1, 3_600_010, 7_200_010
    down = dataclasses.replace(sc.edges[k].link, down=((lo, hi),))
    sc = dataclasses.replace(sc, edges=tuple(dataclasses.replace(e, link=down) if j == k else e
                                             for j, e in enumerate(sc.edges)))  # fmt: skip
    res = GridModel(sc).run()
    log = res.message_log
    assert log is not None
    a, b = sc.edges[k].a, sc.edges[k].b
    on = ((log["src"] == a) & (log["dst"] == b)) | ((log["src"] == b) & (log["dst"] == a))
    t, status = log["sent_ms"], log["status"]
    inside = on & (t >= lo) & (t < hi)
    assert inside.sum() > 0 and set(status[inside]) == {"down"}
    # on the way when the link went down (sent at the tracking instant, 10 ms before)
    caught = on & (t < lo) & (status == "down")
    assert caught.sum() > 0 and (t[caught] >= lo - 1_000).all()
    delivered = on & (status == "delivered")
    arrive = t + log["delay_ms"]
    assert not (delivered & (arrive >= lo) & (t < hi)).any()
    assert (status[on & ~inside & ~caught] == "delivered").all()
    assert res.energy_residual_kwh < 1e-9


def _exchange_starts(sc: NetworkScenario) -> dict[int, list[int]]:
    """Each GER's FCS exchange start times (its pc messages' send times)."""
    log = GridModel(sc).run().message_log
    assert log is not None
    pc = log["kind"] == "pc"
    return {int(i): sorted(set(log["sent_ms"][pc & (log["src"] == i)].tolist()))
            for i in np.unique(log["src"][pc])}  # fmt: skip


def test_compute_times_draw_from_a_stream_per_agent_and_kind() -> None:
    """A jitter on the MMPC's compute time leaves every FCS start where it was, and a GER
    added (at the end) leaves the others' compute times alone: they shared one stream."""
    from ger_abm.engine import GerSpec, GridPortSpec

    sc = random_scenario(12, n=4, duration_ms=3_600_000)
    flc = Delay(100.0, "uniform", 50.0)
    const = dataclasses.replace(sc, timing=TimingSpec(mmpc_compute=Delay(2_000.0), flc_compute=flc))
    jitter = dataclasses.replace(const, timing=TimingSpec(
        mmpc_compute=Delay(2_000.0, "uniform", 1.0), flc_compute=flc))  # fmt: skip
    base = _exchange_starts(const)
    assert sorted(base) == [0, 1, 2, 3] and all(len(t) == 20 for t in base.values())
    assert len({t[0] for t in base.values()}) > 1  # the draws differ between agents
    assert _exchange_starts(jitter) == base
    alone = GerSpec("G4", e_init_kwh=20.0, tracking="none", grid=GridPortSpec(np.zeros(96)))
    more = _exchange_starts(dataclasses.replace(const, gers=(*const.gers, alone)))
    assert {i: t for i, t in more.items() if i < 4} == base


def _master_and_slave(down: tuple[tuple[int, int], ...], periods: int) -> NetworkScenario:
    """A master and a slave ticking 1999 ms after it, waiting 898.5 s for its plan: the
    master's next plan reaches it before the deadline when this period's is lost."""
    from ger_abm.engine import EdgeSpec, GerSpec, GridPortSpec

    rng = np.random.default_rng(1)
    gers = (GerSpec("M", role="master", grid=GridPortSpec(p_ref_kw=np.full(96, 30.0)),
                    p_u_var_kw=rng.normal(0, 10, 96)),
            GerSpec("S", clock_offset_ms=1999, p_u_var_kw=rng.normal(0, 10, 96)))  # fmt: skip
    link = LinkSpec(latency_ms=20, jitter="none", down=down)
    p_ref = rng.normal(0, 15, 96) + 40 * np.sin(np.arange(96) / 5)
    return NetworkScenario("newer_plan", gers, (EdgeSpec(0, 1, p_ref, link=link),),
                           duration_ms=periods * MMPC_PERIOD_MS,
                           timing=TimingSpec(plan_deadline_ms=898_500))  # fmt: skip


def _plans_and_solves(sc: NetworkScenario) -> tuple[Any, dict[int, np.ndarray], dict[int, Any]]:
    model = GridModel(sc)
    sent: dict[int, np.ndarray] = {}
    send = model.net.send

    def spy_send(msg: Any) -> None:
        if msg.kind == "plan":
            sent[msg.period] = msg.data
        send(msg)

    model.net.send = spy_send  # type: ignore[method-assign]
    solves: dict[int, Any] = {}
    real = model.ger_agents[1].mmpc_problem

    def spy(slots: Any, e_now: float, from_masters: Any) -> Any:
        solves[model.kernel.now_ms] = (int(slots[0]), from_masters.get(0))
        return real(slots, e_now, from_masters)

    model.ger_agents[1].mmpc_problem = spy  # type: ignore[method-assign]
    return model.run(), sent, solves


@pytest.mark.spies
def test_a_plan_of_a_later_period_is_kept_for_it_not_used_for_this_one() -> None:
    """Period 1's plan is lost; at period 1's deadline (1,800,499 ms) the slave already
    has period 2's (sent at 1,800,000 ms): it solves period 1 with period 0's plan shifted
    by one slot, and period 2, at its tick 2 s later, with period 2's plan on time.  It used
    period 2's plan for period 1, unshifted, and called it "previous, shifted"."""
    res, sent, solves = _plans_and_solves(_master_and_slave(((899_000, 901_000),), 3))
    assert sorted(sent) == [0, 1, 2]
    assert sorted(solves) == [1_999, 1_800_499, 1_801_999]
    first, late, third = (solves[t] for t in sorted(solves))
    assert [first[0], late[0], third[0]] == [0, 1, 2]
    np.testing.assert_array_equal(first[1], sent[0])
    np.testing.assert_array_equal(late[1], np.concatenate([sent[0][1:], sent[0][-1:]]))
    np.testing.assert_array_equal(third[1], sent[2])
    assert res.plans is not None
    assert (res.plans["on_time"], res.plans["missing_used_previous"],
            res.plans["missing_used_own_ref"], res.plans["late"]) == (2, 1, 0, 0)  # fmt: skip
    assert res.plans["not_this_period"] == [
        {"ger": "S", "master": "M", "t_ms": 1_800_499, "used": "previous, shifted"}]


@pytest.mark.spies
def test_without_an_earlier_plan_a_later_periods_plan_leaves_the_slave_its_own_ref() -> None:
    res, sent, solves = _plans_and_solves(_master_and_slave(((0, 100),), 2))
    assert sorted(sent) == [0, 1] and sorted(solves) == [900_499, 901_999]
    assert solves[900_499][1] is None  # period 0 with its own P_ref: no plan of period <= 0
    np.testing.assert_array_equal(solves[901_999][1], sent[1])
    assert res.plans is not None
    assert res.plans["on_time"] == 1 and res.plans["missing_used_own_ref"] == 1
    assert res.plans["missing_used_previous"] == 0


def test_messages_in_flight_at_the_end_are_not_reported_delivered() -> None:
    """A link as slow as the run is long: its messages are still on the way when the run
    ends, so the report counts them in flight, not delivered, and not in the delays."""
    sc = random_scenario(5, n=4, duration_ms=TRACKING_PERIOD_MS, sigma_kw=30.0)
    slow = LinkSpec(latency_ms=TRACKING_PERIOD_MS, jitter="none")
    sc = dataclasses.replace(sc, edges=(dataclasses.replace(sc.edges[0], link=slow),
                                        *sc.edges[1:]))  # fmt: skip
    res = GridModel(sc).run()
    assert res.network is not None and res.message_log is not None
    pk = res.network["per_kind"]
    on = res.message_log["delay_ms"] < 0
    assert sum(v["in_flight"] for v in pk.values()) == res.messages["in_flight"] > 0
    assert sum(v["delivered"] for v in pk.values()) == res.messages["delivered"]
    for v in pk.values():
        assert v["sent"] == v["delivered"] + v["lost"] + v["dropped_down"] + v["in_flight"]
    assert res.network["delay_ms"]["max"] < TRACKING_PERIOD_MS
    assert res.network["delay_ms"]["count"] == res.messages["delivered"] == (~on).sum()
    assert set(res.message_log["status"][on]) == {"in_flight"}


def test_an_agent_s_problem_is_built_again_only_from_other_inputs() -> None:
    """GerAgent.mmpc_problem keeps its last problem: the same slots, E_init bits, given
    ports and fault limits give the same object (the solve worker's and the agent's are
    then one); any of them changed gives a new problem built from it."""
    sc = random_scenario(3, n=5)
    model = GridModel(sc, solve_workers=0)
    agent = model.ger_agents[1]  # a slave
    slots = np.arange(sc.horizon)
    first = agent.mmpc_problem(slots, 20.0, {})
    assert agent.mmpc_problem(np.arange(sc.horizon), 20.0, {}) is first
    e = agent.ports[0][1]
    given = {e: np.full(sc.horizon, 3.0)}
    changed = [
        agent.mmpc_problem(slots + 1, 20.0, {}),
        agent.mmpc_problem(slots, float(np.nextafter(20.0, 21.0)), {}),
        agent.mmpc_problem(slots, 20.0, given),
    ]
    agent.port_limits = {e: 5.0}
    changed.append(agent.mmpc_problem(slots, 20.0, given))
    agent.port_limits, agent.p_bn_limit = {}, 10.0
    changed.append(agent.mmpc_problem(slots, 20.0, given))
    for a, b in zip([first, *changed], changed, strict=False):
        assert a is not b and not a.identical(b)
    assert changed[1].e_init == np.nextafter(20.0, 21.0)
    assert changed[3].p_rn[0] == 5.0 and changed[4].p_bn == 10.0


class _GcWatch(GridModel):
    """Records, at every tracking tick, the collector's thresholds, whether it is on and
    how many objects are frozen; with ``cycles``, makes that many cyclic lists there
    (garbage at once)."""

    def __init__(self, *a: Any, cycles: int = 0, **k: Any) -> None:
        super().__init__(*a, **k)
        self.cycles = cycles
        self.seen: list[tuple[tuple[int, int, int], bool, int]] = []

    def _tracking_step(self, agents: np.ndarray, ks: np.ndarray) -> None:
        import gc

        self.seen.append((gc.get_threshold(), gc.isenabled(), gc.get_freeze_count()))
        for _ in range(self.cycles):
            loop: list[Any] = []
            loop.append(loop)
        super()._tracking_step(agents, ks)


def _passes_during(model: GridModel, monkeypatch: pytest.MonkeyPatch) -> list[dict[str, int]]:
    """The collector's automatic passes while ``model``'s kernel runs: from when its run
    has set the collector up (after the full collection it begins with) to its end, but
    the young passes it makes itself at each 3-min boundary."""
    import gc

    assert gc.get_freeze_count() == 0  # (nothing frozen before: a run of its own)
    passes: list[dict[str, int]] = []
    state = {"on": False, "own": False}
    enter, young = gc_mod.QuietCollector.enter, gc_mod.young_pass

    def entered(self: Any) -> Any:
        out = enter(self)
        state["on"] = True
        return out

    def own_pass() -> None:
        state["own"] = True
        young()
        state["own"] = False

    monkeypatch.setattr(gc_mod.QuietCollector, "enter", entered)
    monkeypatch.setattr(model_mod, "young_pass", own_pass)

    def watch(phase: str, info: dict[str, int]) -> None:
        if phase == "stop" and state["on"] and not state["own"] and gc.get_freeze_count():
            passes.append(dict(info))

    gc.callbacks.append(watch)
    try:
        model.run()
    finally:
        gc.callbacks.remove(watch)
    return passes


def test_the_collector_does_not_pass_at_every_burst_of_a_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A run raises the young generation's threshold (its passes found nothing, at
    Python's 700 thousands an hour: 18 % of a 10,000-GER hour) and puts the thresholds
    back after it, the model frozen meanwhile and not after."""
    import gc

    before = gc.get_threshold()
    gc.set_threshold(700, 10, 10)  # Python's default, whatever the session set
    try:
        model = _GcWatch(random_scenario(3, n=40, p_edge=0.1, duration_ms=3_600_000))
        passes = _passes_during(model, monkeypatch)
        assert gc.get_threshold() == (700, 10, 10)
        assert gc.get_freeze_count() == 0
    finally:
        gc.set_threshold(*before)
    assert passes == []  # at 700: 24 passes in this run (seen before the change)
    assert model.seen and all(t == (gc_mod.YOUNG_THRESHOLD, 10, 10) and on and frozen > 0
                              for t, on, frozen in model.seen)  # fmt: skip


def test_a_run_collects_the_cycles_it_makes_at_each_boundary() -> None:
    """The young pass at every 3-min boundary collects an interval's cyclic garbage
    there (a policy's that makes 4,000 cycles a tick: far below the raised threshold)."""
    import gc

    collected: list[int] = []

    def watch(phase: str, info: dict[str, int]) -> None:
        if phase == "stop" and info["generation"] == 0 and gc.get_freeze_count():
            collected.append(info["collected"])

    model = _GcWatch(random_scenario(3, n=6, duration_ms=3_600_000), cycles=4_000)
    gc.callbacks.append(watch)
    try:
        model.run()
    finally:
        gc.callbacks.remove(watch)
    ticks = len(model.seen)
    assert ticks == 20 and len(collected) >= ticks
    assert sum(collected) >= 4_000 * ticks  # every cycle, within its own interval
    assert max(collected) < 2 * 4_000 + 1_000


def test_the_collector_changes_no_bit_of_a_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run at Python's threshold (and no young passes) and one as the engine sets it
    up: the same results, field by field, bit for bit."""
    from tests.engine_helpers import assert_same_run

    sc = random_scenario(5, n=8, duration_ms=2 * 3_600_000)
    quiet = GridModel(sc).run()
    monkeypatch.setattr(gc_mod, "YOUNG_THRESHOLD", 700)
    monkeypatch.setattr(model_mod, "young_pass", lambda: None)
    assert_same_run(GridModel(sc).run(), quiet)


def test_a_collector_turned_off_stays_off_and_an_error_puts_the_thresholds_back() -> None:
    import gc

    before = gc.get_threshold()
    try:
        gc.set_threshold(0, 10, 10)  # off by its threshold
        model = _GcWatch(random_scenario(3, n=4, duration_ms=900_000))
        model.run()
        assert {t for t, _, _ in model.seen} == {(0, 10, 10)}
        gc.set_threshold(700, 10, 10)
        gc.disable()  # off by gc.disable()
        try:
            model = _GcWatch(random_scenario(3, n=4, duration_ms=900_000))
            model.run()
            assert not any(on for _, on, _ in model.seen) and not gc.isenabled()
        finally:
            gc.enable()

        class Fails(_GcWatch):
            def _tracking_step(self, agents: np.ndarray, ks: np.ndarray) -> None:
                super()._tracking_step(agents, ks)
                raise RuntimeError("a policy's bug")

        gc.set_threshold(900, 11, 12)
        failing = Fails(random_scenario(3, n=4, duration_ms=900_000))
        with pytest.raises(RuntimeError, match="a policy's bug"):
            failing.run()
        assert failing.seen[0][0] == (gc_mod.YOUNG_THRESHOLD, 11, 12)  # raised meanwhile
        assert gc.get_threshold() == (900, 11, 12) and gc.get_freeze_count() == 0
    finally:
        gc.set_threshold(*before)


def test_overlapping_runs_share_the_collector_s_set_up() -> None:
    """A run inside another's callback (or in another thread): the inner run's end does
    not undo the outer's set-up; the last to end puts the thresholds back."""
    import gc

    inner_seen: list[tuple[tuple[int, int, int], int]] = []

    class Outer(_GcWatch):
        def _tracking_step(self, agents: np.ndarray, ks: np.ndarray) -> None:
            super()._tracking_step(agents, ks)
            if len(self.seen) == 2:
                GridModel(random_scenario(4, n=3, duration_ms=900_000)).run()
                inner_seen.append((gc.get_threshold(), gc.get_freeze_count()))

    before = gc.get_threshold()
    gc.set_threshold(700, 10, 10)
    try:
        outer = Outer(random_scenario(3, n=4, duration_ms=1_800_000))
        outer.run()
        assert inner_seen and inner_seen[0][0] == (gc_mod.YOUNG_THRESHOLD, 10, 10)
        assert inner_seen[0][1] > 0  # still frozen for the outer run
        assert all(t == (gc_mod.YOUNG_THRESHOLD, 10, 10) and frozen > 0
                   for t, _, frozen in outer.seen)  # fmt: skip
        assert gc.get_threshold() == (700, 10, 10) and gc.get_freeze_count() == 0
    finally:
        gc.set_threshold(*before)


class _FatesPool:
    """What GridModel._hand_links_over asks of a solve pool, recorded."""

    def __init__(self) -> None:
        self.draws: list[Any] = []

    def fates_want(self, index: int) -> None:
        pass

    def fates_wait(self, index: int) -> bool:
        return False

    def fates_start(self, draws: list[Any], per: int, sink: Any) -> bool:
        self.draws = list(draws)
        return True


def test_links_that_share_a_generator_keep_their_draws() -> None:
    """Only a link with a generator of its own is handed over: two links drawing from one
    (a network built by hand) keep drawing in the run's order, as do bursty links; the
    others' generators go over as they are, once each."""
    from ger_abm.engine.linkspec import BurstSpec

    sc = random_scenario(3, n=8, p_edge=0.6)
    model = GridModel(sc)
    links = list({id(v): v for v in model.net.links.values()}.values())
    assert len(links) >= 4
    links[1].rng = links[0].rng
    links[2].spec = dataclasses.replace(links[2].spec, burst=BurstSpec(0.1, 0.3, 0.5))
    pool = _FatesPool()
    model._hand_links_over(pool)  # type: ignore[arg-type]
    gone = [d[0] for d in pool.draws]
    assert len(gone) == len(links) - 3 and len({id(g) for g in gone}) == len(gone)
    assert all(link._ahead is None for link in links[:3])
    assert all(link._ahead is not None and link.rng is g for link, g in zip(links[3:], gone,
                                                                             strict=True))  # fmt: skip
