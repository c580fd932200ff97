"""Check a finished sweep against plain runs: the first and the last point's tasks (first
seed each, or ``--all-seeds``) re-run with ``ger-abm run DIR/points/pNNN.toml --seed S``
in this process; every field of its summary.json (wall times left out) must equal the
task's row bit for bit.

Usage: python benchmarks/verify_sweep.py DIR [--all-seeds]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path


def main() -> int:
    import pyarrow.parquet as pq

    from ger_abm.cli import main as cli
    from ger_abm.sweep.task import comparable

    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--all-seeds", action="store_true")
    args = ap.parse_args()
    root = Path(args.dir)
    rows = pq.read_table(root / "results.parquet").to_pylist()
    points = sorted({r["point"] for r in rows})
    if not points:
        print(f"{root}: no finished task to check")
        return 1
    picks = [p for p in (points[0], points[-1])] if len(points) > 1 else points
    bad = 0
    for point in dict.fromkeys(picks):
        mine = sorted((r for r in rows if r["point"] == point), key=lambda r: r["seed"])
        for row in mine if args.all_seeds else mine[:1]:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "run"
                rc = cli(["run", str(root / "points" / f"p{point:03d}.toml"), "--seed",
                          str(row["seed"]), "--out", str(out), "--no-progress"])  # fmt: skip
                assert rc == 0, rc
                plain = comparable(json.loads((out / "summary.json").read_text()))
            diff = []
            for key, value in plain.items():
                got = row.get(key)
                if isinstance(got, float) and math.isnan(got):
                    got = "nan"
                if got != value:
                    diff.append((key, got, value))
            bad += bool(diff)
            print(f"point {point} seed {row['seed']}: {len(plain)} fields, "
                  + ("equal bit for bit" if not diff else f"{len(diff)} differ: {diff[:3]}"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
