"""A recording of a large network: its size, its write time and what the viewer opens on.

Runs bench_scale's generated network (``--gers`` GERs, ring + chords, the ten-GER day's
ratings, energy level) for ``--hours``, then writes its recording with
:func:`ger_abm.io.recording.write_recording` (every series columnar through
``send_columns``), ``--repeat`` times, and reports: the file's size, the write time
(median), the scalars written (counted by reading the file back) and scalars per second,
the positions of the network picture, and which entities the default (Overview) views
draw.  With ``--viewer`` (and the headless viewer stack, see :mod:`viz.screenshots`) it
also opens the file in the real viewer, reports the load time and the share of each
Overview panel in colour, and saves the window as ``--shot``.

Usage: python benchmarks/bench_recording_scale.py [--gers 1000] [--hours 1] [--repeat 3]
       [--viewer] [--shot docs/figures/viewer_1000_gers.png]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def count(path: Path) -> tuple[int, int]:
    """(scalars, points of the network picture) in a recording, read back."""
    import rerun.chunk as rc

    scalars = points = 0
    for chunk in rc.RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "Scalars:scalars" in names:
            scalars += batch.num_rows
        for col in ("Points2D:positions", "Points2D:colors", "LineStrips2D:colors"):
            if col in names and "sim_time" in names:
                points += sum(len(x or []) for x in batch.column(col).to_pylist())
    return scalars, points


def main() -> None:
    import rerun as rr
    import rerun.blueprint as rrb
    from bench_scale import scale_scenario

    from ger_abm.engine import GridModel
    from ger_abm.io.recording import (
        MAX_FLIGHT_POINTS,
        _many_series,
        blueprint,
        node_positions,
        per_ger_series,
        write_recording,
    )

    ap = argparse.ArgumentParser()
    ap.add_argument("--gers", type=int, default=1000)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--viewer", action="store_true")
    ap.add_argument("--shot", default=None)
    args = ap.parse_args()

    t0 = time.perf_counter()
    sc = scale_scenario(args.gers, args.hours, args.seed)
    res = GridModel(sc).run()
    print(f"run: {args.gers} GERs x {args.hours:g} h, {len(res.edges)} links, "
          f"{res.t_ms.size} intervals, {res.messages['sent']:,} messages, "
          f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        walls = []
        for r in range(args.repeat):
            path = Path(d) / f"r{r}.rrd"
            t = time.perf_counter()
            write_recording(res, path)
            walls.append(time.perf_counter() - t)
        size = path.stat().st_size
        scalars, points = count(path)
        wall = statistics.median(walls)
        print(f"recording: {size / 1e6:.1f} MB, written in {wall:.2f} s (median of "
              f"{args.repeat}: {', '.join(f'{w:.2f}' for w in walls)}); {scalars:,} scalars "
              f"-> {scalars / wall:,.0f} scalars/s (the whole write: scalars, picture, log); "
              f"{points:,} picture colours/positions (messages in flight drawn up to "
              f"{MAX_FLIGHT_POINTS:,})")  # fmt: skip
        # The parts: the layout, and the per-interval series alone through the columnar path.
        t = time.perf_counter()
        node_positions(len(res.names), res.edges)
        layout_s = time.perf_counter() - t
        at_end, at_start = per_ger_series(res)
        n_series = len(at_end) + len(at_start)
        n_scalars = sum(v.size for v in at_end.values()) + sum(v.size for v in at_start.values())
        rates = []
        for r in range(args.repeat):
            rec = rr.RecordingStream("bench", recording_id=f"s{r}")
            rec.set_log_time_enabled(False)
            rec.save(Path(d) / f"s{r}.rrd")
            t = time.perf_counter()
            _many_series(rec, res.t_ms / 1000.0 + 180.0, at_end)
            _many_series(rec, res.t_ms / 1000.0, at_start)
            rec.flush()
            rec.disconnect()
            rates.append(n_scalars / (time.perf_counter() - t))
        print(f"  of which: layout {layout_s:.2f} s; the {n_series:,} per-interval series "
              f"({n_scalars:,} scalars) alone: {statistics.median(rates):,.0f} scalars/s "
              f"(median of {args.repeat})")  # fmt: skip
        overview = blueprint(res).root_container.contents[0]
        for v in overview.contents:
            what = v.origin if isinstance(v, rrb.TimeSeriesView) else type(v).__name__
            print(f"  Overview view {str(v.name)!r}: {what}")
        if args.viewer:
            from viz.screenshots import Viewer, coloured_share, unavailable

            why = unavailable()
            if why is not None:
                print(f"viewer: not here ({why})")
                return
            t = time.perf_counter()
            with Viewer(timeout_s=300) as v:
                st = v.open(path)
                print(f"viewer: loaded in {time.perf_counter() - t:.1f} s")
                time.sleep(2)
                for view in v.state().views:
                    try:
                        png = v.view_png(view.view_id)
                    except ConnectionError:
                        continue
                    print(f"  drawn: {view.name!r}: {100 * coloured_share(png):.1f} % in colour")
                if args.shot:
                    print(f"  wrote {v.screenshot(args.shot, settle_s=6.0)}")
                del st


if __name__ == "__main__":
    main()
