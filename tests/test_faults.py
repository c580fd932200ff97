"""The fault specs, their file form, the invariants' checks (ger_abm.engine.faults,
ger_abm.engine.invariants)."""

from __future__ import annotations

import copy
import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ger_abm.cli import main
from ger_abm.engine import GridModel, TrackingInputs, simulate
from ger_abm.engine.faults import FaultSpec, flap_windows
from ger_abm.engine.fleet import Ledger
from ger_abm.engine.invariants import InvariantError, Invariants
from ger_abm.errors import ConfigError
from ger_abm.io.network_toml import network_from_dict, read_toml
from tests.engine_helpers import random_scenario

TEN = Path(__file__).resolve().parents[1] / "ger_abm" / "scenarios" / "ten_ger_day.toml"


def _with(*faults: dict[str, Any]) -> dict[str, Any]:
    raw = copy.deepcopy(read_toml(TEN))
    raw["run"]["duration_min"] = 30
    raw["fault"] = list(faults)
    return raw


@pytest.mark.parametrize("fault, line", [
    ({"kind": "meteor", "start_min": 1}, "fault[0].kind = 'meteor' must be one of"),
    ({"kind": "ger_offline", "ger": "DER99", "start_min": 1}, "fault[0].ger = 'DER99' must name"),
    ({"kind": "ger_offline", "ger": "DER3", "start_min": -1}, "fault[0].start_min = -1 must be"),
    ({"kind": "ger_offline", "ger": "DER3", "start_min": 5, "end_min": 5},
     "fault[0].end_min = 5 must be a finite number of minutes in (start_min = 5"),
    ({"kind": "ger_offline", "ger": "DER3", "start_min": 1, "hold_ms": 1.5},
     "fault[0].hold_ms = 1.5 must be an integer"),
    ({"kind": "ger_offline", "ger": "DER3", "start_min": 1, "hold_ms": -2},
     "fault[0].hold_ms = -2 must be an int of ms in [0, 86400000]"),
    ({"kind": "ger_offline", "ger": "DER3", "start_min": 1, "loss": 0.5},
     "fault[0].loss = 0.5 is not a known field of a ger_offline fault"),
    ({"kind": "converter", "ger": "DER3", "port": "DER9", "start_min": 1},
     "fault[0].port = 'DER9' must be 'grid' or the name of a neighbour of DER3"),
    ({"kind": "converter", "ger": "DER3", "port": "grid", "start_min": 1},
     "fault[0].port = 'grid' but DER3 has no grid port"),
    ({"kind": "converter", "ger": "DER3", "layer": "Q", "start_min": 1},
     "fault[0].layer = 'Q' must be 'R', 'F' or 'B'"),
    ({"kind": "converter", "ger": "DER3", "layer": "B", "fallback_kw": -1, "start_min": 1},
     "fault[0].fallback_kw = -1 must be a finite number in [0, 1e+06]"),
    ({"kind": "link_flap", "edge": ["DER1", "DER3"], "start_min": 1},
     "fault[0].edge = ['DER1', 'DER3'] must be a link [a, b] of the topology"),
    ({"kind": "link_flap", "edge": ["DER1", "DER2"], "mean_up_s": 0.1, "start_min": 1},
     "fault[0].mean_up_s = 0.1 must be a finite number in [1, 86400]"),
    ({"kind": "loss_burst", "edge": [0, 1], "loss": 2, "start_min": 1},
     "fault[0].loss = 2 must be a finite number in [0, 1]"),
    ({"kind": "solver", "ger": "DER1", "mode": "slow", "start_min": 1},
     "fault[0].mode = 'slow' must be one of 'fail', 'timeout'"),
    ({"kind": "solver", "ger": "DER1", "mode": "timeout", "budget_ms": 0, "start_min": 1},
     "fault[0].budget_ms = 0 must be an int of ms in [1, 86400000]"),
    ({"kind": "bad_measurement", "ger": "DER1", "mode": "bias", "bias_kwh": "a",
      "start_min": 1}, "fault[0].bias_kwh = 'a' must be a number"),
])  # fmt: skip
def test_a_bad_fault_is_one_problem_named_as_the_file_names_it(fault: dict[str, Any],
                                                               line: str) -> None:  # fmt: skip
    with pytest.raises(ConfigError) as exc:
        network_from_dict(_with(fault), "f.toml")
    assert len(exc.value.problems) == 1, exc.value.problems
    assert exc.value.problems[0].startswith(line), exc.value.problems[0]


def test_the_cli_refuses_a_bad_fault_with_one_line_and_exit_2(tmp_path: Path,
                                                              capsys: Any) -> None:  # fmt: skip
    f = tmp_path / "bad.toml"
    f.write_text(f'[case]\nextends = "{TEN}"\n\n[[fault]]\nkind = "ger_offline"\nger = "X"\n'
                 "start_min = 3\n")  # fmt: skip
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fault[0].ger = 'X' must name a GER" in err
    assert not (tmp_path / "out").exists()


def test_faults_read_from_a_file_by_names() -> None:
    sc = network_from_dict(_with(
        {"kind": "ger_offline", "ger": "DER3", "start_min": 6, "end_min": 9.5, "hold_ms": 0},
        {"kind": "converter", "ger": "DER1", "port": "DER2", "layer": "F", "fallback_kw": 7,
         "start_min": 3},
        {"kind": "link_flap", "edge": ["DER3", "DER2"], "mean_up_s": 10, "mean_down_s": 2,
         "start_min": 0, "end_min": 1},
    ), "f.toml")  # fmt: skip
    assert sc.faults == (
        FaultSpec("ger_offline", 360_000, 570_000, ger=2, hold_ms=0),
        FaultSpec("converter", 180_000, None, ger=0, layer="F", port=0, fallback_kw=7.0),
        FaultSpec("link_flap", 0, 60_000, edge=1, mean_up_ms=10_000.0, mean_down_ms=2_000.0),
    )


# No deadline: a span of 1e7 ms at 1 s means draws some 10,000 windows, which took longer
# than hypothesis's 200 ms on a loaded machine (a flaky failure, not a slow path).
@settings(deadline=None)
@given(seed=st.integers(0, 2**32 - 1), up=st.floats(1_000, 1e6), down=st.floats(1_000, 1e6),
       start=st.integers(0, 10**7), span=st.one_of(st.none(), st.integers(1, 10**7)))
def test_flap_windows_lie_in_the_fault_and_alternate(seed: int, up: float, down: float,
                                                    start: int, span: int | None) -> None:  # fmt: skip
    f = FaultSpec("link_flap", start, None if span is None else start + span, edge=0,
                  mean_up_ms=up, mean_down_ms=down)  # fmt: skip
    until = start + 5 * 10**6
    w = flap_windows(f, np.random.default_rng(seed), until)
    end = until if f.end_ms is None else min(f.end_ms, until)
    assert w and w[0][0] == start  # down first
    for (a, b), (c, _d) in itertools.pairwise(w):
        assert a < b < c  # an up time between two outages
    assert all(start <= a < b <= end for a, b in w)
    assert w == flap_windows(f, np.random.default_rng(seed), until)


# ------------------------------------------------------------------ invariants


def _inv(log: list[dict[str, Any]]) -> Invariants:
    def record(kind: str, text: str, **kw: Any) -> dict[str, Any]:
        ev = {"kind": kind, "text": text, **kw}
        log.append(ev)
        return ev

    return Invariants(("A", "B"), ("A-B",), np.array([10.0, 10.0]), np.array([40.0, 40.0]),
                      record)  # fmt: skip


def test_a_ledger_that_does_not_close_is_a_logged_violation() -> None:
    log: list[dict[str, Any]] = []
    inv = _inv(log)
    led = Ledger.zeros(np.array([20.0, 20.0]))
    inv.interval(180_000, 0, np.array([20.0, 20.0]), led, np.zeros(2), np.full(2, 80.0))
    assert inv.checks["ledger"]["violations"] == 0 and not log
    led.u_in[1] += 2e-6  # 2e-6 kWh came in and went nowhere
    inv.interval(360_000, 180_000, np.array([20.0, 20.0]), led, np.zeros(2), np.full(2, 80.0))
    assert inv.checks["ledger"]["violations"] == 1
    assert log[-1]["kind"] == "invariant" and "worst GER B" in log[-1]["text"]


def test_an_edge_past_its_capacity_and_a_buffer_out_of_bounds_are_logged() -> None:
    log: list[dict[str, Any]] = []
    inv = _inv(log)
    inv.edges(np.array([5.0]), np.array([5.0]), 0)
    assert inv.checks["edge_rating"]["violations"] == 0
    inv.edges(np.array([-5.1]), np.array([5.0]), 0)
    assert inv.checks["edge_rating"]["violations"] == 1 and "A-B" in log[-1]["text"]
    led = Ledger.zeros(np.array([20.0, 41.0]))
    inv.interval(180_000, 0, np.array([20.0, 41.0]), led, np.zeros(2), np.full(2, 80.0))
    assert inv.checks["buffer_bounds"]["violations"] == 1 and "B: E_B = 41" in log[-1]["text"]


def test_finite_parts_is_finite_of_the_parts_joined() -> None:
    """One check counted either way; a NaN or an inf in any part stops the run naming the
    GER and the value, as finite() of the joined values does (what the MMPC's plans use)."""
    inv = _inv([])
    inv.finite_parts("plan", (np.ones((2, 3)), np.zeros(3)), 0, ger=1)
    assert inv.checks["finite"] == {**inv.checks["finite"], "checked": 1, "violations": 0}
    for bad in (np.nan, np.inf, -np.inf):
        part = np.zeros(3)
        part[2] = bad
        with pytest.raises(InvariantError, match=f"plan of B at t = 5 ms is {bad}"):
            inv.finite_parts("plan", (np.ones((2, 3)), part), 5, ger=1)
    assert inv.checks["finite"]["checked"] == 4 and inv.checks["finite"]["violations"] == 3


def test_curtailment_is_a_protection_episode() -> None:
    log: list[dict[str, Any]] = []
    inv = _inv(log)
    led = Ledger.zeros(np.array([20.0, 40.0]))
    e = np.array([20.0, 40.0])
    for t in (1, 2, 3):  # B spills 0.5 kWh an interval at E_max for two intervals
        if t < 3:
            led.curtailed[1] += 0.5
        inv.interval(t * 180_000, (t - 1) * 180_000, e, led, np.zeros(2), np.full(2, 80.0))
    prot = [ev for ev in log if ev["kind"] == "protection"]
    assert len(prot) == 1 and "E_max" in prot[0]["text"]
    assert prot[0]["t_ms"] == 0 and prot[0]["end_ms"] == 360_000
    assert prot[0]["curtailed_kwh"] == 1.0


def test_a_nan_stops_the_run_at_once_naming_the_ger_the_quantity_and_the_time() -> None:
    """A tracking policy that returns NaN for G2 at its third tick."""

    calls = {"n": 0}

    def bad(inputs: TrackingInputs) -> tuple[np.ndarray, np.ndarray]:
        calls["n"] += 1
        out = np.zeros(inputs.index.size)
        if calls["n"] == 3:
            out[list(inputs.index).index(2)] = np.nan
        return out, out.copy()

    sc = random_scenario(3, n=4, tracking="bad", duration_ms=1_800_000)
    with pytest.raises(InvariantError) as exc:
        GridModel(sc, tracking={"bad": bad}).run()
    assert str(exc.value) == "P_c (the FLC's output) of G2 at t = 360000 ms is nan: the run stops"
    assert (exc.value.ger, exc.value.t_ms) == ("G2", 360_000)


def test_no_fault_changes_nothing_and_faults_are_deterministic() -> None:
    """A run without faults is bit for bit a run whose faults never begin, and the same
    seed gives the same faulted run."""
    sc = random_scenario(4, n=5, loss=0.1, duration_ms=1_800_000)
    late = dataclasses.replace(sc, faults=(
        FaultSpec("ger_offline", 3_600_000, ger=1), FaultSpec("link_flap", 3_600_000, edge=0)))  # fmt: skip
    a, b = simulate(sc), simulate(late)
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)
    on = dataclasses.replace(sc, faults=(
        FaultSpec("ger_offline", 300_000, 900_000, ger=1),
        FaultSpec("link_flap", 0, None, edge=0, mean_up_ms=60_000, mean_down_ms=20_000),
        FaultSpec("loss_burst", 0, 600_000, edge=1, loss=0.5)))  # fmt: skip
    c, d = simulate(on), simulate(on)
    for k, v in c.arrays().items():
        np.testing.assert_array_equal(v, d.arrays()[k], err_msg=k)
    assert c.event_log == d.event_log and not np.array_equal(a.e_b_kwh, c.e_b_kwh)
