"""Case 4.2 end to end: sharing lowers the RMS of dE_ref; the ledger closes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ger_abm.errors import ConfigError
from ger_abm.io.network_toml import load_network
from viz.cli import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("case42") / "out"
    rc = main(["run", str(ROOT / "ger_abm" / "scenarios" / "case_4_2.toml"), "--out", str(d)])
    assert rc == 0
    return d


def test_sharing_lowers_rms(out: Path) -> None:
    s = json.loads((out / "summary.json").read_text())
    assert s["rms_delta_e_with_kwh"] < s["rms_delta_e_without_kwh"]
    assert s["rms_ratio_with_over_without"] == pytest.approx(
        s["rms_delta_e_with_kwh"] / s["rms_delta_e_without_kwh"]
    )
    assert s["energy_residual_kwh"] < 1e-6
    assert s["with"]["intervals"] == 100 and len(s["gers"]) == 10
    for key in ("energy_residual_kwh", "kernel_events", "wall_s", "sim_ms"):
        assert key in s and key in s["with"] and key in s["without"]
    assert s["sim_ms"] == 100 * 180_000


def test_outputs(out: Path) -> None:
    names = {p.name for p in out.iterdir()}
    assert {
        "summary.json",
        "timeseries.csv",
        "timeseries_without.csv",
        "arrays.npz",
        "fig13_tracking.png",
        "fig_u_bus.png",
        "u_bus.npz",
    } <= names
    s = json.loads((out / "summary.json").read_text())
    assert 0 < s["u_bus_max_deviation_pct"] <= 5.0  # the device model is on in the file
    u = np.load(out / "u_bus.npz")
    assert u["max_v"].shape == (100 * 180, 10) and u["trace_v"].shape == (11_000, 10)
    arr = np.load(out / "arrays.npz")
    assert arr["delta_e_ref_kwh"].shape == (100, 10)
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert "delta_e_ref_kwh:DER1" in header and "mp_c_kw:DER10" in header


def test_bad_network_file(tmp_path: Path) -> None:
    text = (ROOT / "ger_abm" / "scenarios" / "case_4_2.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(
        text.replace("[0, 4], [2, 7]", "[0, 4], [0, 5], [2, 2]").replace("loss = 0.0", "loss = 1.5")
    )
    with pytest.raises(ConfigError) as info:
        load_network(bad)
    msg = str(info.value)
    assert "joins two master GERs" in msg and "no self-loop" in msg and "loss = 1.5" in msg
