"""Benchmark of what crosses the solve worker's pipe: an MMPC problem going out, its result
coming back (``ger_abm._solve_worker``), pickled as objects against packed (``pack``: the
fields' values and every float64 array's bytes in one buffer; ``unpack``: read-only views).

Captures a generated network's problems (``bench_closed_form.capture``: ``--n`` GERs for
``--hours``, ``bench_scale.py``'s networks), solves them by the closed forms, then times,
in this one process, each way of sending them, alternating, ``--repeat`` times: the
engine's side is a problem's ``dumps`` and a result's ``loads`` (the worker does the other
two, beside the run).  Prints us per object (medians of the repeats), the ratios, and the
bytes each way; and checks every object comes back the same bits.

Usage: python benchmarks/bench_transport.py [--n 1000] [--hours 3] [--repeat 5]
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

H = pickle.HIGHEST_PROTOCOL


def per_object(f: Callable[[Any], Any], xs: list[Any]) -> float:
    """us per call of ``f`` over ``xs`` (CPU time)."""
    t0 = time.process_time()
    for x in xs:
        f(x)
    return 1e6 * (time.process_time() - t0) / len(xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from bench_closed_form import capture

    from ger_abm._solve_worker import pack, unpack
    from ger_abm.control.mmpc import solve_closed_form

    problems = [p for _, p in capture(args.n, args.hours, args.seed)]
    results = [r for r in (solve_closed_form(p) for p in problems) if r is not None]  # type: ignore[arg-type]
    print(f"{args.n} GERs, {args.hours:g} h: {len(problems):,} problems, {len(results):,} "
          f"results by the closed forms")  # fmt: skip
    ways: dict[str, dict[str, Callable[[Any], Any]]] = {
        "pickled": {"dumps": lambda x: pickle.dumps(x, H), "loads": pickle.loads},
        "packed": {"dumps": lambda x: pickle.dumps(pack(x), H),
                   "loads": lambda b: unpack(pickle.loads(b))},
    }  # fmt: skip
    times: dict[tuple[str, str, str], list[float]] = {}
    sizes: dict[tuple[str, str], float] = {}
    for r in range(args.repeat):
        for way in (("pickled", "packed") if r % 2 == 0 else ("packed", "pickled")):
            for what, xs in (("problem", problems), ("result", results)):
                f = ways[way]
                blobs = [f["dumps"](x) for x in xs]
                sizes[(way, what)] = sum(len(b) for b in blobs) / len(blobs)
                times.setdefault((way, what, "dumps"), []).append(per_object(f["dumps"], xs))
                times.setdefault((way, what, "loads"), []).append(per_object(f["loads"], blobs))
                if r == 0 and way == "packed":  # the same bits back
                    for x, b in zip(xs, blobs, strict=True):
                        y = f["loads"](b)
                        assert type(y) is type(x)
                        for k, v in vars(x).items():
                            w = getattr(y, k)
                            same = (v.tobytes() == w.tobytes() and v.shape == w.shape
                                    if hasattr(v, "tobytes") else repr(v) == repr(w))  # fmt: skip
                            assert same, (what, k)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"\nus per object, CPU, medians of {args.repeat} (alternating); the engine's side "
          f"marked *:")  # fmt: skip
    print(f"  {'':16} {'pickled':>9} {'packed':>9} {'ratio':>6}   bytes pickled / packed")
    for what, side in (("problem", "dumps"), ("problem", "loads"), ("result", "dumps"),
                       ("result", "loads")):  # fmt: skip
        a, b = med[("pickled", what, side)], med[("packed", what, side)]
        mine = "*" if (what, side) in (("problem", "dumps"), ("result", "loads")) else " "
        print(f"  {what + ' ' + side:15}{mine} {a:9.1f} {b:9.1f} {b / a:6.2f}   "
              f"{sizes[('pickled', what)]:,.0f} / {sizes[('packed', what)]:,.0f}")  # fmt: skip
    eng_a = med[("pickled", "problem", "dumps")] + med[("pickled", "result", "loads")]
    eng_b = med[("packed", "problem", "dumps")] + med[("packed", "result", "loads")]
    print(f"  the engine's per problem handed over: {eng_a:.1f} -> {eng_b:.1f} us "
          f"({eng_b / eng_a:.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
