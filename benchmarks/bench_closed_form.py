"""Benchmark of the MMPC's closed forms (``ger_abm.control.lagrange``) on a network's problems.

Runs a generated network of ``--n`` GERs for ``--hours`` (``benchmarks/bench_scale.py``'s
networks: a ring plus chords, one master per 10 GERs, the ten-GER day's ratings and
profiles), captures every MMPC problem the run poses, then, in this one process, solves
each of them twice with a per-GER :class:`ger_abm.control.exact.SolverCache` (as the
engine does): by the default route (the closed forms first) and by the QPs alone
(``closed_form=False``), in alternating order, ``--repeat`` times.  Prints, per role, how
many problems each route took (decoupled, taut string, QPs), the CPU time per problem
(medians over the repeats of the per-role totals) of both routes and their ratio, and how
the plans compare: (2) and the tie-break no worse than the QP route's (within its gap)
and how far the plans lie apart.

Usage: python benchmarks/bench_closed_form.py [--n 100] [--hours 6] [--repeat 3] [--seed 1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def capture(n: int, hours: float, seed: int) -> list[tuple[int, object]]:
    """(agent index, problem) of every exact MMPC solve of the run, in order."""
    from bench_scale import scale_scenario

    from ger_abm.engine import model as engine

    seen: list[tuple[int, object]] = []
    solve = engine.GerAgent.solve

    def spy(self, problem, method, options, seed_, since):  # type: ignore[no-untyped-def]
        seen.append((self.index, problem))
        return solve(self, problem, method, options, seed_, since)

    engine.GerAgent.solve = spy  # type: ignore[method-assign]
    try:
        # (no solve worker: the problems it solves would not reach GerAgent.solve)
        engine.GridModel(scale_scenario(n, hours, seed), solve_workers=0).run()
    finally:
        engine.GerAgent.solve = solve  # type: ignore[method-assign]
    return seen


def solve_all(problems: list[tuple[int, object]], closed_form: bool) -> tuple[dict, list]:
    """CPU s per role, and every result, solving in order with one cache per GER."""
    from ger_abm.control.exact import SolverCache
    from ger_abm.control.mmpc import solve_mmpc

    caches: dict[int, SolverCache] = defaultdict(SolverCache)
    cpu: dict[str, float] = defaultdict(float)
    out = []
    for i, prob in problems:
        t0 = time.process_time()
        res = solve_mmpc(prob, "exact", cache=caches[i], closed_form=closed_form)  # type: ignore[arg-type]
        cpu[prob.role] += time.process_time() - t0  # type: ignore[attr-defined]
        out.append(res)
    return dict(cpu), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    t0 = time.perf_counter()
    problems = capture(args.n, args.hours, args.seed)
    print(f"{args.n} GERs, {args.hours:g} h: {len(problems)} MMPC problems captured "
          f"({time.perf_counter() - t0:.1f} s)")  # fmt: skip
    times: dict[bool, list[dict]] = {True: [], False: []}
    results: dict[bool, list] = {}
    for r in range(args.repeat):
        for closed in ((True, False) if r % 2 == 0 else (False, True)):
            cpu, res = solve_all(problems, closed)
            times[closed].append(cpu)
            results[closed] = res
    routes: Counter[tuple[str, str]] = Counter()
    for (_, prob), res in zip(problems, results[True], strict=True):
        routes[(prob.role, str(res.extras.get("closed_form", "QPs")))] += 1  # type: ignore[attr-defined]
    count = Counter(prob.role for _, prob in problems)  # type: ignore[attr-defined]
    print("\nroute taken by the default (closed forms first):")
    for role in ("master", "slave"):
        parts = ", ".join(f"{k} {v:,} ({100 * v / count[role]:.0f} %)"
                          for (rl, k), v in sorted(routes.items()) if rl == role)  # fmt: skip
        print(f"  {role}s ({count[role]:,}): {parts}")
    print(f"\nCPU per problem, medians of {args.repeat} (alternating order):")
    print(f"  {'role':7} {'closed forms':>13} {'QPs only':>10} {'ratio':>6}")
    for role in ("master", "slave"):
        on = statistics.median(c.get(role, 0.0) for c in times[True]) / count[role]
        off = statistics.median(c.get(role, 0.0) for c in times[False]) / count[role]
        print(f"  {role:7} {on * 1e3:10.3f} ms {off * 1e3:7.3f} ms {on / off:6.2f}")
    on_all = statistics.median(sum(c.values()) for c in times[True])
    off_all = statistics.median(sum(c.values()) for c in times[False])
    print(f"  {'all':7} {on_all:10.2f} s  {off_all:7.2f} s  {on_all / off_all:6.2f}")

    worse_obj = worse_tie = 0
    diffs = []
    success = sum(a.success != b.success for a, b in zip(results[True], results[False], strict=True))
    infeasible = sum(a.max_violation > 1e-6 for a in results[True])
    for (_, prob), a, b in zip(problems, results[True], results[False], strict=True):
        gap = max(1e-4 * b.objective, 1e-3)
        worse_obj += a.objective > b.objective + gap
        if prob.role == "master":  # type: ignore[attr-defined]
            worse_tie += a.objective_tie_break > b.objective_tie_break + gap * prob.tie_break  # type: ignore[attr-defined]
        if a.extras.get("closed_form"):
            diffs.append(float(np.abs(a.p_b - b.p_b).max()))
    print(f"\nplans: success unlike the QP route's: {success}; infeasible (max_violation > "
          f"1e-6): {infeasible}")  # fmt: skip
    print(f"plans: (2) worse than the QP route's beyond its gap: {worse_obj}; a master's "
          f"tie-break worse: {worse_tie}; |P_B| apart on the closed-form problems: median "
          f"{statistics.median(diffs):.2g} kW, max {max(diffs):.2g} kW")  # fmt: skip


if __name__ == "__main__":
    main()
