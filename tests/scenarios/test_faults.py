"""Faults in whole network runs: one test per kind, the rejoin, random schedules.

Each test asserts the model's response where the run shows it (the recorded columns, the
message log, the MMPC failures) and that the energy ledger closes; the random schedules
assert that every run ends, the ledger closes and no invariant is violated silently.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ger_abm.engine import GridModel, SimulationResult, simulate
from ger_abm.engine.faults import FAULT_KINDS, FaultSpec
from ger_abm.engine.recorder import COLUMNS, Column
from ger_abm.engine.timing import Delay, TimingSpec
from ger_abm.io.network_toml import load_network, network_from_dict, read_toml
from tests.engine_helpers import random_scenario

ROOT = Path(__file__).resolve().parents[2]
TEN = ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"
MIN = 60_000
#: Each edge's power at the interval's start (after the dispatch), kW into its first GER.
EDGE_NOW = Column("edge_now_kw", "edge", "kW", "start", "edge power at the interval's start",
                  lambda model, _means: model.fleet.port_sched + model.fleet.port_comp)


def ten_ger(hours: float, faults: list[dict[str, Any]], **run: Any) -> dict[str, Any]:
    """The ten-GER day's tables, ``hours`` long, with ``[[fault]]`` tables."""
    raw = copy.deepcopy(read_toml(TEN))
    raw["run"]["duration_min"] = round(hours * 60)
    raw["run"].update(run)
    raw["fault"] = faults
    return raw


def run(raw: dict[str, Any], columns: tuple[Column, ...] = COLUMNS) -> SimulationResult:
    return GridModel(network_from_dict(raw, str(TEN)), columns=columns).run()


def rows_in(res: SimulationResult, t0_ms: int, t1_ms: int) -> np.ndarray:
    """The intervals lying wholly inside ``[t0_ms, t1_ms)``."""
    return np.flatnonzero((res.t_ms >= t0_ms) & (res.t_ms + 180_000 <= t1_ms))


def closes(res: SimulationResult) -> None:
    """The ledger closes and no invariant was violated."""
    assert res.energy_residual_kwh < 1e-6
    inv = res.invariants
    assert inv is not None
    assert all(c.get("violations", 0) == 0 for c in inv.values()), inv
    assert inv["ledger"]["checked"] == res.t_ms.size
    assert not [e for e in res.event_log if e["kind"] == "invariant"]


def edges_of(res: SimulationResult, i: int) -> list[int]:
    return [k for k, (a, b) in enumerate(res.edges) if i in (a, b)]


# ------------------------------------------------------------------ GER offline


def test_a_ger_offline_holds_then_opens_its_ports_stops_talking_and_rejoins() -> None:
    """DER3 offline 60-120 min, holding its set-points for 2 min: the held values stay for
    the hold, then its edges carry 0 kW; it sends nothing, what reaches it is dropped; its
    neighbours carry on; it decides nothing; at 120 min it rejoins and re-plans."""
    t0, t1, hold = 60 * MIN, 120 * MIN, 120_000
    res = run(ten_ger(3, [{"kind": "ger_offline", "ger": "DER3", "start_min": 60,
                           "end_min": 120, "hold_ms": hold}]),
              (*COLUMNS, EDGE_NOW))  # fmt: skip
    i = res.names.index("DER3")
    mine = edges_of(res, i)
    r0 = int(np.flatnonzero(res.t_ms == t0)[0])
    held = res.columns["edge_now_kw"][r0, mine]  # in force when the fault began
    assert np.all(np.abs(held) > 0.1)
    # Held for 2 of the interval's 3 min, then 0 kW: the mean is 2/3 of the held value.
    np.testing.assert_allclose(res.edge_kw[r0, mine], held * hold / 180_000, rtol=1e-12)
    inside = rows_in(res, t0 + 180_000, t1)
    assert inside.size == 19
    assert np.all(res.edge_kw[np.ix_(inside, mine)] == 0.0)
    assert np.all(res.p_c_kw[inside, i] == 0.0) and np.all(res.np_c_kw[inside, i] == 0.0)
    log = res.message_log
    assert log is not None
    window = (log["sent_ms"] >= t0) & (log["sent_ms"] < t1)
    assert not np.any(window & (log["src"] == i)), "an offline GER sends nothing"
    to_me = window & (log["dst"] == i)
    assert to_me.sum() > 0 and np.all(log["status"][to_me] == "offline")
    assert np.all(log["delay_ms"][to_me] == -1)
    others = window & (log["src"] != i)
    assert np.sum(others & (log["status"] == "delivered")) > 100, "the neighbours carry on"
    f = res.faults[0]
    assert f["solves_skipped"] == 4 and f["tracking_ticks_skipped"] == 20
    assert f["messages_dropped_on_arrival"] == int(to_me.sum())
    assert f["rejoined_ms"] == t1 and "rejoined" in f["response"]
    after = rows_in(res, t1, t1 + 15 * MIN)
    assert np.all(np.abs(res.edge_kw[np.ix_(after, mine)]) > 0), "its ports carry again"
    assert np.any(log["src"][log["sent_ms"] >= t1] == i), "it talks again"
    kinds = [(e["kind"], e["t_ms"]) for e in res.event_log if e["ger"] == "DER3"
             and e["kind"] in ("fault", "response")]  # fmt: skip
    assert kinds == [("fault", t0), ("response", t0 + hold), ("response", t1)]
    closes(res)


def test_after_an_hour_offline_the_buffer_is_back_on_its_me_ref_within_15_min() -> None:
    """DER4 (a load: it drains while it is an island) is offline 60-126 min; the plan it
    held is stale by then (its ME_ref kWh away from its buffer).  Rejoining between two
    ticks, it re-plans at once from its measured energy: within the next 15-min period its
    dE_ref stays within the band the same GER keeps before the fault (the variation is
    small here: the physics allows it)."""
    t0, t1 = 60 * MIN, 126 * MIN  # it rejoins between two 15-min ticks
    base = ten_ger(2.5, [{"kind": "ger_offline", "ger": "DER4", "start_min": 60,
                          "end_min": 126}])  # fmt: skip
    base["defaults"]["sigma_kw"] = 2.0
    for g in base["ger"]:
        g.pop("sigma_kw", None)
    res = run(base)
    i = res.names.index("DER4")
    last = rows_in(res, t0, t1)[-1]
    stale = abs(res.me_ref_kwh[last, i] - res.e_b_kwh[last, i])
    assert stale > 2.0, "the plan it held is far from its buffer"
    before = rows_in(res, 15 * MIN, t0)
    band = np.max(np.abs(res.delta_e_ref_kwh[before, i]))
    after = rows_in(res, t1, t1 + 15 * MIN)
    assert after.size == 5
    gap = np.abs(res.delta_e_ref_kwh[after, i])
    assert np.all(gap <= max(band, 0.2)), (gap, band)
    closes(res)


def test_a_rejoin_on_a_tick_solves_once_and_its_plan_starts_at_that_tick() -> None:
    """The master DER6 offline 20-60 min rejoins at its own tick (60 min) with a compute
    time of 60 s +- 30 s: it solves once there (two ticks skipped, no extra solve), and the
    plan in force at 69 min is the tick's, in its first slot.  Its slave DER7, offline over
    the same window, solves at 60 min as it does without the fault."""
    faults = [{"kind": "ger_offline", "ger": name, "start_min": 20, "end_min": 60}
              for name in ("DER6", "DER7")]  # fmt: skip
    raw = ten_ger(1.5, faults)
    raw["timing"] = {"mmpc_compute_ms": {"ms": 60_000, "jitter": "uniform", "jitter_ms": 30_000}}
    base = dict(raw, fault=[])
    calls, used = [], []
    for r in (raw, base):
        model = GridModel(network_from_dict(r, str(TEN)))
        model.run(until_ms=69 * MIN)
        calls.append(model.mmpc_calls)
        used.append([p for p in model.plan_log if p["ger"] == "DER7" and p["t_ms"] >= 60 * MIN])
        if r is raw:
            i = 5
            assert model.plans.t0_ms[i] == 60 * MIN and model.plans.slot[i] == 0
            assert model.ger_agents[i].plan is not None
    assert calls[0] == calls[1] - 2 * 2  # each skipped its ticks at 30 and 45 min, no more
    # DER7's solve at 60 min waits for DER6's plan of that period as without the fault (the
    # compute time may still make it take the previous one at its deadline, in both).
    assert used[0] == used[1]


def test_a_held_grid_port_still_obeys_its_converter_fault() -> None:
    """DER1 offline from 6 min, holding for 20 min; its grid converter fails at 12 min
    without a route: the held grid port carries nothing from then."""
    res = run(ten_ger(1, [
        {"kind": "ger_offline", "ger": "DER1", "start_min": 6, "end_min": 40,
         "hold_ms": 1_200_000},
        {"kind": "converter", "ger": "DER1", "layer": "R", "port": "grid", "start_min": 12,
         "end_min": 30},
    ]))  # fmt: skip
    assert res.ext_kw is not None
    assert np.all(np.abs(res.ext_kw[rows_in(res, 6 * MIN, 12 * MIN), 0]) > 1.0)  # held
    assert np.all(res.ext_kw[rows_in(res, 12 * MIN, 30 * MIN), 0] == 0.0)
    closes(res)


def test_a_port_between_two_offline_gers_opens_when_either_end_does() -> None:
    """DER3 holds its set-points for 10 min, DER4 opens its ports at once: their shared
    edge carries nothing (one end open), DER3's other edges keep their held values."""
    res = run(ten_ger(1.5, [
        {"kind": "ger_offline", "ger": "DER3", "start_min": 30, "end_min": 60,
         "hold_ms": 600_000},
        {"kind": "ger_offline", "ger": "DER4", "start_min": 30, "end_min": 60, "hold_ms": 0},
    ]), (*COLUMNS, EDGE_NOW))  # fmt: skip
    shared, other = res.edges.index((2, 3)), res.edges.index((1, 2))
    rows = rows_in(res, 30 * MIN, 39 * MIN)
    assert np.all(res.edge_kw[rows, shared] == 0.0)
    held = res.columns["edge_now_kw"][rows[0], other]
    assert abs(held) > 0.1 and np.all(res.edge_kw[rows, other] == held)
    closes(res)


def test_a_master_offline_leaves_its_slaves_to_their_deadline() -> None:
    """The master DER6 offline for 30 min: its slaves solve at their plan deadline with
    its previous plan (shifted) or their own P_ref, and say so; it rejoins and re-plans."""
    res = run(ten_ger(2, [{"kind": "ger_offline", "ger": "DER6", "start_min": 45,
                           "end_min": 75}]))  # fmt: skip
    plans = res.plans
    assert plans is not None
    missing = [p for p in plans["not_this_period"] if p["master"] == "DER6"]
    assert missing and all(45 * MIN <= p["t_ms"] < 75 * MIN for p in missing)
    assert "rejoined at 4500000 ms" in res.faults[0]["response"]
    closes(res)


# ------------------------------------------------------------------ converters


def _baseline(hours: float) -> SimulationResult:
    return run(ten_ger(hours, []))


def test_an_r_layer_converter_fault_limits_its_port_to_the_fallback() -> None:
    """DER1's converter of its port to DER2 fails, fallback 5 kW, 30-90 min: the edge's
    power stays within 5 kW there (it carries more without the fault), then recovers."""
    res = run(ten_ger(2, [{"kind": "converter", "ger": "DER1", "layer": "R", "port": "DER2",
                           "fallback_kw": 5.0, "start_min": 30, "end_min": 90}]))  # fmt: skip
    base = _baseline(2)
    k = res.edges.index((0, 1))
    inside = rows_in(res, 30 * MIN, 90 * MIN)
    assert np.all(np.abs(res.edge_kw[inside, k]) <= 5.0 + 1e-9)
    # DER1's own MMPC knows its converter: its plan keeps the port within 5 kW.
    model = GridModel(network_from_dict(ten_ger(2, [{"kind": "converter", "ger": "DER1",
        "layer": "R", "port": "DER2", "fallback_kw": 5.0, "start_min": 30, "end_min": 90}]),
        str(TEN)))  # fmt: skip
    model.run(until_ms=75 * MIN)
    plan = model.ger_agents[0].plan
    assert plan is not None and model.ger_agents[0].ports[0] == ("edge", k, 1.0)
    assert np.max(np.abs(plan.p_r[0])) <= 5.0 + 1e-6 < np.max(np.abs(base.edge_kw[:, k]))
    assert np.max(np.abs(base.edge_kw[inside, k])) > 10.0
    after = rows_in(res, 90 * MIN, 120 * MIN)
    assert np.max(np.abs(res.edge_kw[after, k])) > 5.0
    assert res.invariants is not None and res.invariants["edge_rating"]["worst_ratio"] <= 1.0
    assert "at most 5 kW" in res.faults[0]["response"]
    closes(res)


def test_a_b_layer_fault_limits_the_buffer_and_curtails_the_rest() -> None:
    """DER5's B-layer converter fails down to 3 kW for an hour: |P_B| <= 3 kW there, and
    what the bus asks beyond it is curtailed (booked, and logged as protection)."""
    res = run(ten_ger(2, [{"kind": "converter", "ger": "DER5", "layer": "B",
                           "fallback_kw": 3.0, "start_min": 30, "end_min": 90}]))  # fmt: skip
    base = _baseline(2)
    i = res.names.index("DER5")
    inside = rows_in(res, 30 * MIN, 90 * MIN)
    assert np.all(np.abs(res.p_b_kw[inside, i]) <= 3.0 + 1e-9)
    assert np.max(np.abs(base.p_b_kw[inside, i])) > 10.0
    f = res.faults[0]
    assert abs(f["curtailed_in_window_kwh"]) > 1.0
    prot = [e for e in res.event_log if e["kind"] == "protection" and e["ger"] == "DER5"]
    assert prot and "rating" in prot[0]["text"] and 30 * MIN <= prot[0]["t_ms"] < 90 * MIN
    closes(res)


def test_a_grid_port_converter_without_a_route_carries_nothing() -> None:
    res = run(ten_ger(1.5, [{"kind": "converter", "ger": "DER1", "layer": "R", "port": "grid",
                             "start_min": 30, "end_min": 60}]))  # fmt: skip
    i = res.names.index("DER1")
    inside = rows_in(res, 30 * MIN, 60 * MIN)
    assert res.ext_kw is not None
    assert np.all(res.ext_kw[inside, i] == 0.0)
    assert np.all(np.abs(res.ext_kw[rows_in(res, 60 * MIN, 90 * MIN), i]) > 1.0)
    closes(res)


def test_converter_faults_with_the_device_model_on() -> None:
    """With the device model: the B-layer's saturation follows the fault (|P_B| within the
    fallback, but for its 1-ms lag as the limit drops: 1e-3 kW in a 3-min mean), the port's
    converter follows its limit (5-ms lag), and u_bus stays in its band."""
    raw = ten_ger(0.2, [  # a saturated B-layer is stepped every ms: a short window
        {"kind": "converter", "ger": "DER5", "layer": "B", "fallback_kw": 3.0,
         "start_min": 3, "end_min": 6},
        {"kind": "converter", "ger": "DER1", "layer": "R", "port": "DER2", "fallback_kw": 5.0,
         "start_min": 3, "end_min": 9},
    ])  # fmt: skip
    raw["device"] = {"enabled": True, "window_ms": 50}
    res = run(raw)
    assert res.u_bus is not None
    i = res.names.index("DER5")
    assert np.all(np.abs(res.p_b_kw[rows_in(res, 3 * MIN, 6 * MIN), i]) <= 3.0 + 1e-3)
    k = res.edges.index((0, 1))
    assert np.all(np.abs(res.edge_kw[rows_in(res, 3 * MIN, 9 * MIN), k]) <= 5.0 + 1e-3)
    inv = res.invariants
    assert inv is not None and inv["u_bus_band"]["checked"] > 0
    assert inv["u_bus_band"]["trips"] == 0
    closes(res)


# ------------------------------------------------------------------ links


def test_a_link_flap_drops_messages_only_while_down_and_is_seeded() -> None:
    faults = [{"kind": "link_flap", "edge": ["DER2", "DER3"], "mean_up_s": 120,
               "mean_down_s": 30, "start_min": 15, "end_min": 75}]  # fmt: skip
    res = run(ten_ger(1.5, faults))
    again = run(ten_ger(1.5, faults))
    log = res.message_log
    assert log is not None
    on = ((log["src"] == 1) & (log["dst"] == 2)) | ((log["src"] == 2) & (log["dst"] == 1))
    down = on & (log["status"] == "down")
    assert down.sum() > 0
    assert np.all((log["sent_ms"][down] >= 15 * MIN) & (log["sent_ms"][down] < 75 * MIN))
    assert not np.any(log["status"][~on] == "down")
    f = res.faults[0]
    assert f["outages"] > 3 and f["dropped_down"] == int(down.sum())
    assert again.faults[0]["down_s"] == f["down_s"]  # the same seed: the same outages
    np.testing.assert_array_equal(again.e_b_kwh, res.e_b_kwh)
    closes(res)


def test_a_loss_burst_loses_every_message_of_its_window_only() -> None:
    res = run(ten_ger(1.5, [{"kind": "loss_burst", "edge": ["DER8", "DER9"], "loss": 1.0,
                             "start_min": 30, "end_min": 60}]))  # fmt: skip
    log = res.message_log
    assert log is not None
    on = ((log["src"] == 7) & (log["dst"] == 8)) | ((log["src"] == 8) & (log["dst"] == 7))
    inside = on & (log["sent_ms"] >= 30 * MIN) & (log["sent_ms"] < 60 * MIN)
    assert inside.sum() > 10 and np.all(log["status"][inside] == "lost")
    assert not np.any(log["status"][~inside] == "lost")
    assert res.faults[0]["lost"] == int(inside.sum())
    closes(res)


# ------------------------------------------------------------------ solver


@pytest.mark.parametrize("mode", ["fail", "timeout"])
def test_a_solver_fault_keeps_the_plan_in_force_shifted(mode: str) -> None:
    """The master DER6's MMPC fails (or runs into a 2-min budget) at its three ticks of
    45-90 min: each failure is logged with the fault, it carries out its plan of 30 min
    shifted, its slaves get that plan; the run counts as a success."""
    res = run(ten_ger(2, [{"kind": "solver", "ger": "DER6", "mode": mode,
                           "budget_ms": 120_000, "start_min": 45, "end_min": 90}]))  # fmt: skip
    fails = [f for f in res.mmpc_failures if f["ger"] == "DER6"]
    delay = 120_000 if mode == "timeout" else 0
    assert [f["t_ms"] for f in fails] == [t * MIN + delay for t in (45, 60, 75)]
    assert all(f["fault"] == 0 for f in fails)
    assert [f["kept"] for f in fails] == [f"the plan of t = {30 * MIN} ms, shifted by {s} "
                                          f"slot{'s' if s > 1 else ''}" for s in (1, 2, 3)]
    assert res.success and res.faults[0]["failed_solves"] == 3
    assert sum(1 for e in res.event_log if e["kind"] == "response") == 3
    closes(res)


# ------------------------------------------------------------------ measurement


def test_the_mmpc_plans_from_the_reading_and_overlapping_freezes_hold() -> None:
    """DER9's sensor reads 3 kWh high 30-60 min: its plan of 45 min starts from the
    reading.  DER3's sensor freezes at 9 and again at 15 min (to 24 and 30 min): from 24
    to 30 min it still reads what it read at 15 min."""
    model = GridModel(network_from_dict(ten_ger(1, [
        {"kind": "bad_measurement", "ger": "DER9", "mode": "bias", "bias_kwh": 3.0,
         "start_min": 30, "end_min": 60},
        {"kind": "bad_measurement", "ger": "DER3", "mode": "frozen", "start_min": 9,
         "end_min": 24},
        {"kind": "bad_measurement", "ger": "DER3", "mode": "frozen", "start_min": 15,
         "end_min": 30},
    ]), str(TEN)))  # fmt: skip
    res = model.run(until_ms=48 * MIN)
    at = {int(t) // MIN: k for k, t in enumerate(res.t_ms)}
    assert model.plans.t0_ms[8] == 45 * MIN
    assert model.plans.e_points[8, 0] == min(res.e_b_kwh[at[42], 8] + 3.0, 40.0)
    frozen_15 = res.e_b_kwh[at[12], 2]  # the energy at 15 min: the end of 12-15
    for t in (24, 27):  # the FLC's input at the ticks of 24 and 27 min
        k = at[t]
        assert res.me_ref_kwh is not None
        assert res.delta_e_ref_in_kwh[k, 2] == res.me_ref_kwh[k, 2] - frozen_15
    assert model.faults.stats[2]["ticks_misread"] == 5


@pytest.mark.parametrize("mode", ["bias", "frozen"])
def test_a_bad_measurement_is_what_the_flc_sees_not_the_physics(mode: str) -> None:
    """DER9's E_B reads 3 kWh high (or frozen) 30-60 min: the FLC's input dE_ref (16) is
    ME_ref minus the reading; outside the window minus the true E_B."""
    res = run(ten_ger(1.5, [{"kind": "bad_measurement", "ger": "DER9", "mode": mode,
                             "bias_kwh": 3.0, "start_min": 30, "end_min": 60}]))  # fmt: skip
    i = res.names.index("DER9")
    assert res.me_ref_kwh is not None
    e_true = res.e_b_kwh[:-1, i]  # at each tick: the end of the interval before
    rows = np.arange(1, res.t_ms.size)
    inside = (res.t_ms[rows] >= 30 * MIN) & (res.t_ms[rows] < 60 * MIN)
    frozen_at = res.e_b_kwh[int(np.flatnonzero(res.t_ms == 30 * MIN)[0]) - 1, i]
    read = np.where(inside, np.clip(e_true + 3.0 if mode == "bias" else frozen_at, 10, 40),
                    e_true)  # fmt: skip
    np.testing.assert_allclose(res.delta_e_ref_in_kwh[rows, i], res.me_ref_kwh[rows, i] - read,
                               atol=1e-9)  # fmt: skip
    assert res.faults[0]["ticks_misread"] == 10
    closes(res)


# ------------------------------------------------------------------ the scenario file


def test_the_faults_scenario_lists_every_fault_with_its_response() -> None:
    """``scenarios/faults.toml``: every kind at least once; the run ends; each fault began
    and has a response; the ledger closes; no invariant violated."""
    sc = load_network(ROOT / "scenarios" / "faults.toml")
    assert {f.kind for f in sc.faults} == set(FAULT_KINDS)
    sc = dataclasses.replace(sc, duration_ms=24 * 60 * MIN)
    res = simulate(sc)
    assert not res.partial and res.success
    assert len(res.faults) == len(sc.faults)
    for f in res.faults:
        assert f["began"] and f["response"] and "none" not in f["response"], f
    assert {e["fault"] for e in res.event_log if e["kind"] == "fault"} == set(range(len(sc.faults)))
    closes(res)


# ------------------------------------------------------------------ random schedules

_KIND = st.sampled_from(FAULT_KINDS)


@st.composite
def fault_schedule(draw: st.DrawFn) -> list[FaultSpec]:
    """Up to 5 faults of any kind on a 4-GER network's GERs and links, windows within (or
    past) the run's hour."""
    out = []
    for _ in range(draw(st.integers(0, 5))):
        kind = draw(_KIND)
        start = draw(st.integers(0, 55)) * MIN + draw(st.sampled_from([0, 1, 90_000]))
        end = draw(st.one_of(st.none(), st.integers(start + 1, start + 90 * MIN)))
        kw: dict[str, Any] = {"kind": kind, "start_ms": start, "end_ms": end}
        if kind in ("link_flap", "loss_burst"):
            kw["edge"] = draw(st.integers(0, 3))
        else:
            kw["ger"] = draw(st.integers(0, 3))
        if kind == "ger_offline":
            kw["hold_ms"] = draw(st.sampled_from([0, 1, 500, 200_000]))
        elif kind == "converter":
            kw["layer"] = draw(st.sampled_from(["R", "F", "B"]))
            kw["fallback_kw"] = draw(st.sampled_from([0.0, 2.0, 50.0]))
            kw["port"] = -1 if kw["ger"] == 0 else next(
                k for k, (a, b) in enumerate(_EDGES) if kw["ger"] in (a, b))  # fmt: skip
        elif kind == "link_flap":
            kw["mean_up_ms"] = draw(st.sampled_from([1_000.0, 30_000.0, 600_000.0]))
            kw["mean_down_ms"] = draw(st.sampled_from([1_000.0, 10_000.0, 300_000.0]))
        elif kind == "loss_burst":
            kw["loss"] = draw(st.sampled_from([0.0, 0.5, 1.0]))
        elif kind == "solver":
            kw["mode"] = draw(st.sampled_from(["fail", "timeout"]))
            kw["budget_ms"] = draw(st.sampled_from([1, 60_000, 1_000_000]))
        else:
            kw["mode"] = draw(st.sampled_from(["bias", "frozen"]))
            kw["bias_kwh"] = draw(st.sampled_from([-30.0, 2.0, 100.0]))
        out.append(FaultSpec(**kw))
    return out


_PATH = random_scenario(7, n=4, p_edge=0.0, duration_ms=3_600_000, sigma_kw=15.0)
#: A ring of four, G0 the master with the grid port.
_SMALL = dataclasses.replace(_PATH, edges=(*_PATH.edges, dataclasses.replace(
    _PATH.edges[0], a=0, b=3)))  # fmt: skip
_EDGES = tuple((e.a, e.b) for e in _SMALL.edges)


#: Compute times that make solves and FCS starts land after faults begin or end.
_SLOW = TimingSpec(mmpc_compute=Delay(60_000.0, "uniform", 30_000.0),
                   flc_compute=Delay(100.0, "exponential", 50.0))  # fmt: skip


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(faults=fault_schedule(), seed=st.integers(0, 3), slow=st.booleans())
def test_random_fault_schedules_end_close_their_ledger_and_hide_nothing(
    faults: list[FaultSpec], seed: int, slow: bool
) -> None:
    sc = dataclasses.replace(_SMALL, faults=tuple(faults), timing=_SLOW if slow else TimingSpec())
    res = simulate(sc, seed=seed)
    assert not res.partial and res.t_ms.size == 20
    closes(res)
    for f, row in zip(faults, res.faults, strict=True):
        assert row["began"] == (f.start_ms < 3_600_000)
        assert row["response"]
    for e in res.event_log:
        assert e["kind"] in ("fault", "response", "protection", "trip", "invariant")
    # Every curtailment is a protection episode in the log.
    curtailed = np.abs(res.ledger["curtailed"]) > 1e-6
    with_event = {e["ger"] for e in res.event_log if e["kind"] == "protection"}
    assert {res.names[i] for i in np.flatnonzero(curtailed)} <= with_event
