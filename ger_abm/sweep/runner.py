"""Run a study's tasks on Dask distributed: one task per (point, seed).

Why Dask distributed and not a pool of our own: its scheduler reschedules the task of a
worker that dies (a killed process, an out-of-memory node) on another worker, and gives up
with ``KilledWorker`` after ``distributed.scheduler.allowed-failures`` deaths; the same code
runs on an embedded ``LocalCluster`` (processes, one thread each: a run is single-threaded
numpy and SimPy) or on any existing cluster (``dask scheduler`` + ``dask worker``, or
dask-jobqueue / dask-kubernetes on HPC and clouds).  A task costs its scheduler ~2-3 ms,
which a run of seconds does not feel.

Each task's row is written the moment it finishes (:class:`~ger_abm.sweep.store.SweepDir`);
a task that raises, or whose workers kept dying, is written to ``failed/`` with its error;
every task ends in one or the other, exactly once.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ger_abm.errors import GerAbmError
from ger_abm.sweep.store import SweepDir
from ger_abm.sweep.study import Study, Task


class SweepError(GerAbmError):
    """The cluster could not be started or reached (exit 1, one line)."""


@dataclass
class SweepReport:
    """What a sweep did: tasks finished now, skipped (finished before), failed."""

    total: int
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    stopped: bool = False
    wall_s: float = 0.0
    startup_s: float = 0.0  # the cluster's start (or the connection to it)
    shutdown_s: float = 0.0
    workers: int = 0
    scheduler: str = ""


class ProgressBar:
    """Tasks done of the total, failures, elapsed and ETA, on one stderr line."""

    def __init__(self, total: int, skipped: int, enabled: bool) -> None:
        self.total, self.skipped, self.enabled = total, skipped, enabled
        self.t0 = time.perf_counter()

    def __call__(self, done: int, failed: int) -> None:
        if not self.enabled:
            return
        finished = self.skipped + done + failed
        frac = finished / self.total if self.total else 1.0
        wall = time.perf_counter() - self.t0
        ran = done + failed
        eta_s = _clock(wall / ran * (self.total - finished)) if ran else "-"
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] {finished}/{self.total} tasks"
                         + (f" ({self.skipped} before)" if self.skipped else "")
                         + (f", {failed} failed" if failed else "")
                         + f", {_clock(wall)} elapsed, ETA {eta_s}  ")  # fmt: skip
        if finished >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _clock(s: float) -> str:
    s = round(s)
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def local_cluster(n_workers: int | None = None) -> Any:
    """An embedded LocalCluster: ``n_workers`` processes (default: the machine's cores),
    one thread each, quiet logs; its HTTP server (the dashboard, if bokeh is installed)
    on a free port, so that sweeps side by side do not collide on 8787."""
    from dask.distributed import LocalCluster

    n = n_workers or os.cpu_count() or 1
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=logging.CRITICAL)  # fmt: skip


def run_sweep(
    study: Study,
    sdir: SweepDir,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: bool = False,
    should_stop: Callable[[], bool] | None = None,
    on_client: Callable[[Any], None] | None = None,
) -> SweepReport:
    """Run every task of ``study`` not yet in ``sdir`` (the folder is prepared).

    Args:
        scheduler: an existing Dask scheduler's address (``tcp://host:8786``); None starts
            an embedded LocalCluster of ``n_workers`` processes.
        progress: a progress bar over tasks on stderr.
        should_stop: asked twice a second; True stops submitting, cancels what is left
            (the finished rows stay; ``--resume`` runs the rest).
        on_client: called with the Dask client once it is connected (tests use it).
    """
    from dask.distributed import Client, wait

    t0 = time.perf_counter()
    tasks = study.tasks()
    finished = sdir.finished()
    todo = [t for t in tasks if t.key not in finished]
    report = SweepReport(total=len(tasks), skipped=[t.key for t in tasks if t.key in finished])
    bar = ProgressBar(len(tasks), len(report.skipped), progress)
    if not todo:
        bar(0, 0)
        report.wall_s = time.perf_counter() - t0
        return report
    cluster = None
    try:
        if scheduler is None:
            cluster = local_cluster(n_workers)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="10s")
    except Exception as exc:  # a signal while the workers start, or no scheduler there
        if cluster is not None:
            cluster.close()
        if should_stop is not None and should_stop():
            report.stopped = True
            report.wall_s = time.perf_counter() - t0
            return report
        where = f"--scheduler {scheduler}" if scheduler else "the LocalCluster"
        raise SweepError(f"{where}: {type(exc).__name__}: {exc}".replace("\n", " ")) from None
    report.scheduler = scheduler or "LocalCluster"
    try:
        if scheduler is not None and not client.scheduler_info().get("workers"):
            try:
                client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                raise SweepError(f"--scheduler {scheduler}: no worker joined within 60 s "
                                 "(start some with: dask worker " + scheduler + ")") from None  # fmt: skip
        report.startup_s = time.perf_counter() - t0
        bar.t0 = time.perf_counter()  # the ETA from the first task on, not the start-up
        if cluster is not None:
            from ger_abm.sweep._worker import IgnoreSigint

            client.register_plugin(IgnoreSigint())
        report.workers = len(client.scheduler_info().get("workers", {}))
        if on_client is not None:
            on_client(client)
        from ger_abm.sweep.task import run_task

        prefix = f"ger-abm-{study.name}-{study.fingerprint()}"
        futures: dict[Any, Task] = {}
        for task in todo:
            source = str(sdir.point_file(task.point).resolve())
            fut = client.submit(run_task, study.points[task.point].raw, source, task.seed,
                                key=f"{prefix}-{task.key}", pure=False, retries=0)  # fmt: skip
            futures[fut] = task
        pending = set(futures)
        bar(0, 0)
        while pending:
            if should_stop is not None and should_stop():
                report.stopped = True
                client.cancel(list(pending))
                break
            try:
                done, pending = wait(list(pending), timeout=0.5, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            pending = set(pending)
            for fut in done:
                task = futures.pop(fut)
                result, err = None, ""
                if fut.status == "finished":
                    try:
                        result = fut.result()
                    except Exception as exc:  # the result was lost on its way back
                        err = f"{type(exc).__name__}: {exc}".replace("\n", " ")
                if result is not None:
                    sdir.write_row(study, task, result)
                    report.done.append(task.key)
                else:
                    err = err or _error_text(fut)
                    sdir.write_failure(task, err)
                    report.failed.append((task.key, err))
                fut.release()
                bar(len(report.done), len(report.failed))
    finally:
        t_close = time.perf_counter()
        client.close()
        if cluster is not None:
            cluster.close()
        report.shutdown_s = time.perf_counter() - t_close
    report.wall_s = time.perf_counter() - t0
    return report


def _error_text(fut: Any) -> str:
    if fut.status == "cancelled":
        return "cancelled"
    try:
        exc = fut.exception()
    except Exception as e:  # the exception itself could not come back
        return f"{type(e).__name__}: {e}"
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")
