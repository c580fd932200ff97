"""Sweeps: the study file, its validation, the Dask runs, the dataset, resume, a killed
worker, an external scheduler."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ger_abm.cli import main
from ger_abm.sweep import load_study
from ger_abm.sweep.runner import run_sweep
from ger_abm.sweep.store import SweepDir, aggregate, t_quantile
from ger_abm.sweep.study import combinations, set_path
from ger_abm.sweep.task import comparable, flatten, is_wall_field

SMALL = """
[study]
name = "small"
title = "latency, small"
base = "ten_ger_day"
seeds = {seeds}
metrics = ["rms_delta_e_kwh", "network.fcs_exchanges.share_complete"]
[set]
"run.duration_min" = {minutes}
[grid]
"edge_defaults.latency_ms" = {latencies}
[[figure]]
x = "edge_defaults.latency_ms"
y = "rms_delta_e_kwh"
"""


def write_study(tmp: Path, seeds: int = 2, minutes: int = 30, latencies: str = "[0, 500]",
                extra: str = "") -> Path:  # fmt: skip
    path = tmp / "study.toml"
    path.write_text(SMALL.format(seeds=seeds, minutes=minutes, latencies=latencies) + extra)
    return path


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


# ------------------------------------------------------------------ the study file


def test_grid_cross_and_zip() -> None:
    grid = {"a.x": [1, 2], "b.y": ["p", "q"]}
    assert combinations(grid, "cross") == [
        {"a.x": 1, "b.y": "p"}, {"a.x": 1, "b.y": "q"},
        {"a.x": 2, "b.y": "p"}, {"a.x": 2, "b.y": "q"},
    ]  # fmt: skip
    assert combinations(grid, "zip") == [{"a.x": 1, "b.y": "p"}, {"a.x": 2, "b.y": "q"}]


def test_set_path_tables_gers_and_edges() -> None:
    raw = {"ger": [{"name": "DER1"}, {"name": "DER2"}], "edge": [{"a": "DER1", "b": "DER2"}]}
    set_path(raw, "timing.mmpc_compute_ms", 2000)  # a missing table is created
    set_path(raw, "ger[DER2].clock_offset_ms", 50)
    set_path(raw, "ger[0].sigma_kw", 3.0)
    set_path(raw, "edge[0].link.loss", 0.1)
    assert raw["timing"] == {"mmpc_compute_ms": 2000}
    assert raw["ger"][1]["clock_offset_ms"] == 50 and raw["ger"][0]["sigma_kw"] == 3.0
    assert raw["edge"][0]["link"] == {"loss": 0.1}
    for bad in ("ger[DER9].sigma_kw", "edge[3].loss", "ger[DER1]", "nope[0].x"):
        with pytest.raises(ValueError):
            set_path(raw, bad, 1)


def test_study_validates_every_point_in_its_own_terms(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    path = write_study(tmp_path, latencies="[0, -5, 10]")
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert 'grid."edge_defaults.latency_ms"[1] = -5 (point 1)' in err, err
    assert "latency_ms" in err and "-5" in err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


@pytest.mark.parametrize(("edit", "needle"), [
    (("seeds = 2", "seeds = 0"), "study.seeds = 0"),
    (('base = "ten_ger_day"', 'base = "nowhere"'), "study.base = 'nowhere'"),
    (('"edge_defaults.latency_ms" =', '"edge_defaults..latency_ms" ='), 'grid."edge_defaults..latency_ms"'),
    (('x = "edge_defaults.latency_ms"', 'x = "run.seed"'), "figure[0].x = 'run.seed'"),
    (('y = "rms_delta_e_kwh"', 'y = "events"'), "figure[0].y = 'events' must be one of study.metrics"),
    (("[set]", "[set]\n\"ger[DER99].sigma_kw\" = 1.0"), 'set."ger[DER99].sigma_kw"'),
    (("[set]", "[sett]"), "sett"),
    (('[0, 500]\n[[figure]]\nx = "edge_defaults.latency_ms"',
      '[0, 500]\n"case.title" = ["a", "b"]\n[[figure]]\nx = "case.title"'),
     "figure[0].x = 'case.title' must be a parameter whose values are numbers"),
])  # fmt: skip
def test_bad_study_fields_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       edit: tuple[str, str], needle: str) -> None:  # fmt: skip
    path = write_study(tmp_path)
    path.write_text(path.read_text().replace(*edit))
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert needle in err, err


def test_bad_sweep_options_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_study(tmp_path)
    out = str(tmp_path / "out")
    assert "--workers = 0" in one_line_error(capsys, ["sweep", str(path), "--out", out, "--workers", "0"])
    assert "--scheduler" in one_line_error(capsys, ["sweep", str(path), "--out", out, "--scheduler", "nope"])
    assert "no sweep to resume" in one_line_error(capsys, ["sweep", str(path), "--out", out, "--resume"])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(mine), "--force"])
    assert "not written by ger-abm" in err
    assert (mine / "notes.txt").read_text() == "mine"  # nothing of the user's deleted


def test_flatten_and_wall_fields() -> None:
    data = {"a": {"b": 1, "c": [1, 2.5, None]}, "d": [{"x": 1}], "wall_s": 3.0,
            "with": {"wall_s": 1.0, "timings_s": {"mmpc": 2.0}}, "e": {}}  # fmt: skip
    flat = flatten(data)
    assert flat == {"a.b": 1, "a.c": [1.0, 2.5, None], "d.0.x": 1, "wall_s": 3.0,
                    "with.wall_s": 1.0, "with.timings_s.mmpc": 2.0}  # fmt: skip
    assert flatten({"empty": []}) == {"empty": None}
    long = [{"x": i} for i in range(33)]  # more tables than MAX_LISTED: JSON text
    assert flatten({"long": long}) == {"long": json.dumps(long)}
    # An MMPC case's sub-case solves by position, so their fields can be metrics and the
    # solve times inside them are left out of comparisons.
    mm = flatten({"subcases": [{"subcase": 1, "uc": [0.1], "solve_time_s": 0.02}]})
    assert mm == {"subcases.0.subcase": 1, "subcases.0.uc": [0.1], "subcases.0.solve_time_s": 0.02}
    assert is_wall_field("subcases.0.solve_time_s")
    assert is_wall_field("wall_s") and is_wall_field("with.timings_s.mmpc")
    assert not is_wall_field("network.delay_ms.p50")
    assert set(comparable(data)) == {"a.b", "a.c", "d.0.x"}
    # A run's events and faults vary in number and fields: JSON text, not ragged columns.
    events = [{"t_ms": 0, "kind": "fault"}, {"t_ms": 5, "kind": "protection", "kwh": 1.0}]
    assert flatten({"events": events, "faults": events[:1]}) == {
        "events": json.dumps(events), "faults": json.dumps(events[:1])}  # fmt: skip


def test_t_quantile() -> None:
    assert abs(t_quantile(10) - 2.2622) < 1e-4  # 9 degrees of freedom
    assert t_quantile(1) != t_quantile(1)  # nan


# ------------------------------------------------------------------ runs


def _rows(sdir: Path) -> list[dict[str, object]]:
    import pandas as pd

    return pd.read_parquet(sdir / "results.parquet").to_dict("records")


def test_sweep_end_to_end_and_tasks_equal_plain_runs(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """Four tasks on a LocalCluster: the dataset, the table, the figure; the first and the
    last point's rows equal ``ger-abm run`` of the point's scenario file, bit for bit."""
    from viz.cli import main as viz_main

    path = write_study(tmp_path)
    out = tmp_path / "out"
    assert viz_main(["sweep", str(path), "--out", str(out), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "4 tasks run, 0 finished before, 0 failed" in text
    for name in ("results.parquet", "summary.md", "summary.csv", "figure_0.png", "study.toml",
                 "points/p000.toml", "points/p001.toml"):  # fmt: skip
        assert (out / name).is_file(), name
    rows = _rows(out)
    assert [(r["point"], r["seed"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert [r["edge_defaults.latency_ms"] for r in rows] == [0, 0, 500, 500]
    assert all(r["ger_abm_version"] for r in rows)
    # The latency is felt: with 500 ms one way the delays are longer.
    assert rows[2]["network.delay_ms.p50"] > rows[0]["network.delay_ms.p50"] + 400
    for point, seed in ((0, 1), (1, 0)):
        run_out = tmp_path / f"run{point}"
        assert main(["run", str(out / f"points/p{point:03d}.toml"), "--seed", str(seed),
                     "--out", str(run_out)]) == 0  # fmt: skip
        plain = comparable(json.loads((run_out / "summary.json").read_text()))
        row = next(r for r in rows if r["point"] == point and r["seed"] == seed)
        for key, value in plain.items():
            got = row[key]
            got = list(got) if hasattr(got, "tolist") else got
            assert got == value, (key, got, value)
    # --summary reads the folder and runs nothing.
    assert main(["sweep", str(path), "--out", str(out), "--summary"]) == 0
    summary = capsys.readouterr().out
    assert "| 500 | 2 |" in summary and "4 of 4 tasks finished" in summary
    # A second run without --resume or --force refuses; with --resume there is nothing left.
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    assert main(["sweep", str(path), "--out", str(out), "--resume"]) == 0
    assert "0 tasks run, 4 finished before" in capsys.readouterr().out


def test_aggregate_over_seeds(tmp_path: Path) -> None:
    """Mean and CI from the rows, against numpy and scipy by hand."""
    import numpy as np
    import pyarrow as pa

    study = load_study(write_study(tmp_path, seeds=3))
    vals = [1.0, 2.0, 4.0]
    table = pa.Table.from_pylist([{"point": p, "seed": s, "rms_delta_e_kwh": v + p}
                                  for p in (0, 1) for s, v in enumerate(vals)])  # fmt: skip
    agg = aggregate(study, table, ("rms_delta_e_kwh",))
    x = np.array(vals)
    half = t_quantile(3) * x.std(ddof=1) / np.sqrt(3)
    assert agg[0]["rms_delta_e_kwh:mean"] == pytest.approx(x.mean())
    assert agg[1]["rms_delta_e_kwh:mean"] == pytest.approx(x.mean() + 1)
    assert agg[0]["rms_delta_e_kwh:ci95"] == pytest.approx(half)
    assert agg[0]["seeds"] == 3


def test_killed_worker_and_resume(tmp_path: Path) -> None:
    """Twelve tasks on two workers; one worker process is killed while it runs a task,
    and the sweep is stopped once five rows are in.  Every task is then a row or a
    failure, none twice; --resume runs the rest and leaves the finished files alone.
    (With eight tasks, the three left after the fifth row could all complete within one
    of the runner's half-second waits, and the sweep end before it was stopped: seen
    once in CI on a loaded machine.)"""
    study = load_study(write_study(tmp_path, seeds=6, minutes=240, latencies="[0, 200]"))
    sdir = SweepDir(tmp_path / "out")
    sdir.prepare(study, resume=False, force=False)
    killed: list[int] = []

    def killer(client: object) -> None:
        def run() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                busy = {w: k for w, k in client.processing().items() if k}  # type: ignore[attr-defined]
                if busy and len(sdir.finished()) >= 1:
                    pids = client.run(os.getpid)  # type: ignore[attr-defined]
                    addr = next(iter(busy))
                    time.sleep(0.3)  # well inside the task (a task takes ~1 s)
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.append(pids[addr])
                    return
                time.sleep(0.05)

        threading.Thread(target=run, daemon=True).start()

    def stop() -> bool:
        return len(sdir.finished()) >= 5

    first = run_sweep(study, sdir, n_workers=2, should_stop=stop, on_client=killer)
    assert killed, "no worker was killed"
    assert first.stopped
    keys = {t.key for t in study.tasks()}
    rows, failed = sdir.finished(), {f["task"] for f in sdir.failures()}
    assert rows <= keys and failed <= keys and not rows & failed
    assert len(first.done) == len(set(first.done)) and set(first.done) == rows
    assert 5 <= len(rows) < 12
    stamps = {k: (sdir.tasks / f"{k}.parquet").stat().st_mtime_ns for k in rows}
    study2 = load_study(study.source)
    sdir2 = SweepDir(sdir.root)
    sdir2.prepare(study2, resume=True, force=False)
    second = run_sweep(study2, sdir2, n_workers=2)
    assert set(second.skipped) == rows
    assert set(second.done) | rows == keys and not set(second.done) & rows
    assert {k: (sdir.tasks / f"{k}.parquet").stat().st_mtime_ns for k in rows} == stamps
    table = sdir2.write_results()
    pairs = list(zip(table["point"].to_pylist(), table["seed"].to_pylist(), strict=True))
    assert len(pairs) == len(set(pairs)) == 12
    assert not sdir2.failures()


def _dask(*args: str) -> list[str]:
    return [sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]]


def test_external_scheduler_gives_the_same_table(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """``--scheduler`` pointed at a ``dask scheduler`` and two ``dask worker`` processes
    started here gives the table the LocalCluster gives."""
    path = write_study(tmp_path, seeds=2, latencies="[0, 300]")
    local, remote = tmp_path / "local", tmp_path / "remote"
    assert main(["sweep", str(path), "--out", str(local), "--workers", "2"]) == 0
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), *sys.path])}
    procs = [subprocess.Popen(_dask("scheduler", "--port", "0", "--dashboard-address", ":0",
                                    "--scheduler-file", str(sched_file)), env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen(_dask("worker", address, "--nthreads", "1",
                                                "--nworkers", "1", "--no-dashboard"), env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))  # fmt: skip
        from dask.distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        assert main(["sweep", str(path), "--out", str(remote), "--scheduler", address]) == 0
        assert "on 2 workers" in capsys.readouterr().out
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()

    def table(root: Path) -> list[dict[str, object]]:
        return [{k: (list(v) if hasattr(v, "tolist") else v) for k, v in r.items()
                 if not is_wall_field(k) and k not in ("worker", "task_wall_s")}
                for r in _rows(root)]  # fmt: skip

    assert table(local) == table(remote)
    shutil.rmtree(local)


def test_ctrl_c_to_the_process_group_keeps_the_finished_rows(tmp_path: Path) -> None:
    """SIGINT to the sweep's whole process group (what Ctrl-C in a terminal does) once rows
    exist: exit 130, the rows kept, no task reported failed (the workers ignore SIGINT;
    the runs in progress are cancelled); --resume then runs the rest."""
    path = write_study(tmp_path, seeds=6, minutes=240, latencies="[0, 200]")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "ger_abm.cli", "sweep", str(path), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((out / "tasks").glob("*.parquet"))) >= 2:
                break
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "--resume runs the rest" in err
    sdir = SweepDir(out)
    kept = sdir.finished()
    assert 2 <= len(kept) < 12 and not sdir.failures()
    assert main(["sweep", str(path), "--out", str(out), "--resume"]) == 0
    assert len(sdir.finished()) == 12 and kept <= sdir.finished()


def test_no_scheduler_there_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_study(tmp_path)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 1  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --scheduler tcp://127.0.0.1:9:") and "\n" not in err, err


def test_rows_whose_types_differ_between_tasks_still_make_one_table() -> None:
    """An empty list in one task and a list of tables in another (plans.not_this_period),
    an int in one and a float in another, a number in one and text in another: one table,
    every row kept (the concat failed before on the first)."""
    import pyarrow as pa

    from ger_abm.sweep.store import concat_rows

    a = flatten({"plans": {"not_this_period": []}, "x": 1, "y": 1.5})
    b = flatten({"plans": {"not_this_period": [{"slave": "DER2"}]}, "x": 2.5, "y": "n/a"})
    table = concat_rows([pa.Table.from_pylist([a]), pa.Table.from_pylist([b])])
    assert table.num_rows == 2
    assert table["plans.not_this_period.0.slave"].to_pylist() == [None, "DER2"]
    assert table["x"].to_pylist() == [1.0, 2.5]
    assert table["y"].to_pylist() == ["1.5", '"n/a"']


def test_named_subcases_flatten_by_name() -> None:
    data = {"subcases": [{"name": "sub1", "u": 1.0}, {"name": "sub2", "u": 2.0}],
            "runs": [{"subcase": 1}, {"subcase": 2}]}  # fmt: skip
    flat = flatten(data)
    assert flat["subcases.sub1.u"] == 1.0 and flat["subcases.sub2.u"] == 2.0
    assert flat["subcases"] == '["sub1", "sub2"]'
    assert flat["runs.1.subcase"] == 2


@pytest.mark.parametrize(("edit", "needle"), [
    (('x = "edge_defaults.latency_ms"', 'x = ["a"]'), "figure[0].x = ['a']"),
    (("seeds = 2", "seeds = 1000000000000000"), "study.seeds = 1000000000000000 must be a count in"),
    (("[grid]", "[grid]\n\"run.seed\" = [" + ", ".join(map(str, range(60_000))) + "]"),
     "is more than 100,000 tasks"),
    (("[grid]", "[grid]\n\"ger[0].sigma_kw\" = [1.0]\n\"ger[DER1].sigma_kw\" = [5.0]"),
     'grid."ger[DER1].sigma_kw" = \'ger[DER1].sigma_kw\' names the same field as grid."ger[0].sigma_kw"'),
    (("[set]", "[set]\n\"edge_defaults.jitter_ms\" = 3.0\n\"edge_defaults\" = { latency_ms = 1 }"),
     'set."edge_defaults" = \'edge_defaults\' names the same field as set."edge_defaults.jitter_ms"'),
    (('"run.duration_min" = 30\n[grid]', '"run.duration_min" = 30\n"edge_defaults.jitter_ms" = 3.0\n'
      '[grid]\n"edge_defaults" = [{ latency_ms = 1 }]'),
     'grid."edge_defaults" = \'edge_defaults\' names the same field as set."edge_defaults.jitter_ms"'),
    (("[grid]", "[grid]\n\"ger[0].sigma_kw\" = [1.0]\n\"ger[1].sigma_kw\" = [-5.0]"),
     'grid."ger[1].sigma_kw"[0] = -5.0 (point 0): ger[1].sigma_kw = -5.0'),
    (('y = "rms_delta_e_kwh"', 'y = "rms_delta_e_kwh"\nreference = "nope"'),
     "figure[0].reference = 'nope' must be one of study.metrics"),
    (('y = "rms_delta_e_kwh"', 'y = "rms_delta_e_kwh"\n[[figure]]\nx = "edge_defaults.latency_ms"\n'
      'y = "rms_delta_e_kwh"\nfile = "figure_0.png"'), "figure[1].file = 'figure_0.png' is another"),
    (("[set]", '[set]\n"case.extends" = "case_4_2.toml"'), 'set."case.extends"'),
    (("[grid]", '[grid]\n"ger[0].clock_drift_ppm" = [-10.0, 10.0]'), ""),
])  # fmt: skip
def test_more_bad_studies_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       edit: tuple[str, str], needle: str) -> None:  # fmt: skip
    """Found by a review: each of these was a traceback, a silent mislabelling or a
    problem named under the wrong field."""
    path = write_study(tmp_path)
    text = path.read_text().replace(*edit)
    if not needle:  # log_x = true with negative values on x
        text = text.replace('x = "edge_defaults.latency_ms"', 'x = "ger[0].clock_drift_ppm"\nlog_x = true')
        needle = "figure[0].log_x = True cannot be true: ger[0].clock_drift_ppm has negative values"
    path.write_text(text)
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert needle in err, err


def test_a_device_study_runs_one_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "dev.toml"
    path.write_text('[study]\nbase = "case_4_3"\nseeds = 3\n[grid]\n"device.detect_ms" = [5, 10]\n')
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert "study.seeds = 3 must be 1 for a device case" in err, err


def test_the_folder_is_readable_locked_and_versioned(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """Files follow the umask (they were 0600); a second sweep on a folder in use is
    refused; --resume refuses a folder of another ger-abm version; a grid list with a float
    makes every task's parameter column a float (a dataset read file by file needs one
    type); read_rows reads the rows while a sweep runs."""
    from ger_abm.sweep.store import LOCK, read_rows

    path = write_study(tmp_path, seeds=1)
    path.write_text(path.read_text().replace('"edge_defaults.latency_ms" = [0, 500]',
                                             '"edge_defaults.loss" = [0, 0.5]')
                    .replace('x = "edge_defaults.latency_ms"', 'x = "edge_defaults.loss"'))
    out = tmp_path / "out"
    old = os.umask(0o022)
    try:
        assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    for f in (out / "results.parquet", out / "summary.md", out / "points/p000.toml",
              next((out / "tasks").glob("*.parquet"))):  # fmt: skip
        assert f.stat().st_mode & 0o777 == 0o644, f
    import pyarrow.parquet as pq

    kinds = {str(pq.read_schema(f).field("edge_defaults.loss").type)
             for f in (out / "tasks").glob("*.parquet")}  # fmt: skip
    assert kinds == {"double"}
    assert read_rows(out).num_rows == 2
    (out / LOCK).write_text(f"{os.getpid()}\n")  # as if a sweep held it
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(out), "--resume"])
    assert "is in use by another sweep" in err
    (out / LOCK).write_text("999999999\n")  # a process that is gone: taken over
    assert main(["sweep", str(path), "--out", str(out), "--resume"]) == 0
    assert not (out / LOCK).exists()
    meta = json.loads((out / ".ger-abm-sweep").read_text())
    (out / ".ger-abm-sweep").write_text(json.dumps({**meta, "version": "0.0.1"}))
    err = one_line_error(capsys, ["sweep", str(path), "--out", str(out), "--resume"])
    assert "holds a sweep of ger-abm 0.0.1" in err


def test_aggregate_without_metrics_leaves_out_parameters_and_counts_bools(tmp_path: Path) -> None:
    import pyarrow as pa

    study = load_study(write_study(tmp_path, seeds=2))
    study.metrics = ()
    table = pa.Table.from_pylist([
        {"point": p, "seed": s, "edge_defaults.latency_ms": [0, 500][p], "task_wall_s": 1.0,
         "wall_s": 0.5, "success": s == 0, "x": 1.0 + s}
        for p in (0, 1) for s in (0, 1)])  # fmt: skip
    agg = aggregate(study, table)
    keys = {k.split(":")[0] for k in agg[0] if ":" in k}
    assert keys == {"success", "x"}  # not the parameter, not the wall times
    assert agg[0]["success:mean"] == 0.5


def test_a_later_key_may_set_a_field_inside_an_earlier_table(tmp_path: Path) -> None:
    """[set] replaces a table, then the grid varies a field in it (the loss and deadlines
    studies do this): allowed, and the point has both."""
    path = write_study(tmp_path)
    path.write_text(path.read_text().replace(
        "[set]", '[set]\n"edge_defaults" = { p_rn_kw = 150.0, alpha = 0.2 }'))
    study = load_study(path)
    ed = study.points[1].raw["edge_defaults"]
    assert ed == {"p_rn_kw": 150.0, "alpha": 0.2, "latency_ms": 500}

