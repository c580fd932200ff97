"""A network run's output files: timeseries.csv named from metadata, arrays.npz with names."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from ger_abm.engine import EdgeSpec, GerSpec, GridPortSpec, NetworkScenario, simulate
from ger_abm.studies.network_case import (
    QUANTITIES,
    csv_columns,
    npz_arrays,
    run_summary,
    write_timeseries_csv,
    write_timeseries_parquet,
)

ROOT = Path(__file__).resolve().parents[1]


def ring(n: int = 4, duration_ms: int = 1_800_000) -> NetworkScenario:
    """n GERs on a ring: as many edges as GERs (the case a shape test cannot tell apart)."""
    rng = np.random.default_rng(7)
    gers = tuple(
        GerSpec(name=f"R{i}", role="master" if i == 0 else "slave",
                e_init_kwh=float(rng.uniform(15, 35)), p_u_var_kw=rng.normal(0, 10, 96),
                grid=GridPortSpec(p_ref_kw=np.full(96, 20.0)) if i == 0 else None)
        for i in range(n)
    )  # fmt: skip
    edges = tuple(
        EdgeSpec(a=i, b=(i + 1) % n, p_ref_kw=rng.normal(0, 15, 96)) for i in range(n)
    )
    return NetworkScenario(name="ring", gers=gers, edges=edges, duration_ms=duration_ms, seed=7)


@pytest.fixture(scope="module")
def ring_run() -> tuple[NetworkScenario, object]:
    sc = ring()
    return sc, simulate(sc)


def _read(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_ring_edge_columns_are_edges(ring_run: tuple[NetworkScenario, object], tmp_path: Path) -> None:
    sc, res = ring_run
    path = tmp_path / "timeseries.csv"
    write_timeseries_csv(res, path)  # type: ignore[arg-type]
    header, data = _read(path)
    assert len(header) == len(set(header)), "duplicate columns"
    names = [g.name for g in sc.gers]
    edge_names = [f"{names[e.a]}-{names[e.b]}" for e in sc.edges]
    assert edge_names == ["R0-R1", "R1-R2", "R2-R3", "R3-R0"]
    # Every edge quantity once per edge, named by its two GERs; none named after one GER.
    for col in header:
        if ":" in col:
            q, who = col.split(":", 1)
            kind = QUANTITIES[q].per
            assert who in (edge_names if kind == "edge" else names), col
    for k, en in enumerate(edge_names):
        np.testing.assert_allclose(data[:, header.index(f"edge_kw:{en}")], res.edge_kw[:, k])  # type: ignore[attr-defined]
        np.testing.assert_allclose(
            data[:, header.index(f"edge_sched_kw:{en}")], res.edge_sched_kw[:, k]  # type: ignore[attr-defined]
        )
    for i, n in enumerate(names):
        np.testing.assert_allclose(data[:, header.index(f"e_b_end_kwh:{n}")], res.e_b_kwh[:, i])  # type: ignore[attr-defined]
        soc = (res.e_b_kwh[:, i] - 10.0) / 30.0  # type: ignore[attr-defined]
        np.testing.assert_allclose(data[:, header.index(f"soc_end:{n}")], soc)
        assert not any(c.endswith(f":{n}") and c.startswith("edge") for c in header)
    # One row per interval, start and end stated.
    assert data.shape[0] == res.t_ms.size  # type: ignore[attr-defined]
    np.testing.assert_array_equal(data[:, 0], res.t_ms / 60_000)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(data[:, 1], res.t_ms / 60_000 + 3)  # type: ignore[attr-defined]
    assert header[:2] == ["t_start_min", "t_end_min"]


def test_csv_columns_refuse_ambiguous_names() -> None:
    with pytest.raises(ValueError, match="twice"):
        csv_columns(("A-B", "C", "A", "B-C"), ((0, 1), (2, 3)))


def test_npz_names_and_units(ring_run: tuple[NetworkScenario, object], tmp_path: Path) -> None:
    _, res = ring_run
    np.savez_compressed(tmp_path / "a.npz", **npz_arrays(res))  # type: ignore[arg-type]
    arr = np.load(tmp_path / "a.npz")  # no pickle needed
    assert list(arr["ger_names"]) == ["R0", "R1", "R2", "R3"]
    assert list(arr["edge_names"]) == ["R0-R1", "R1-R2", "R2-R3", "R3-R0"]
    assert list(arr["edge_a"]) == [0, 1, 2, 3] and list(arr["edge_b"]) == [1, 2, 3, 0]
    units = json.loads(str(arr["units_json"]))
    assert units["e_b_kwh"]["unit"] == "kWh" and units["edge_kw"]["per"] == "edge"
    assert units["soc"]["unit"] == "1"
    assert arr["soc"].shape == arr["e_b_kwh"].shape
    for k in res.arrays():  # type: ignore[attr-defined]
        assert k in units, k


def test_every_column_in_the_readme(ring_run: tuple[NetworkScenario, object], tmp_path: Path) -> None:
    _, res = ring_run
    write_timeseries_csv(res, tmp_path / "t.csv")  # type: ignore[arg-type]
    header, _ = _read(tmp_path / "t.csv")
    text = (ROOT / "README.md").read_text()
    section = text.split("### timeseries.csv", 1)[1].split("\n#", 1)[0]
    documented = set(re.findall(r"^\| `([^`]+)`", section, re.M))
    quantities = {c.split(":", 1)[0] for c in header}
    assert quantities <= documented, quantities - documented
    for q in quantities - {"t_start_min", "t_end_min"}:
        unit = QUANTITIES[q].unit
        assert re.search(rf"^\| `{re.escape(q)}`[^\n]*\| {re.escape(unit)} \|", section, re.M), q


def _csv_exact(path: Path) -> pd.DataFrame:
    """The CSV read with pandas, each float parsed from its text by Python's ``float``:
    the CSV writes floats as ``repr`` (csv.writer's ``str(float)``, the shortest text that
    reads back to the same double), so this is the exact round trip; pandas' own parser is
    not promised to round correctly to the last bit."""
    header = path.read_text().split("\n", 1)[0].split(",")
    floats = {c: float for c in header if c not in ("t_start_min", "t_end_min")}
    return pd.read_csv(path, converters=floats)


def test_parquet_is_the_csv(ring_run: tuple[NetworkScenario, object], tmp_path: Path) -> None:
    """timeseries.parquet: the CSV's columns, in its order, with its values (ints exact,
    floats equal to the CSV's text read back), float64 and int64; units in the fields."""
    _, res = ring_run
    write_timeseries_csv(res, tmp_path / "t.csv")  # type: ignore[arg-type]
    write_timeseries_parquet(res, tmp_path / "t.parquet", case="ring", seed=7)  # type: ignore[arg-type]
    got = pd.read_parquet(tmp_path / "t.parquet")
    csv_df = _csv_exact(tmp_path / "t.csv")
    assert list(got.columns) == list(csv_df.columns)
    assert got.dtypes.iloc[:2].tolist() == [np.int64, np.int64]
    assert (got.dtypes.iloc[2:] == np.float64).all()
    pd.testing.assert_frame_equal(got, csv_df, check_exact=True)
    # pandas' own float parser (round_trip: pandas 2.x's default "high" misses by a few ulps).
    by_pandas = pd.read_csv(tmp_path / "t.csv", float_precision="round_trip")
    pd.testing.assert_frame_equal(got, by_pandas, rtol=1e-15, atol=0)

    schema = pq.read_schema(tmp_path / "t.parquet")
    assert schema.metadata == {b"case": b"ring", b"seed": b"7"}
    for f in schema:
        meta = {k.decode(): v.decode() for k, v in f.metadata.items()}
        q = f.name.split(":", 1)[0]
        if q in ("t_start_min", "t_end_min"):
            assert meta["unit"] == "min" and meta["per"] == "interval", f.name
            continue
        assert meta["unit"] == QUANTITIES[q].unit, f.name
        assert meta["description"] == QUANTITIES[q].description and meta["quantity"] == q
        if ":" in f.name:
            assert meta[meta["per"]] == f.name.split(":", 1)[1], f.name
    assert schema.field("edge_kw:R3-R0").metadata[b"edge"] == b"R3-R0"
    assert schema.field("soc_end:R2").metadata[b"unit"] == b"1"


def test_summary_has_partial_and_failures(ring_run: tuple[NetworkScenario, object]) -> None:
    _, res = ring_run
    s = run_summary(res)  # type: ignore[arg-type]
    assert s["partial"] is False and "stopped_at_ms" not in s
    assert s["mmpc_failure_count"] == len(s["mmpc_failures"]) == 0
    assert s["success"] is True


def test_a_models_own_columns_are_named_from_their_metadata(tmp_path: Path) -> None:
    from ger_abm.engine import GridModel
    from ger_abm.engine.recorder import COLUMNS, Column

    extra = (
        Column("abs_edge_kw", "edge", "kW", "end", "|mean power| on the edge",
               lambda _, mean: np.abs(mean["edge"])),
        Column("now_min", "interval", "min", "end", "the interval's end",
               lambda m, _: m.kernel.now_ms / 60_000),
    )  # fmt: skip
    cols = (*COLUMNS, *extra)
    res = GridModel(ring(duration_ms=540_000), columns=cols).run()
    write_timeseries_csv(res, tmp_path / "t.csv", cols)
    header, data = _read(tmp_path / "t.csv")
    assert len(header) == len(set(header))
    assert [c for c in header if c.startswith("abs_edge_kw")] == [
        "abs_edge_kw:R0-R1", "abs_edge_kw:R1-R2", "abs_edge_kw:R2-R3", "abs_edge_kw:R3-R0"]
    np.testing.assert_allclose(data[:, header.index("now_min")], data[:, 1])
    write_timeseries_parquet(res, tmp_path / "t.parquet", cols)
    got = pd.read_parquet(tmp_path / "t.parquet")
    assert list(got.columns) == header
    np.testing.assert_array_equal(got.to_numpy(dtype=float), data)
    field = pq.read_schema(tmp_path / "t.parquet").field("now_min")
    assert field.metadata[b"unit"] == b"min" and b"ger" not in field.metadata
    units = json.loads(str(npz_arrays(res, cols)["units_json"]))
    assert units["now_min"] == {"unit": "min", "per": "interval", "at": "end",
                                "description": "the interval's end"}  # fmt: skip


def test_summary_has_what_a_timing_study_reads(ring_run: tuple[NetworkScenario, object]) -> None:
    _, res = ring_run
    s = json.loads(json.dumps(run_summary(res), allow_nan=False))  # type: ignore[arg-type]
    net = s["network"]
    assert set(net["per_kind"]) >= {"pc", "plan"}
    assert {"p50", "p95", "p99", "max"} <= set(net["delay_ms"])
    # named as the edges, edge_kw and timeseries.csv name them (R3-R0, not R0-R3)
    assert list(net["delay_ms_per_link"]) == ["R0-R1", "R1-R2", "R2-R3", "R3-R0"]
    assert 0.0 <= net["fcs_exchanges"]["share_complete"] <= 1.0
    assert set(net["compensation_kwh"]) == {"asked_to_receive", "offered", "agreed"}
    assert s["plans"]["sent"] == net["per_kind"]["plan"]["sent"]
