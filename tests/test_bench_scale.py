"""benchmarks/bench_scale.py: what one run reports (a three-minute run of ten GERs), the
row of a size's repeated runs, the growth exponent and a table read back (the sizes
themselves are the benchmark's, not the suite's)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from tests.engine_helpers import bench_scale_module as _bench


def _run(wall: float, rss: float, worker_rss: float) -> dict[str, Any]:
    return {"n": 1000, "hours": 24.0, "wall_s": wall, "peak_rss_mb": rss,
            "worker_rss_mb": worker_rss, "timings_s": {}}  # fmt: skip


def test_a_size_s_row_is_its_median_run_with_the_largest_peaks_of_all() -> None:
    b = _bench()
    row = b.median_run([_run(53.1, 650.0, 120.0), _run(47.1, 700.0, 90.0),
                        _run(47.2, 640.0, 100.0)])  # fmt: skip
    assert row["wall_s"] == 47.2 and row["runs"] == 3
    assert (row["wall_min"], row["wall_max"]) == (47.1, 53.1)
    assert row["peak_rss_mb"] == 700.0 and row["worker_rss_mb"] == 120.0
    assert b.median_run([_run(2.0, 1.0, 0.0)])["wall_s"] == 2.0


def test_the_growth_exponent_is_that_of_the_wall_per_simulated_hour() -> None:
    b = _bench()
    small, big = _run(47.22, 0, 0), {**_run(581.57, 0, 0), "n": 10000}
    assert math.isclose(b.exponent(small, big), math.log10(581.57 / 47.22))
    half = {**big, "hours": 12.0, "wall_s": 581.57 / 2}  # half the day: the same rate
    assert math.isclose(b.exponent(small, half), b.exponent(small, big))


def test_the_worker_s_cpu_is_its_process_s_where_it_said_it() -> None:
    b = _bench()
    solving = {"timings_s": {b.WORKER_CPU: 18.0}}
    assert b.worker_cpu(solving) == 18.0  # an older table: its solving alone
    assert b.worker_cpu({**solving, "worker": {"worker_process_cpu_s": 22.8}}) == 22.8
    assert b.worker_cpu({"timings_s": {}, "worker": None}) == 0.0


def test_a_run_is_timed_from_run_s_call_to_its_return_the_result_built(
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    b = _bench()
    b.child(10, 0.05, 1, None, False, 0)  # 3 min of ten GERs, no worker
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("RESULT "))
    out = json.loads(line[len("RESULT "):])
    # SimulationResult.wall_s stops before the result is built; the run's wall includes it
    assert out["wall_s"] > out["engine_wall_s"] > 0
    assert out["hours"] == 0.05 and out["events"] > 0


def test_a_table_read_back_gives_the_figure_the_worker_s_cpu_in_all(tmp_path: Path) -> None:
    b = _bench()
    rows = b.rows_of([b.median_run([{**_run(47.2, 640.0, 100.0), "edges": 1500, "masters": 100,
                                     "runs": 1, "run_cpu_s": 46.0, "build_s": 0.2, "gen_s": 0.1,
                                     "process_s": 49.0, "events": 1, "messages": 1,
                                     "rss_imports_mb": 150.0, "residual_kwh": 1e-8,
                                     "timings_s": {b.WORKER_CPU: 18.0},
                                     "worker": {"worker_process_cpu_s": 22.8}}])])  # fmt: skip
    b.write_out(rows, tmp_path / "t.csv")
    back = b.table_from_csv(tmp_path / "t.csv")
    assert back[0]["wall_s"] == 47.2 and b.worker_cpu(back[0]) == 22.8
