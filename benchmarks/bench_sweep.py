"""Benchmark of sweeps: a study's tasks on a Dask LocalCluster against the same tasks one
after the other in this process, and the scheduler's cost per task.

Prints, in one run on this machine:
* the tasks (points x seeds, ``--seeds`` overrides the study's count) run one after the
  other in this process through :func:`ger_abm.sweep.task.run_task` (what a worker runs):
  wall time and tasks per minute;
* the same tasks through :func:`ger_abm.sweep.runner.run_sweep` on a LocalCluster of
  ``--workers`` processes (cluster start-up included, and separately): tasks per minute and
  the ratio to the sequential run;
* the scheduler's overhead per task: (workers x sweep wall - the tasks' own wall times) /
  tasks, and the round trip of an empty task (submit to result, median of 200).

Usage: python benchmarks/bench_sweep.py [STUDY] [--seeds 2] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _noop(x: int) -> int:
    return x


def main() -> None:
    from ger_abm.sweep import load_study
    from ger_abm.sweep.runner import local_cluster, run_sweep
    from ger_abm.sweep.store import SweepDir
    from ger_abm.sweep.task import run_task

    ap = argparse.ArgumentParser()
    ap.add_argument("study", nargs="?", default=str(ROOT / "scenarios/studies/latency.toml"))
    ap.add_argument("--seeds", type=int, default=2, help="seeds a point (0 = the study's)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    study = load_study(args.study)
    if args.seeds:
        study = dataclasses.replace(study, seeds=tuple(range(args.seeds)))
    tasks = study.tasks()
    print(f"study {study.name}: {len(study.points)} points x {len(study.seeds)} seeds = "
          f"{len(tasks)} tasks; {args.workers} workers; {os.cpu_count()} cores")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        sdir = SweepDir(Path(tmp) / "sweep")
        sdir.prepare(study, resume=False, force=False)
        t0 = time.perf_counter()
        own = []
        for t in tasks:
            r = run_task(study.points[t.point].raw, str(sdir.point_file(t.point)), t.seed)
            own.append(r["task_wall_s"])
        seq = time.perf_counter() - t0
        print(f"one after the other, in this process: {seq:.1f} s, "
              f"{60 * len(tasks) / seq:.1f} tasks/min (median task {statistics.median(own):.2f} s)")

        rep = run_sweep(study, sdir, n_workers=args.workers)
        assert not rep.failed and len(rep.done) == len(tasks), rep.failed
        table = sdir.read_table()
        task_s = sum(table["task_wall_s"].to_pylist())
        print(f"LocalCluster ({rep.workers} workers, start-up included): {rep.wall_s:.1f} s, "
              f"{60 * len(tasks) / rep.wall_s:.1f} tasks/min; ratio to one after the other "
              f"{seq / rep.wall_s:.2f} (ideal {args.workers})")  # fmt: skip
        run_s = rep.wall_s - rep.startup_s - rep.shutdown_s
        print(f"  of which the cluster's start {rep.startup_s:.1f} s and shut-down "
              f"{rep.shutdown_s:.1f} s; running the tasks {run_s:.1f} s: "
              f"{60 * len(tasks) / run_s:.1f} tasks/min, ratio {seq / run_s:.2f}")  # fmt: skip
        over = (rep.workers * run_s - task_s) / len(tasks)
        print(f"  overhead per task (start and shut-down left out): {over * 1000:.0f} ms "
              f"(workers x {run_s:.1f} s - the tasks' own {task_s:.1f} s; the first task of "
              "each worker imports the engine)")  # fmt: skip

    from dask.distributed import Client

    t0 = time.perf_counter()
    cluster = local_cluster(args.workers)
    client = Client(cluster)
    start = time.perf_counter() - t0
    try:
        client.submit(_noop, -1, pure=False).result()  # warm
        trips = []
        for i in range(200):
            t1 = time.perf_counter()
            client.submit(_noop, i, pure=False).result()
            trips.append(time.perf_counter() - t1)
        t1 = time.perf_counter()
        futs = [client.submit(_noop, i, pure=False) for i in range(1000)]
        client.gather(futs)
        burst = (time.perf_counter() - t1) / 1000
    finally:
        client.close()
        cluster.close()
    print(f"scheduler: LocalCluster start-up {start:.2f} s; an empty task's round trip "
          f"{statistics.median(trips) * 1000:.2f} ms (median of 200); 1,000 empty tasks at "
          f"once {burst * 1000:.2f} ms each")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
