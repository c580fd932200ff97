"""Case 4.3 end to end through the CLI: summary keys, figures, 1 ms CSVs."""

from __future__ import annotations

import json
from pathlib import Path

from ger_abm.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_case_4_3(tmp_path: Path) -> None:
    out = tmp_path / "c43"
    assert main(["run", str(ROOT / "scenarios" / "case_4_3.toml"), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["u_bus_max_deviation_pct"] <= 5.0 and s["u_bus_settling_ms"] <= 100
    assert s["energy_residual_kwh"] <= 1e-6
    assert [x["name"] for x in s["subcases"]] == ["sub1", "sub2", "fault_c4", "fault_c1"]
    for sub in s["subcases"]:
        assert {"u_bus_max_deviation_pct", "u_bus_settling_ms", "events"} <= set(sub)
    names = {p.name for p in out.iterdir()}
    assert {"fig14_subcase1.png", "fig_sub2.png", "fig_fault_c4.png", "sub1_1ms.csv"} <= names
    rows = (out / "sub1_1ms.csv").read_text().splitlines()
    assert len(rows) == 3002  # header + 0..3000 ms
