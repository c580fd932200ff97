"""Recording throughput for millisecond data: columnar ``send_columns`` against per-call
``rr.log``, in one run, into .rrd files.

Prints scalars/s for both and their ratio.  Target (issue "A product to use"): >= 1,000,000
scalars/s for the millisecond data.

Usage: python benchmarks/bench_recording.py [--gers 10] [--seconds 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from ger_abm.io.recording import TIMELINE, dense_series

QUANTITIES = ("u_bus", "p_b", "r/R1/p", "r/R2/p", "u_d1")


def columnar(path: Path, gers: int, seconds: int) -> tuple[float, int]:
    rng = np.random.default_rng(0)
    t_ms = np.arange(seconds * 1000, dtype=np.int64)
    data = {q: rng.normal(600, 5, (gers, t_ms.size)) for q in QUANTITIES}
    rec = rr.RecordingStream("ger-abm-bench", recording_id="bench")
    rec.set_log_time_enabled(False)
    rec.save(path)
    t0 = time.perf_counter()
    for i in range(gers):
        for q in QUANTITIES:
            dense_series(rec, f"ger/G{i}/{q}", t_ms, data[q][i])
    rec.flush()
    rec.disconnect()
    dt = time.perf_counter() - t0
    n = gers * len(QUANTITIES) * t_ms.size
    return n / dt, n


def per_call(path: Path, n: int) -> float:
    rec = rr.RecordingStream("ger-abm-bench", recording_id="bench-log")
    rec.set_log_time_enabled(False)
    rec.save(path)
    vals = np.random.default_rng(1).normal(600, 5, n)
    t0 = time.perf_counter()
    for k in range(n):
        rec.set_time(TIMELINE, duration=k / 1000.0)
        rec.log("ger/G0/u_bus", rr.Scalars(vals[k]))
    rec.flush()
    rec.disconnect()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gers", type=int, default=10)
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-scalars", type=int, default=30_000)
    args = ap.parse_args()
    cols, logs = [], []
    with tempfile.TemporaryDirectory() as d:
        for r in range(args.repeat):
            rate, n = columnar(Path(d) / f"c{r}.rrd", args.gers, args.seconds)
            cols.append(rate)
            logs.append(per_call(Path(d) / f"l{r}.rrd", args.baseline_scalars))
        size = sum(p.stat().st_size for p in Path(d).glob("c*.rrd")) / args.repeat
    c, lg = statistics.median(cols), statistics.median(logs)
    print(
        f"columnar send_columns: {c:,.0f} scalars/s (median of {args.repeat}; {n:,} scalars "
        f"= {args.gers} GERs x {len(QUANTITIES)} series x {args.seconds} s at 1 ms; "
        f"{size / 1e6:.1f} MB a file) [target >= 1,000,000]"
    )
    print(
        f"per-call rr.log: {lg:,.0f} scalars/s ({args.baseline_scalars:,} scalars); "
        f"ratio columnar / per-call = {c / lg:,.0f}"
    )


if __name__ == "__main__":
    main()
