"""Bit-for-bit check of the tracking / variation / fleet fast paths against another tree.

Runs a fixed set of scenarios with whichever ``ger_abm`` is on ``PYTHONPATH`` and writes a
SHA-256 per field of each :class:`~ger_abm.engine.SimulationResult` (every array by dtype,
shape and bytes; every dict, tuple and scalar recursively; ``wall_s`` and ``timings_s``, the
wall clock's, left out) to a JSON file; ``--compare A B`` compares two such files field by
field and exits non-zero on any difference.

The scenarios:

* ``ten_ger_day``: ``ger_abm/scenarios/ten_ger_day.toml``, 24 h;
* ``scale_100``: ``benchmarks/bench_scale.py``'s ``scale_scenario(100, 2)``;
* ``faults``: ``scenarios/faults.toml``, 24 h (every fault kind);
* ``device``: ``ger_abm/scenarios/ten_ger_day_device.toml``, 1 h (the device model);
* ``feeder_lte``: ``ger_abm/scenarios/feeder_lte.toml``, 3 h (clock offsets and drift,
  compute times with jitter: the agents tick apart);
* ``dp_source``: the ten-GER day, 3 h, with an added real-time variation (``dp_source``)
  on three GERs and one GER without variation (``sigma_kw = 0``).

Usage (in each tree, then compare)::

    PYTHONPATH=/path/to/main python benchmarks/verify_track_bitwise.py --out /tmp/main.json
    PYTHONPATH=/path/to/branch python benchmarks/verify_track_bitwise.py --out /tmp/branch.json
    python benchmarks/verify_track_bitwise.py --compare /tmp/main.json /tmp/branch.json
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib.util
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SKIP = {"wall_s", "timings_s"}
H = 3_600_000


def digest(obj: Any, h: Any) -> None:
    """Feed ``obj`` into the hash ``h``, exactly (arrays by bytes, floats by their bits)."""
    if isinstance(obj, np.ndarray):
        h.update(f"nd{obj.dtype.str}{obj.shape}".encode())
        if obj.dtype == object:
            for x in obj.ravel():
                digest(x, h)
        else:
            h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=repr):
            digest(k, h)
            digest(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, list | tuple):
        h.update(b"[" if isinstance(obj, list) else b"(")
        for x in obj:
            digest(x, h)
        h.update(b"]")
    elif isinstance(obj, float | np.floating):
        h.update(b"f" + np.float64(obj).tobytes())
    elif isinstance(obj, bool | np.bool_):
        h.update(b"b1" if obj else b"b0")
    elif isinstance(obj, int | np.integer):
        h.update(f"i{int(obj)}".encode())
    elif obj is None:
        h.update(b"None")
    else:
        h.update(f"{type(obj).__name__}:{obj!r}".encode())


def hashes(res: Any) -> dict[str, str]:
    out = {}
    for f in dataclasses.fields(res):
        if f.name in SKIP:
            continue
        h = hashlib.sha256()
        digest(getattr(res, f.name), h)
        out[f.name] = h.hexdigest()
    return out


def _bench_scale() -> Any:
    spec = importlib.util.spec_from_file_location("bench_scale", HERE / "bench_scale.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _dp_source(scale: float) -> Any:
    def source(seq: np.random.SeedSequence, first: int, count: int) -> np.ndarray:
        rng = np.random.default_rng([int(seq.generate_state(1)[0]), first])
        return scale * rng.standard_normal(count)

    return source


def scenarios() -> dict[str, tuple[Any, int | None]]:
    from ger_abm.io.network_toml import load_network

    day = load_network(str(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"))
    gers = list(day.gers)
    for i, s in ((1, 0.5), (4, 2.0), (7, 1.0)):
        gers[i] = dataclasses.replace(gers[i], dp_source=_dp_source(s))
    gers[5] = dataclasses.replace(gers[5], sigma_kw=0.0)
    scen = ROOT / "ger_abm" / "scenarios"
    return {
        "ten_ger_day": (day, None),
        "scale_100": (_bench_scale().scale_scenario(100, 2), None),
        "faults": (load_network(str(ROOT / "scenarios" / "faults.toml")), None),
        "device": (load_network(str(scen / "ten_ger_day_device.toml")), 1 * H),
        "feeder_lte": (load_network(str(scen / "feeder_lte.toml")), 3 * H),
        "dp_source": (dataclasses.replace(day, gers=tuple(gers)), 3 * H),
    }


def run_all(only: list[str] | None) -> dict[str, dict[str, str]]:
    import ger_abm
    from ger_abm.engine import GridModel

    print(f"ger_abm from {ger_abm.__file__}", file=sys.stderr)
    out = {}
    for name, (sc, until) in scenarios().items():
        if only and name not in only:
            continue
        t0 = time.process_time()
        res = GridModel(sc).run(until_ms=until)
        out[name] = hashes(res)
        print(f"{name}: {res.message} ({time.process_time() - t0:.1f} s CPU)", file=sys.stderr)
    return out


def compare(a: Path, b: Path) -> int:
    ha, hb = json.loads(a.read_text()), json.loads(b.read_text())
    bad = 0
    for name in sorted(set(ha) | set(hb)):
        fa, fb = ha.get(name), hb.get(name)
        if fa is None or fb is None:
            print(f"{name}: only in {'B' if fa is None else 'A'}")
            bad += 1
            continue
        diff = sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))
        print(f"{name}: {len(fa)} fields, " + ("identical" if not diff else f"DIFFER: {diff}"))
        bad += bool(diff)
    return 1 if bad else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="write the hashes here (JSON)")
    ap.add_argument("--only", help="scenario names, comma-separated")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = ap.parse_args()
    if args.compare:
        sys.exit(compare(*args.compare))
    res = run_all(args.only.split(",") if args.only else None)
    text = json.dumps(res, indent=1, sort_keys=True)
    if args.out:
        args.out.write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
