"""The command line: validate on broken files, list, run with a short --until."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ger_abm.cli import main, parse_duration
from ger_abm.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
#: The numbered files; m*.toml and d*.toml (mmpc and device kinds) are tests/test_io_case_files.py's.
BAD = sorted((ROOT / "tests" / "data" / "bad").glob("[0-9]*.toml"))

# The broken files' tests (tests/data/bad/, "# expect:" on each first line) are in
# tests/test_bad_input.py.


def test_console_script_exit_code_and_one_line() -> None:
    exe = Path(sys.executable).with_name("ger-abm")
    r = subprocess.run([str(exe), "validate", str(BAD[3])], capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_validate_and_list_good(capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("case_4_1", "case_4_2", "ten_ger_day"):
        assert main(["validate", str(ROOT / "ger_abm" / "scenarios" / f"{name}.toml")]) == 0
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "case_4_2.toml" in out and "ten_ger_day.toml" in out


def test_parse_duration() -> None:
    assert parse_duration("90min") == 5_400_000
    assert parse_duration("1.5h") == 5_400_000
    assert parse_duration("2d") == 172_800_000
    with pytest.raises(ConfigError, match=re.escape("--until = '5 parsecs'")):
        parse_duration("5 parsecs")


def test_run_until_with_recording(tmp_path: Path) -> None:
    out, rrd = tmp_path / "day", tmp_path / "day.rrd"
    args = ["run", str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"), "--out", str(out),
            "--rrd", str(rrd), "--until", "45min", "--seed", "3", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["sim_ms"] == 2_700_000 and s["intervals"] == 15 and s["seed"] == 3
    assert s["energy_residual_kwh"] < 1e-6 and s["kernel_events"] > 0 and s["wall_s"] > 0
    assert rrd.stat().st_size > 0
    assert not list(tmp_path.glob(".*partial*"))


def test_run_writes_the_tables_as_parquet(tmp_path: Path) -> None:
    """Beside each timeseries CSV (with and without sharing) the same table as Parquet,
    with the run's case and seed in its schema's metadata."""
    import pandas as pd
    import pyarrow.parquet as pq

    day = ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"
    pair = tmp_path / "pair.toml"
    pair.write_text(f'[case]\nextends = "{day}"\ncompare_without = true\n')
    out = tmp_path / "pair"
    assert main(["run", str(pair), "--out", str(out), "--until", "15min", "--seed", "3",
                 "--no-progress"]) == 0  # fmt: skip
    for stem in ("timeseries", "timeseries_without"):
        csv_df = pd.read_csv(out / f"{stem}.csv", float_precision="round_trip")
        got = pd.read_parquet(out / f"{stem}.parquet")
        assert list(got.columns) == list(csv_df.columns) and len(got) == 5
        pd.testing.assert_frame_equal(got, csv_df, rtol=1e-15, atol=0)
        meta = pq.read_schema(out / f"{stem}.parquet").metadata
        assert meta == {b"case": b"ten_ger_day", b"seed": b"3"}
    assert not list(tmp_path.glob(".*partial*"))


def test_bad_until_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x"
    args = ["run", str(ROOT / "ger_abm" / "scenarios" / "case_4_2.toml"), "--out", str(out), "--until", "7min"]
    assert main(args) == 2
    assert "duration" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_figures_come_from_viz(tmp_path: Path) -> None:
    """ger_abm.cli writes the data only; the ger-abm command (viz.cli) adds the figures."""
    from viz.cli import main as viz_main

    args = ["run", str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"), "--until", "15min",
            "--no-progress", "--out"]  # fmt: skip
    assert main([*args, str(tmp_path / "plain")]) == 0
    assert viz_main([*args, str(tmp_path / "viz")]) == 0
    plain = {p.name for p in (tmp_path / "plain").iterdir()}
    drawn = {p.name for p in (tmp_path / "viz").iterdir()}
    assert "summary.json" in plain and not {n for n in plain if n.endswith(".png")}
    assert {"fig_overview.png", "fig12_topology.png"} <= drawn
    assert drawn - plain == {n for n in drawn if n.endswith(".png")}


def test_names_that_list_prints_are_accepted(capsys: pytest.CaptureFixture[str]) -> None:
    """``validate`` and ``run`` take the names ``list`` prints (shipped as package data)."""
    assert main(["list"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()[1:-1]]
    assert {"case_4_1", "case_4_2", "case_4_3", "ten_ger_day"} <= set(names)
    for name in names:
        assert main(["validate", name]) == 0, name
    assert main(["validate", "case_4_2.toml"]) == 0
    assert main(["validate", "no_such_scenario"]) == 2
    assert "no_such_scenario" in capsys.readouterr().err


def test_failed_mmpc_solve_warns_and_is_in_the_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run whose MMPC solve failed is written (exit 0) with one warning line, and its
    summary says success false and lists the failure."""
    import dataclasses
    from typing import Any

    import ger_abm.engine.model as model_mod

    real, calls = model_mod.solve_mmpc, {"n": 0}

    def flaky(problem: Any, *a: Any, **k: Any) -> Any:
        calls["n"] += 1
        res = real(problem, *a, **k)
        return dataclasses.replace(res, success=False, message="injected") if calls["n"] == 12 else res

    monkeypatch.setattr(model_mod, "solve_mmpc", flaky)
    out = tmp_path / "r"
    args = ["run", str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"), "--out", str(out),
            "--until", "30min", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: 1 MMPC solve")
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] is False and s["mmpc_failure_count"] == 1
    assert s["mmpc_failures"][0]["message"] == "injected" and s["mmpc_failures"][0]["t_ms"] == 900_000


def test_case_that_is_not_a_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('case = "device"\n')
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "case = 'device' must be a table" in err[0]


def test_mmpc_case_stops_between_solves() -> None:
    from ger_abm.studies.mmpc_case import load_mmpc_case, run_mmpc_case

    config = load_mmpc_case(ROOT / "ger_abm" / "scenarios" / "case_4_1.toml")
    asked: list[int] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 2

    runs = run_mmpc_case(config, should_stop=stop)
    assert [(r.index, r.method) for r in runs] == [(1, config.methods[0]), (2, config.methods[0])]


def test_solve_workers_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--solve-workers 1 on the ten-GER day (a worker it would not start by itself): the
    same tables and summary as 0, but the wall times; a value not offered exits 2."""
    day = str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml")
    outs = {}
    for w in ("0", "1"):
        outs[w] = tmp_path / f"w{w}"
        assert main(["run", day, "--out", str(outs[w]), "--until", "2h", "--no-progress",
                     "--solve-workers", w]) == 0  # fmt: skip
    assert (outs["0"] / "timeseries.csv").read_bytes() == (outs["1"] / "timeseries.csv").read_bytes()

    def plain(path: Path) -> dict[str, object]:
        s = json.loads((path / "summary.json").read_text())
        return {k: v for k, v in s.items() if "wall" not in k and k != "timings_s"}

    s1 = json.loads((outs["1"] / "summary.json").read_text())
    assert plain(outs["0"]) == plain(outs["1"])
    assert "mmpc worker (cpu, beside the run)" in s1["timings_s"]
    with pytest.raises(SystemExit) as exc:
        main(["run", day, "--solve-workers", "2"])
    assert exc.value.code == 2 and "--solve-workers" in capsys.readouterr().err
