"""The ten-GER day over LTE: every figure a timing study reads is in its summary."""

from __future__ import annotations

import json
from pathlib import Path

from ger_abm.cli import main


def test_feeder_lte_reports_what_a_study_reads(tmp_path: Path) -> None:
    out = tmp_path / "lte"
    assert main(["run", "feeder_lte", "--out", str(out), "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["energy_residual_kwh"] < 1e-6
    net, plans = s["network"], s["plans"]
    kinds = net["per_kind"]
    assert set(kinds) == {"pc", "offer", "accept", "plan"}
    for k in kinds.values():
        assert set(k) == {"sent", "delivered", "lost", "dropped_down", "dropped_offline",
                          "in_flight", "late"}
        assert k["sent"] == k["delivered"] + k["lost"] + k["dropped_down"] + k["in_flight"]
        assert 0 <= k["in_flight"] <= 10  # sent just before the run's end
    # The link DER4-DER5 is down for an hour: 20 exchanges x 2 directions of P_c dropped.
    assert kinds["pc"]["dropped_down"] == 40
    assert sum(k["lost"] for k in kinds.values()) > 0  # LTE's loss and the bursty links
    assert {"p50", "p95", "p99", "max"} <= set(net["delay_ms"])
    assert net["delay_ms"]["p50"] >= 25  # LTE's constant part
    assert len(net["delay_ms_per_link"]) == 14
    fcs = net["fcs_exchanges"]
    assert 0 < fcs["complete"] < fcs["taking_part"] and 0.9 < fcs["share_complete"] < 1.0
    c = net["compensation_kwh"]
    assert 0 < c["agreed"] < min(c["asked_to_receive"], c["offered"])
    # 5 links join a master to a slave (DER1: DER2, DER5, DER10; DER6: DER5, DER7), 96 plans
    assert plans["sent"] == kinds["plan"]["sent"] == 5 * 96
    assert plans["on_time"] + plans["missing_used_previous"] + plans["missing_used_own_ref"] == 480
    assert plans["missing_used_previous"] == len(plans["not_this_period"]) > 0
