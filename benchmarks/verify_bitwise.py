"""Bit-for-bit check of the engine's results against another revision.

Runs (a) the ten-GER day (``ger_abm/scenarios/ten_ger_day.toml``), (b) the generated
100-GER network of ``bench_scale.py`` for 2 h (``scale_scenario(100, 2)``), (c) the
faults day (``scenarios/faults.toml``), (d) the day over LTE
(``ger_abm/scenarios/feeder_lte.toml``: bursty loss, capacities, an outage) and (e, f) the
ten-GER day's first 6 h with ``uniform`` and ``normal`` jitter and 5 % loss, (g, h) the
generated 300-GER network for 3 h with its solve worker (started and waited for before the
run, so that it takes its share: ``scale_100_2h`` is over before the worker says hello)
and without one (``no_worker_300_3h``: its hashes must equal ``worker_300_3h``'s), and hashes every field of each
:class:`~ger_abm.engine.SimulationResult` (every array by dtype, shape and bytes; dicts,
tuples and scalars by their ``repr``), the message counters, the message log, the event
log and the network report included.  Only ``wall_s`` and the values of ``timings_s`` (wall
times) are left out, and its solve worker's key (the results are the same with or without
one: 100 GERs start one by default).

Usage (the package imported is the one on ``PYTHONPATH``; run it once per revision and
compare the two files, or give ``--against`` a file written before)::

    PYTHONPATH=/path/to/rev python benchmarks/verify_bitwise.py --out /tmp/rev.json
    PYTHONPATH=. python benchmarks/verify_bitwise.py --against /tmp/rev.json

Exit 1 when a hash differs (each differing field is printed), or the runs with and without
the solve worker differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SKIP = {"wall_s"}
CASES = ("ten_ger_day", "scale_100_2h", "faults", "feeder_lte", "jitter_uniform",
         "jitter_normal", "worker_300_3h", "no_worker_300_3h")


def _feed(h: Any, v: Any) -> None:
    """Feed ``v`` to the hash ``h``, canonically (arrays by dtype, shape, bytes)."""
    if isinstance(v, np.ndarray):
        h.update(f"nd:{v.dtype.str}:{v.shape}:".encode())
        if v.dtype.kind in "OU":
            h.update(repr(v.tolist()).encode())
        else:
            h.update(np.ascontiguousarray(v).tobytes())
    elif isinstance(v, dict):
        h.update(f"dict{len(v)}:".encode())
        for k, x in v.items():  # the order is part of what is written out
            h.update(repr(k).encode() + b"=")
            _feed(h, x)
    elif isinstance(v, list | tuple):
        h.update(f"{type(v).__name__}{len(v)}:".encode())
        for x in v:
            _feed(h, x)
    elif isinstance(v, float | np.floating):
        h.update(f"{type(v).__name__}:".encode() + np.float64(v).tobytes())
    else:
        h.update(f"{type(v).__name__}:{v!r}".encode())
    h.update(b";")


def digest(v: Any) -> str:
    h = hashlib.sha256()
    _feed(h, v)
    return h.hexdigest()


def result_hashes(res: Any) -> dict[str, str]:
    """One hash per field of a SimulationResult (``timings_s``: its keys only, but the
    solve worker's, which is there only where a worker ran)."""
    out: dict[str, str] = {}
    for f in dataclasses.fields(res):
        if f.name in SKIP:
            continue
        v = getattr(res, f.name)
        if f.name == "timings_s":
            v = sorted(k for k in v if not k.startswith("mmpc worker"))
        out[f.name] = digest(v)
    if res.message_log is not None:  # per column as well, to name what differs
        for k, v in res.message_log.items():
            out[f"message_log.{k}"] = digest(v)
    for k, v in res.arrays().items():
        out[f"arrays.{k}"] = digest(v)
    return out


def run_case(name: str) -> Any:
    from ger_abm.engine import simulate
    from ger_abm.io.network_toml import load_network

    if name == "ten_ger_day":
        return simulate(load_network(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"))
    if name == "faults":
        return simulate(load_network(ROOT / "scenarios" / "faults.toml"))
    if name == "feeder_lte":
        return simulate(load_network(ROOT / "ger_abm" / "scenarios" / "feeder_lte.toml"))
    if name.startswith("jitter_"):
        from ger_abm.io.network_toml import network_from_dict, read_toml

        raw = read_toml(ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml")
        raw["edge_defaults"].update(jitter=name.removeprefix("jitter_"), jitter_ms=8.0, loss=0.05)
        raw["run"]["duration_min"] = 360
        return simulate(network_from_dict(raw))
    if name == "scale_100_2h":
        sys.path.insert(0, str(HERE))
        from bench_scale import scale_scenario

        return simulate(scale_scenario(100, 2))
    if name in ("worker_300_3h", "no_worker_300_3h"):
        # The generated 300-GER network for 3 h, with its solve worker waited for before
        # the run (it takes about half the problems), and without one: the same hashes.
        sys.path.insert(0, str(HERE))
        from bench_scale import scale_scenario

        from ger_abm.engine import GridModel

        model = GridModel(scale_scenario(300, 3), solve_workers=int(name == "worker_300_3h"))
        pool = model.solve_pool
        if pool is not None:
            pool.start()
            if not pool.wait_ready():
                raise SystemExit(f"{name}: the solve worker did not start")
        res = model.run()
        if pool is not None:
            print(f"{name}: the worker's results taken {pool.stats['taken']} of "
                  f"{pool.stats['submitted']} handed over", flush=True)  # fmt: skip
            if pool.dead or not pool.stats["taken"]:  # else the two runs match trivially
                raise SystemExit(f"{name}: the solve worker gave up or took nothing")
        return res
    raise ValueError(name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="write the hashes (JSON) here")
    ap.add_argument("--against", type=Path, help="compare with hashes written before")
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    import ger_abm

    print(f"ger_abm from {Path(ger_abm.__file__).parent}", flush=True)
    hashes: dict[str, dict[str, str]] = {}
    for name in args.cases.split(","):
        res = run_case(name)
        hashes[name] = result_hashes(res)
        print(f"{name}: {len(hashes[name])} fields, {res.messages.get('sent')} messages, "
              f"all {digest(hashes[name])[:16]}", flush=True)  # fmt: skip
    from ger_abm import _native

    print(f"build: {_native.STATE[1] if _native.STATE else '?'}; compiled modules run: "
          f"{','.join(_native.loaded()) or 'none'}", flush=True)  # fmt: skip
    pair, pair_bad = ("worker_300_3h", "no_worker_300_3h"), 0
    if all(k in hashes for k in pair):
        same = hashes[pair[0]] == hashes[pair[1]]
        print(f"with and without the solve worker: {'the same' if same else 'DIFFERENT'}")
        if not same:
            pair_bad = 1
            for k in sorted(hashes[pair[0]]):
                if hashes[pair[0]][k] != hashes[pair[1]].get(k):
                    print(f"DIFFERS {pair[0]}.{k} from {pair[1]}")
    if args.out:
        args.out.write_text(json.dumps(hashes, indent=1, sort_keys=True))
    if args.against:
        ref = json.loads(args.against.read_text())
        bad = pair_bad
        for name, fields in hashes.items():
            theirs = ref.get(name)
            if theirs is None:
                print(f"{name}: not in {args.against}")
                bad += 1
                continue
            for k in sorted(set(fields) | set(theirs)):
                if fields.get(k) != theirs.get(k):
                    print(f"DIFFERS {name}.{k}")
                    bad += 1
        print("bit for bit: " + ("yes" if not bad else f"NO ({bad} fields differ)"))
        sys.exit(1 if bad else 0)
    sys.exit(pair_bad)


if __name__ == "__main__":
    main()
