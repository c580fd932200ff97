"""Benchmark of the energy-level integrator's bound crossings (issue 12): a 3-min block of
1-s samples for a fleet in which some buffers sit at a bound, the engine's route
(:meth:`ger_abm.engine.fleet.Fleet._deliverable`: the crossing GERs one at a time in Python
floats, one sample at a time across them, or one at a time in runs of samples, by their
cost) against the numpy scalar route it replaced (``tests/test_fleet.py``'s reference,
``deliverable_numpy_scalars``), in this process, medians of ``--repeat``; the two give the
same powers bit for bit (checked here too).

Usage: python benchmarks/bench_fleet.py [--n 1000] [--at-bound 0.1] [--repeat 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from ger_abm.engine.fleet import Fleet

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' reference
from tests.test_fleet import deliverable_numpy_scalars


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--at-bound", type=float, default=0.1, help="share of buffers at E_min")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    n = args.n
    e = rng.uniform(15, 35, n)
    at = rng.random(n) < args.at_bound
    e[at] = 10.0
    f = Fleet(e_b=e, e_min=np.full(n, 10.0), e_max=np.full(n, 40.0), p_bn=np.full(n, 80.0),
              eta_ch=np.full(n, 0.9), eta_dis=np.full(n, 0.9), edges=np.zeros((0, 2), int),
              sample_ms=1_000)  # fmt: skip
    demand = rng.normal(0, 10, (180, n)) + np.where(at, 20.0, 0.0)  # the bound's GERs drain
    w = np.full(180, 1_000.0)
    got = f._deliverable(demand.copy(), w)
    np.testing.assert_array_equal(got, deliverable_numpy_scalars(f, demand, w))
    times: dict[str, list[float]] = {"engine": [], "before": []}
    for _ in range(args.repeat):
        for name, fn in (("engine", f._deliverable),
                         ("before", lambda d, w: deliverable_numpy_scalars(f, d, w))):  # fmt: skip
            t0 = time.perf_counter()
            fn(demand.copy(), w)
            times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{n} GERs, {int(at.sum())} at E_min, a block of 180 samples: the engine's route "
          f"{1e3 * med['engine']:.2f} ms, before (numpy scalars) {1e3 * med['before']:.2f} ms "
          f"(medians of {args.repeat}); before / engine {med['before'] / med['engine']:.1f}; "
          "the same powers bit for bit")


if __name__ == "__main__":
    main()
