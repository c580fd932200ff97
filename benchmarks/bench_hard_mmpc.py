"""Benchmark of the exact MMPC's hard instances (issue 12): capture them from a run, then
time their solves.

``capture``: builds the generated network of ``--n`` GERs of ``benchmarks/bench_scale.py``
(its ``--seed``), runs it ``--hours`` with :class:`ger_abm.engine.GridModel`, and records
every master's :class:`ger_abm.control.MmpcProblem` as the engine makes it (a wrapper of
``GerAgent.solve``) with the CPU time (``time.process_time``, s) and the solves
(``extras["qp_solves"]``, both stages) its solve took.  It pickles to ``--dir`` the
instances whose solve took at least ``--hard`` solves (``hard_*.pkl``), those that took
``--medium`` to ``--hard`` (``medium_*.pkl``) and up to ``--ordinary`` of the others
(``ordinary_*.pkl``, evenly spaced in time), one ``(problem, qp_solves, cpu_s)`` per file.

``bench``: solves with this tree's ``ger_abm`` (or ``PYTHONPATH``'s, if set) every pickled
instance ``--repeat`` times (a fresh ``SolverCache`` each, so every solve builds its solvers;
the options of the ten-GER day's ``[mmpc]``, or ``--max-nodes``) and prints per instance
the solves, the median CPU time (s), the proof, the lower bound and the objective; then,
per set (hard, medium, ordinary), the median and the maximum solves and CPU time and how
many proved.  ``--json PATH`` writes the rows.

``day``: the ten-GER day, its CPU time and (``--save``) its arrays; ``--compare`` two saves.

Usage: python benchmarks/bench_hard_mmpc.py capture [--n 1000] [--hours 2] [--seed 1]
           [--dir /tmp/hard_mmpc] [--hard 100] [--medium 10] [--ordinary 60]
       python benchmarks/bench_hard_mmpc.py bench [--dir /tmp/hard_mmpc] [--repeat 3]
           [--max-nodes 400] [--json PATH]
       python benchmarks/bench_hard_mmpc.py day [--save A.npz | --compare A.npz B.npz]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
if "PYTHONPATH" not in os.environ:  # this tree's ger_abm (PYTHONPATH=OTHER times another's)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def capture(args: argparse.Namespace) -> None:
    from bench_scale import scale_scenario

    from ger_abm.engine import GridModel
    from ger_abm.engine import model as engine_model

    out = Path(args.dir)
    out.mkdir(parents=True, exist_ok=True)
    seen: list[tuple[Any, int, float]] = []
    solve = engine_model.GerAgent.solve

    def recording(self: Any, problem: Any, method: str, *a: Any, **k: Any) -> Any:
        cpu0 = time.process_time()
        res = solve(self, problem, method, *a, **k)
        cpu = time.process_time() - cpu0
        if problem.role == "master":
            seen.append((problem, int(res.extras.get("qp_solves", 0)), cpu))
        return res

    engine_model.GerAgent.solve = recording  # type: ignore[method-assign]
    sc = scale_scenario(args.n, args.hours, args.seed)
    cpu0 = time.process_time()
    GridModel(sc).run()
    cpu = time.process_time() - cpu0
    hard = [s for s in seen if s[1] >= args.hard]
    medium = [s for s in seen if args.medium <= s[1] < args.hard]
    rest = [s for s in seen if s[1] < args.medium]
    step = max(1, len(rest) // max(args.ordinary, 1))
    ordinary = rest[::step][: args.ordinary]
    for name, items in (("hard", hard), ("medium", medium), ("ordinary", ordinary)):
        for i, item in enumerate(items):
            (out / f"{name}_s{args.seed}_{i:03d}.pkl").write_bytes(pickle.dumps(item))
    mmpc_cpu = sum(s[2] for s in seen)
    print(f"N={args.n} {args.hours} h: run {cpu:.1f} s CPU, {len(seen)} master solves "
          f"({mmpc_cpu:.1f} s CPU), {len(hard)} hard (>= {args.hard} solves, "
          f"{sum(s[2] for s in hard):.1f} s CPU); {len(ordinary)} ordinary kept "
          f"in {out}")  # fmt: skip


def bench(args: argparse.Namespace) -> None:
    from ger_abm.control import solve_mmpc
    from ger_abm.control.exact import SolverCache
    from ger_abm.io.network_toml import load_network

    day = load_network(Path(__file__).resolve().parents[1] / "ger_abm/scenarios/ten_ger_day.toml")
    options = dict(day.mmpc_options)
    options.pop("reuse_solvers", None)
    if args.max_nodes is not None:
        options["max_nodes"] = args.max_nodes
    rows = []
    for path in sorted(Path(args.dir).glob("*.pkl")):
        problem, solves_run, _ = pickle.loads(path.read_bytes())
        cpus, res = [], None
        for _ in range(args.repeat):
            cpu0 = time.process_time()
            res = solve_mmpc(problem, "exact", cache=SolverCache(), **options)
            cpus.append(time.process_time() - cpu0)
        assert res is not None
        row = {
            "name": path.stem,
            "set": path.stem.split("_")[0],
            "solves": int(res.extras["qp_solves"]),
            "cpu_s": statistics.median(cpus),
            "proven": bool(res.extras["proven_optimal"]),
            "lower_bound": float(res.extras["lower_bound"]),
            "objective": float(res.objective),
            "solves_in_run": solves_run,
        }
        rows.append(row)
        print(f"{row['name']:22s} {row['solves']:5d} solves {row['cpu_s']:7.3f} s "
              f"proven={row['proven']!s:5s} lb={row['lower_bound']:.6f} "
              f"obj={row['objective']:.6f}", flush=True)  # fmt: skip
    for name in ("hard", "medium", "ordinary"):
        sub = [r for r in rows if r["set"] == name]
        if not sub:
            continue
        n_, c_ = [r["solves"] for r in sub], [r["cpu_s"] for r in sub]
        print(f"{name}: {len(sub)} instances; solves median {statistics.median(n_):g} max "
              f"{max(n_)}; CPU s median {statistics.median(c_):.3f} max {max(c_):.3f} "
              f"total {sum(c_):.2f}; proven {sum(r['proven'] for r in sub)}/{len(sub)}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def day(args: argparse.Namespace) -> None:
    """The ten-GER day once (this process): its CPU time (s) and, with ``--save``, its
    ``p_b_kw``, ``e_b_kwh`` and ``edge_kw`` as an ``.npz``; ``--compare A.npz B.npz`` prints
    their max absolute differences instead."""
    import numpy as np

    keys = ("p_b_kw", "e_b_kwh", "edge_kw")
    if args.compare:
        a, b = (np.load(p) for p in args.compare)
        for k in keys:
            print(f"{k}: max |diff| {float(np.max(np.abs(a[k] - b[k]))):.3g}")
        return
    from ger_abm.engine import GridModel
    from ger_abm.io.network_toml import load_network

    sc = load_network(Path(__file__).resolve().parents[1] / "ger_abm/scenarios/ten_ger_day.toml")
    model = GridModel(sc)
    cpu0 = time.process_time()
    res = model.run()
    print(f"CPU {time.process_time() - cpu0:.3f} s")
    if args.save:
        np.savez(args.save, **{k: getattr(res, k) for k in keys})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    cap = sub.add_parser("capture")
    cap.add_argument("--n", type=int, default=1000)
    cap.add_argument("--hours", type=float, default=2.0)
    cap.add_argument("--seed", type=int, default=1)
    cap.add_argument("--dir", default="/tmp/hard_mmpc")
    cap.add_argument("--hard", type=int, default=100)
    cap.add_argument("--medium", type=int, default=10)
    cap.add_argument("--ordinary", type=int, default=60)
    b = sub.add_parser("bench")
    b.add_argument("--dir", default="/tmp/hard_mmpc")
    b.add_argument("--repeat", type=int, default=3)
    b.add_argument("--max-nodes", type=int, default=None)
    b.add_argument("--json", default=None)
    d = sub.add_parser("day")
    d.add_argument("--save", default=None)
    d.add_argument("--compare", nargs=2, default=None)
    args = ap.parse_args()
    {"capture": capture, "bench": bench, "day": day}[args.cmd](args)


if __name__ == "__main__":
    main()
