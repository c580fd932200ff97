"""Profiles from files (ger_abm.io.profiles): CSV and Parquet, resampling to the 15-min plan
grid and to the sample period, the forecast errors on the actuals, and every validation
error as one line (exit 2) in the file's own terms."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ger_abm.cli import main
from ger_abm.engine import GridModel
from ger_abm.io.network_toml import load_network

T0 = pd.Timestamp("2016-06-01 00:00")
TOP = """
[case]
name = "files"
kind = "network"
[run]
duration_min = {duration}
horizon = 4
seed = 3
[[ger]]
name = "A"
role = "master"
grid_p_ref_kw = {grid}
{a}
[[ger]]
name = "B"
sigma_kw = 0.0
{b}
[[edge]]
a = "A"
b = "B"
{edge}
"""


def scenario(tmp: Path, *, a: str = "", b: str = "", grid: str = "5.0", edge: str = "",
             duration: int = 60, extra: str = "") -> Path:  # fmt: skip
    f = tmp / "s.toml"
    f.write_text(TOP.format(a=a, b=b, grid=grid, edge=edge, duration=duration) + extra)
    return f


def cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return code, out.getvalue(), err.getvalue()


def refused(f: Path) -> str:
    """validate and run both refuse the file: exit 2, one line, nothing written."""
    code, out, err = cli("validate", str(f))
    assert code == 2 and out == "" and len(err.splitlines()) == 1, (code, out, err)
    assert err.startswith("error: ") and "Traceback" not in err
    before = sorted(f.parent.iterdir())
    code2, _, err2 = cli("run", str(f), "--out", str(f.parent / "o"), "--no-progress")
    assert code2 == 2 and err2 == err
    assert sorted(f.parent.iterdir()) == before  # nothing written, nothing deleted
    return err


@pytest.fixture
def data(tmp_path: Path) -> Path:
    """loads.csv / loads.parquet: 15-min rows over two days from T0; fine.csv: 1-min rows;
    hourly.parquet: 1-h rows."""
    k = np.arange(192)
    df = pd.DataFrame({
        "time": pd.date_range(T0, periods=192, freq="15min"),
        "L": 20.0 + (k % 7),
        "PV": np.clip(30 * np.sin((k % 96 - 24) / 96 * 2 * np.pi), 0, None),
        "W": 1000.0 * (k % 5),
        "E": -3.0 + 0.0 * k,
    })  # fmt: skip
    df.to_csv(tmp_path / "loads.csv", index=False)
    df.to_parquet(tmp_path / "loads.parquet")
    m = np.arange(48 * 60)
    pd.DataFrame({"t_s": m * 60.0, "X": m.astype(float)}).to_csv(tmp_path / "fine.csv", index=False)
    pd.DataFrame({"time": pd.date_range(T0, periods=48, freq="1h"), "H": np.arange(48.0)}
                 ).to_parquet(tmp_path / "hourly.parquet")  # fmt: skip
    return tmp_path


def test_csv_and_parquet_give_the_same_profiles(data: Path) -> None:
    prof = '{ file = "loads.%s", column = "L" }'
    a = load_network(scenario(data, b=f"u_profile = {prof % 'csv'}"))
    (data / "s.toml").rename(data / "csv.toml")
    b = load_network(scenario(data, b=f"u_profile = {prof % 'parquet'}"))
    k = np.arange(8)  # 60 min + a horizon of 4 slots
    assert np.array_equal(a.gers[1].p_u_var_kw, 20.0 + (k % 7))
    assert np.array_equal(a.gers[1].p_u_var_kw, b.gers[1].p_u_var_kw)


def test_units_scale_and_start(data: Path) -> None:
    sc = load_network(scenario(data, b='u_profile = { file = "loads.parquet", column = "W", '
                                         'unit = "W", scale = -2, start = "2016-06-01 00:30" }'))  # fmt: skip
    k = np.arange(2, 10)
    assert np.allclose(sc.gers[1].p_u_var_kw, -2.0 * (k % 5))


def test_resampling_to_the_plan_grid(data: Path) -> None:
    """1-min rows: each slot the mean of its 15 rows; 1-h rows: held over four slots;
    resample = "1h": hourly means held."""
    sc = load_network(scenario(data, b='u_profile = { file = "fine.csv", column = "X", time = "t_s" }',
                               a='u_profile = { file = "hourly.parquet", column = "H" }'))  # fmt: skip
    k = np.arange(8)
    assert np.allclose(sc.gers[1].p_u_var_kw, 15 * k + 7.0)
    assert np.array_equal(sc.gers[0].p_u_var_kw, k // 4 * 1.0)
    sc = load_network(scenario(data, b='u_profile = { file = "fine.csv", column = "X", '
                                         'time = "t_s", resample = "1h" }'))  # fmt: skip
    assert np.allclose(sc.gers[1].p_u_var_kw, 60 * (k // 4) + 29.5)
    # a fixed step instead of a time column
    sc = load_network(scenario(data, b='u_profile = { file = "fine.csv", column = "X", step = "2min" }'))
    # 7.5 rows a slot, each the time-weighted mean: rows 0-6 whole and half of row 7, ...
    assert np.allclose(sc.gers[1].p_u_var_kw[:2], [(2 * 21 + 7) / 15, (7 + 2 * 77) / 15])
    # cyclic: an hour of rows that repeats
    pd.DataFrame({"v": [1.0, 2.0, 3.0, 4.0]}).to_csv(data / "cycle.csv", index=False)
    sc = load_network(scenario(data, duration=120, b='u_profile = { file = "cycle.csv", column = "v", '
                                                      'step = "15min", cyclic = true }'))  # fmt: skip
    assert np.array_equal(sc.gers[1].p_u_var_kw, np.tile([1.0, 2, 3, 4], 3))


def test_edge_and_grid_port_references_from_files(data: Path) -> None:
    sc = load_network(scenario(data, grid='{ file = "loads.csv", column = "E", scale = 2 }',
                               edge='p_ref_kw = { file = "loads.csv", column = "L" }'))  # fmt: skip
    assert sc.gers[0].grid is not None
    assert np.array_equal(sc.gers[0].grid.p_ref_kw, np.full(8, -6.0))
    assert np.array_equal(sc.edges[0].p_ref_kw, 20.0 + np.arange(8) % 7)


def test_actuals_from_a_file_are_the_real_time_dp(data: Path) -> None:
    """u_actual: dP at each sample is the file's actual minus the slot's forecast."""
    sc = load_network(scenario(data, b='u_profile = { file = "loads.csv", column = "L" }\n'
                                         'u_actual = { file = "fine.csv", column = "X", time = "t_s" }'))  # fmt: skip
    src = sc.gers[1].dp_source
    assert src is not None
    dp = src(np.random.SeedSequence(0), 0, 3600)  # the first hour at 1 s
    t_min = np.arange(3600) // 60
    assert np.allclose(dp, t_min - (20.0 + (t_min // 15) % 7))
    res = GridModel(sc, seed=0).run()
    assert np.allclose(res.dp_kw[:, 1], [np.mean(t_min[i * 180:(i + 1) * 180]) - (20.0 + (3 * i // 15) % 7)
                                         for i in range(20)])  # fmt: skip


def test_typed_sources_take_the_forecast_errors_seeded_per_agent(data: Path) -> None:
    """load/PV/wind sources: p_u_var is their net power less what the ports' references
    balance; the actuals add the Gaussian/Beta errors, one draw per slot from the GER's
    own child of the run's seed: the same seed, the same bits; another seed, others."""
    b = ('load_profile = { file = "loads.csv", column = "L" }\n'
         'pv_profile = { file = "loads.csv", column = "PV", rating_kw = 40.0 }')
    sc = load_network(scenario(data, b=b, edge="p_ref_kw = 4.0", duration=720))
    k = np.arange(52)
    pv = np.clip(30 * np.sin((k - 24) / 96 * 2 * np.pi), 0, None)
    # B's only port is the edge, P_ref 4 kW into A, so -4 kW into B
    assert np.allclose(sc.gers[1].p_u_var_kw, pv - (20.0 + k % 7) - 4.0)
    one = GridModel(sc, seed=11).run().dp_kw
    assert np.array_equal(one, GridModel(sc, seed=11).run().dp_kw)
    assert np.all(one[:, 0] != 0)  # A: the synthetic AR(1) variation as before
    src = sc.gers[1].dp_source
    assert src is not None
    # the run's dP of B is its source's, from B's stream of the run's seed (the engine's
    # second child of the run's seed: agent 1 of the variation streams)
    b_seq = np.random.SeedSequence(11).spawn(5)[1].spawn(2)[1]
    first_hour = src(b_seq, 0, 3600).reshape(20, 180).mean(axis=1)
    assert np.allclose(one[:20, 1], first_hour)
    assert np.array_equal(src(b_seq, 0, 3600), src(np.random.SeedSequence(11).spawn(5)[1].spawn(2)[1], 0, 3600))
    other = src(np.random.SeedSequence(12).spawn(5)[1].spawn(2)[1], 0, 3600)
    assert not np.any(other == src(b_seq, 0, 3600))  # another seed, other draws
    a_seq = np.random.SeedSequence(11).spawn(5)[1].spawn(2)[0]
    assert not np.any(src(a_seq, 0, 3600) == src(b_seq, 0, 3600))  # per agent
    err = src(np.random.SeedSequence(11), 0, 720 * 60)
    per_slot = err.reshape(48, 900)
    assert np.all(per_slot == per_slot[:, :1])  # one draw per 15-min slot, held
    night = pv[:48] == 0
    load_sd = np.std(per_slot[night, 0])  # only the load's Gaussian error at night
    assert 0.2 < load_sd < 1.5  # N(0, 3 % of ~23 kW + 1 % of 26 kW) ~ 0.95 kW
    off = load_network(scenario(data, b=b, edge="p_ref_kw = 4.0", duration=720,
                                extra="[forecast_error]\nenabled = false\n"))  # fmt: skip
    assert np.all(GridModel(off, seed=11).run().dp_kw[:, 1] == 0)


def test_scenarios_without_files_are_unchanged(data: Path) -> None:
    """Every GER without a profile file keeps its synthetic profile and has no dp_source;
    a file for one GER leaves the others' draws alone."""
    plain = load_network(scenario(data))
    mixed = load_network(scenario(data, b='u_profile = { file = "loads.csv", column = "L" }'))
    assert np.array_equal(plain.gers[0].p_u_var_kw, mixed.gers[0].p_u_var_kw)
    assert np.array_equal(plain.edges[0].p_ref_kw, mixed.edges[0].p_ref_kw)
    assert all(g.dp_source is None for g in plain.gers)


@pytest.mark.parametrize(
    ("b", "expect"),
    [
        ('u_profile = { file = "nope.csv", column = "L" }',
         "ger[1].u_profile.file = 'nope.csv' no such file"),
        ('u_profile = { file = "loads.csv", column = "Z" }',
         "ger[1].u_profile.column = 'Z' is not a column of loads.csv (columns: time, L, PV, W, E)"),
        ('u_profile = { file = "nan.parquet", column = "L" }',
         "ger[1].u_profile.column = 'L' has 1 missing or infinite value(s) (NaN) in nan.parquet, the first at row 3"),
        ('u_profile = { file = "loads.csv", column = "L", unit = "kVA" }',
         "ger[1].u_profile.unit = 'kVA' is not a known unit (known: W, kW, MW)"),
        ('u_profile = { file = "short.csv", column = "L" }',
         "ger[1].u_profile.file = 'short.csv' is too short for the run: it covers 1.5 h from its start; "
         "the run needs 2 h (duration 1 h + the MMPC horizon 4 x 15 min)"),
        ('u_profile = { file = "loads.csv", column = "L", start = "2016-06-02 23:00" }',
         "ger[1].u_profile.file = 'loads.csv' is too short for the run"),
        ('u_profile = { file = "back.csv", column = "L" }',
         "ger[1].u_profile.time = 'time' must increase from row to row in back.csv: row 2 is not after row 1"),
        ('u_profile = { file = "text.csv", column = "L" }',
         "ger[1].u_profile.column = 'L' has values in text.csv that are not numbers (row 1: 'x')"),
        ('u_profile = { file = "loads.csv", column = "L", resample = "20min" }',
         "ger[1].u_profile.resample = '20min' must be a duration that is a multiple of 15 min"),
        ('u_profile = { file = "loads.txt", column = "L" }',
         "ger[1].u_profile.file = 'loads.txt' must be a .csv or .parquet file"),
        ('u_profile = { file = "bad.parquet", column = "L" }',
         "ger[1].u_profile.file = 'bad.parquet' cannot be read as parquet"),
        ('u_profile = { file = "fine.csv", column = "X" }',
         "ger[1].u_profile.time = '<missing>' is required: fine.csv has no column 'time'"),
        ('u_profile = { column = "L" }', "ger[1].u_profile.file = '<missing>' must name a file"),
        ('u_profile = { file = "loads.csv", column = "L", colour = "red" }',
         "ger[1].u_profile.colour = 'red' is not a known profile field"),
        ('u_profile = "loads.csv"',
         "ger[1].u_profile = 'loads.csv' must be a profile table { file = ..., column = ... }"),
        ('u_actual = { file = "loads.csv", column = "L" }',
         "ger[1].u_actual = {'file': 'loads.csv', 'column': 'L'} needs a forecast"),
    ],
    ids=["missing-file", "missing-column", "nan", "unit", "too-short", "start-late", "not-monotonic",
         "text", "resample", "suffix", "unreadable", "no-time", "no-file", "unknown-key", "not-a-table",
         "actual-alone"],
)  # fmt: skip
def test_each_bad_profile_is_one_line_exit_2(data: Path, b: str, expect: str) -> None:
    df = pd.read_csv(data / "loads.csv")
    df.iloc[:6].to_csv(data / "short.csv", index=False)
    df.loc[3, "L"] = np.nan
    df.to_parquet(data / "nan.parquet")
    back = pd.read_csv(data / "loads.csv")
    back.loc[2, "time"] = back.loc[0, "time"]
    back.to_csv(data / "back.csv", index=False)
    text = pd.read_csv(data / "loads.csv").astype({"L": object})
    text.loc[1, "L"] = "x"
    text.to_csv(data / "text.csv", index=False)
    (data / "bad.parquet").write_bytes(b"not parquet at all")
    (data / "loads.txt").write_text("L\n1\n")
    err = refused(scenario(data, b=b))
    assert expect in err, err


def test_problems_of_several_profiles_are_reported_together(data: Path) -> None:
    f = scenario(data, b='u_profile = { file = "loads.csv", column = "Z" }',
                 edge='p_ref_kw = { file = "loads.csv", column = "L", unit = "GW" }')  # fmt: skip
    err = refused(f)
    assert "2 problems" in err and "ger[1].u_profile.column = 'Z'" in err
    assert "edge[0].p_ref_kw.unit = 'GW'" in err


def test_until_beyond_the_files_is_refused(data: Path) -> None:
    """``--until`` longer than the scenario's duration: the files must cover it too (the
    engine's profiles are cyclic, so a short file would silently wrap)."""
    (data / "short.csv").write_text("time,L\n" + "".join(
        f"2016-06-01 {h:02d}:{m:02d},{h + m}\n" for h in range(3) for m in (0, 15, 30, 45)))  # fmt: skip
    f = scenario(data, b='u_profile = { file = "short.csv", column = "L" }')
    assert cli("validate", str(f))[0] == 0  # 1 h + 1 h of horizon fits the 3 h
    code, out, err = cli("run", str(f), "--until", "3h", "--out", str(data / "o"))
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert ("--until = '3h': " in err and "ger[1].u_profile.file = 'short.csv' is too short for "
            "the run: it covers 3 h from its start; the run needs 4 h") in err  # fmt: skip
    assert not (data / "o").exists()
    code, _, err = cli("run", str(f), "--until", "2h", "--out", str(data / "o"), "--no-progress")
    assert code == 0, err
