"""Benchmark of scale (issue 12): generated meshed networks of N GERs, each run in a fresh
process, wall time, events, peak RSS, the time per part and the growth exponent in N.

The networks: a ring of N GERs plus N/2 random chords (mean degree 3; no self-loop, no
second edge between two GERs, no chord joining two masters), one master with a grid port
per 10 GERs (GERs 0, 10, 20, ...), drawn from ``--seed`` (the topology from
``default_rng([seed, N])``, the profiles from the scenario's seed as a scenario file's are).
Everything else is the ten-GER day's (``ger_abm/scenarios/ten_ger_day.toml``): its
``[run]`` (exact MMPC every 15 min, horizon 6 h, variation sampled every second), ``[mmpc]``,
``[fcs]``, ``[defaults]`` (ratings, efficiencies, tracking), ``[edge_defaults]`` (edge
ratings, links) and ``[profiles]``; GER i takes the day's GER i mod 10's own
``e_init_kwh`` / ``sigma_kw``, and the masters take the day's two masters' grid references
(20 kW, -15 kW) in turn.  The scenario is built by
:func:`ger_abm.io.network_toml.network_from_dict` from the day's tables with ``[[ger]]``
and ``[topology]`` replaced, so it is checked and its profiles drawn as a file's are.
Energy level (no ``[device]``).

For every N of ``--sizes`` (``--hours`` simulated, one value for all or one per size), a
child process (``sys.executable``, the BLAS thread variables set, ``--blas-threads``)
generates the network, builds the model and runs it; it reports the model's run (wall
time of ``GridModel.run()`` from its call to its return, the result built: what a user
waits for; ``engine_wall_s``, ``SimulationResult.wall_s``, leaves out building the result,
which at 10,000 GERs stacks 18 million message rows), the build, the process total,
events, messages, peak RSS
(``ru_maxrss``, and the RSS after the imports), ``timings_s`` per part (mmpc, tracking,
variation, messages; the rest is the kernel, the processes' plumbing and building the
result) and the energy
residual.  With ``--repeat R`` a size whose first run took under ``--repeat-under`` s
(process total) is run R times and the median run (by model wall) is shown, with the
largest peak RSS of the R runs (the run's and the worker's each).

Prints a table, then the growth exponent of wall time between consecutive sizes,
log(t2/t1) / log(N2/N1) of the model's wall per simulated hour (the same as of wall when
the hours are equal), per part as well; a size run for less than 24 h is extrapolated to
24 h linearly in simulated time (stated as such).  ``--out PATH`` writes the table (``.md``:
markdown, ``.csv``: CSV, another name: both, the suffixes added); ``--figure PATH`` a log-log
figure of wall per simulated day against N with the N^1 reference line.  ``--profile DIR``
runs each size's (first) run under cProfile, writes ``DIR/scale_N.pstats`` and prints its top
functions by tottime.

Targets (issue 12): 1,000 GERs x 24 h <= 60 s (model's run), <= 1.5 GB peak; 10,000 GERs
x 24 h <= 15 min, <= 6 GB peak, growth exponent 1,000 -> 10,000 <= 1.1; the energy residual
<= 1e-6 kWh at every size.

Usage: python benchmarks/bench_scale.py [--sizes 10,100,1000] [--hours 24 | 24,24,2]
       [--repeat 3] [--seed 1] [--out PATH] [--figure PATH] [--blas-threads 1]
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DAY = ROOT / "ger_abm" / "scenarios" / "ten_ger_day.toml"
PARTS = ("mmpc", "tracking", "variation", "messages")
#: the solve worker's CPU time (beside the model's run, not a part of its wall time)
WORKER_CPU = "mmpc worker (cpu, beside the run)"
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: GERs per master (each master has a grid port).
PER_MASTER = 10
#: Targets of issue 12: N -> (model wall s for 24 h, peak RSS MB).
TARGETS = {1000: (60.0, 1536.0), 10000: (900.0, 6144.0)}


# --- the networks ------------------------------------------------------------------------


def mesh_edges(n: int, masters: set[int], seed: int) -> list[list[int]]:
    """The ring 0..n-1 plus n // 2 random chords (mean degree 3 for even n): no self-loop,
    no edge twice, no chord between two masters.  Seeded by ``(seed, n)``."""
    import numpy as np

    if n < 4:
        raise ValueError(f"N = {n}: a meshed network needs at least 4 GERs")
    rng = np.random.default_rng([seed, n])
    edges = [[i, (i + 1) % n] for i in range(n)]
    seen = {(min(a, b), max(a, b)) for a, b in edges}
    n_chords = min(n // 2, n * (n - 1) // 2 - n)
    chords: list[list[int]] = []
    while len(chords) < n_chords:
        a, b = (int(x) for x in rng.integers(0, n, 2))
        key = (min(a, b), max(a, b))
        if a == b or key in seen or (a in masters and b in masters):
            continue
        seen.add(key)
        chords.append(list(key))
    return edges + chords


def scale_raw(n: int, hours: float, seed: int) -> dict[str, Any]:
    """The ten-GER day's tables with ``[[ger]]`` and ``[topology]`` for ``n`` GERs and the
    run ``hours`` long (a multiple of 3 min)."""
    from ger_abm.io.network_toml import read_toml

    raw = read_toml(DAY)
    day_gers = raw["ger"]
    refs = [g["grid_p_ref_kw"] for g in day_gers if g.get("role") == "master"]
    own = [{k: g[k] for k in ("e_init_kwh", "sigma_kw") if k in g} for g in day_gers]
    masters = set(range(0, n, PER_MASTER))
    gers = []
    for i in range(n):
        t: dict[str, Any] = {"name": f"G{i}", **own[i % len(own)]}
        if i in masters:
            t["role"] = "master"
            t["grid_p_ref_kw"] = refs[(i // PER_MASTER) % len(refs)]
        else:
            t["role"] = "slave"
        gers.append(t)
    minutes = hours * 60
    if minutes != round(minutes) or round(minutes) % 3:
        raise ValueError(f"--hours {hours}: must be a whole number of 3-min intervals")
    raw["case"] = {**raw["case"], "name": f"scale_{n}",
                   "title": f"{n} GERs, ring + chords, the ten-GER day's ratings"}  # fmt: skip
    raw["run"] = {**raw["run"], "duration_min": round(minutes), "seed": seed}
    raw["ger"] = gers
    raw["topology"] = {"edges": mesh_edges(n, masters, seed)}
    raw.pop("device", None)  # energy level
    return raw


def scale_scenario(n: int, hours: float, seed: int = 1):  # -> NetworkScenario
    """The generated network of ``n`` GERs as a checked scenario."""
    from ger_abm.io.network_toml import network_from_dict

    return network_from_dict(scale_raw(n, hours, seed), f"<scale N={n}>")


# --- the child: one run in a fresh process -------------------------------------------------


def _status_mb(key: str) -> float:
    """A ``/proc/self/status`` figure (VmRSS, VmHWM), MB; nan where there is none."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


def big_arrays(model: Any, n: int, m: int) -> list[tuple[str, tuple[int, ...], float]]:
    """The model's numpy arrays with two axes of n GERs or m edges each (n x n, n x m,
    m x m), one level into its parts: (where, shape, MB), largest first."""
    import numpy as np

    found = []
    for owner, obj in [("model", model), *((k, v) for k, v in vars(model).items()
                                           if hasattr(v, "__dict__"))]:  # fmt: skip
        for k, v in vars(obj).items():
            if isinstance(v, np.ndarray) and v.ndim >= 2 and sum(d in (n, m) for d in v.shape) >= 2:
                where = k if owner == "model" else f"{owner}.{k}"
                found.append((where, tuple(v.shape), v.nbytes / 2**20))
    return sorted(found, key=lambda x: -x[2])


def _build_name() -> str:
    """Which build ran: ``compiled`` (``GER_ABM_COMPILE=1``, ger_abm/_native.py), or
    ``pure`` with why (no build, a source changed since, or ``GER_ABM_PURE``)."""
    from ger_abm import _native

    ok, why = _native.check()
    got = _native.loaded()
    if ok and len(got) == len(_native.MODULES):
        return "compiled"
    return f"pure ({why})" if not got else f"mixed ({len(got)} compiled)"


def child(n: int, hours: float, seed: int, profile: str | None, build_only: bool,
          workers: int | None = None) -> None:
    t_start = time.perf_counter()
    import resource

    from ger_abm.engine import GridModel

    rss_imports = _status_mb("VmRSS")
    t0 = time.perf_counter()
    sc = scale_scenario(n, hours, seed)
    gen_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = GridModel(sc, solve_workers=workers)
    build_s = time.perf_counter() - t0
    if build_only:
        import resource

        out = {"n": n, "edges": len(sc.edges), "gen_s": gen_s, "build_s": build_s,
               "rss_imports_mb": rss_imports, "rss_built_mb": _status_mb("VmRSS"),
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               "big": big_arrays(model, n, len(sc.edges))}  # fmt: skip
        print("RESULT " + json.dumps(out), flush=True)
        return
    if profile:
        import cProfile

        prof = cProfile.Profile()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        prof.enable()
        res = model.run()
        prof.disable()
        run_wall_s = time.perf_counter() - wall0
        run_cpu_s = time.process_time() - cpu0
        prof.dump_stats(profile)
    else:
        cpu0, wall0 = time.process_time(), time.perf_counter()
        res = model.run()
        run_wall_s = time.perf_counter() - wall0
        run_cpu_s = time.process_time() - cpu0
    total_s = time.perf_counter() - t_start
    ru = resource.getrusage(resource.RUSAGE_SELF)
    pool = model.solve_pool  # its worker has ended with the run and said its peak
    worker_rss = pool.stats["worker_peak_rss_mb"] if pool else 0.0
    out = {
        "n": n,
        "edges": len(sc.edges),
        "masters": sum(g.role == "master" for g in sc.gers),
        "hours": res.sim_ms / 3.6e6,
        "wall_s": run_wall_s,  # run() from its call to its return, the result built
        "engine_wall_s": res.wall_s,  # the same without building the result
        "gen_s": gen_s,
        "build_s": build_s,
        "child_total_s": total_s,
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "run_cpu_s": run_cpu_s,
        "events": res.events,
        "messages": res.messages.get("sent", 0),
        "peak_rss_mb": ru.ru_maxrss / 1024,  # KB on Linux
        "worker_rss_mb": worker_rss,
        "worker": dict(pool.stats) if pool else None,
        "vm_hwm_mb": _status_mb("VmHWM"),
        "rss_imports_mb": rss_imports,
        "timings_s": dict(res.timings_s),
        "residual_kwh": abs(float(res.energy_residual_kwh)),
        "success": bool(res.success),
        "message": res.message,
        "blas": {v: os.environ.get(v) for v in BLAS_VARS},
        "big": big_arrays(model, n, len(sc.edges)),
        "build": _build_name(),
    }
    print("RESULT " + json.dumps(out), flush=True)


# --- the parent ---------------------------------------------------------------------------


def run_child(n: int, hours: float, args: argparse.Namespace, profile: str | None) -> dict:
    env = dict(os.environ)
    if args.blas_threads > 0:
        for v in BLAS_VARS:
            env[v] = str(args.blas_threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(n), str(hours),
           str(args.seed)]  # fmt: skip
    if profile:
        cmd += ["--profile-to", profile]
    if args.build_only:
        cmd += ["--build-only"]
    cmd += ["--workers-to", args.solve_workers]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                          timeout=args.timeout or None)  # fmt: skip
    process_s = time.perf_counter() - t0
    lines = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    if proc.returncode or not lines:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"N = {n}: the child failed (exit {proc.returncode})")
    out = json.loads(lines[-1][len("RESULT ") :])
    out["process_s"] = process_s  # interpreter start, imports, generation, build, run
    return out


def median_run(runs: list[dict]) -> dict:
    """One size's runs as one row: the median run by the model's wall (the lower middle
    of an even count), its range, and the largest peak RSS of them all (the run's and the
    worker's each), not the median run's."""
    walls = [r["wall_s"] for r in runs]
    med = sorted(runs, key=lambda r: r["wall_s"])[(len(runs) - 1) // 2]
    return {**med, "runs": len(runs), "wall_min": min(walls), "wall_max": max(walls),
            "wall_median": statistics.median(walls),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
            "worker_rss_mb": max(r.get("worker_rss_mb", 0.0) for r in runs)}  # fmt: skip


def table_from_csv(path: Path) -> list[dict]:
    """The rows of a table ``--out`` wrote, as :func:`figure` reads runs (a table before
    2e8bfab has no ``worker_cpu_all_s``: its worker's solving alone, and its ``wall_s``
    leaves out building the result)."""
    with path.open(newline="") as f:
        return [{"n": int(r["N"]), "hours": float(r["sim_h"]), "wall_s": float(r["wall_s"]),
                 "run_cpu_s": float(r.get("cpu_s") or "nan"),
                 "timings_s": {WORKER_CPU: float(r.get("worker_cpu_s") or 0.0)},
                 "worker": {"worker_process_cpu_s": float(r.get("worker_cpu_all_s") or 0.0)}}
                for r in csv.DictReader(f)]  # fmt: skip


def worker_cpu(r: dict) -> float:
    """The solve worker's CPU seconds in all (its solves, the variation's blocks, the links'
    draws, its start), or its solving alone where a run (or a table) has not the first."""
    return (r.get("worker") or {}).get("worker_process_cpu_s") or r["timings_s"].get(WORKER_CPU, 0.0)


def per_hour(r: dict, key: str | None = None) -> float:
    v = r["wall_s"] if key is None else r["timings_s"].get(key, 0.0)
    return v / r["hours"]


def exponent(r1: dict, r2: dict, key: str | None = None) -> float:
    a, b = per_hour(r1, key), per_hour(r2, key)
    if a <= 0 or b <= 0 or r1["n"] == r2["n"]:
        return math.nan
    return math.log(b / a) / math.log(r2["n"] / r1["n"])


def rows_of(results: list[dict]) -> list[dict[str, Any]]:
    """The table: one row per size, figures rounded for print and files."""
    rows = []
    for i, r in enumerate(results):
        t = r["timings_s"]
        rest = r["wall_s"] - sum(t.get(p, 0.0) for p in PARTS)
        day = per_hour(r) * 24
        row: dict[str, Any] = {
            "N": r["n"],
            "edges": r["edges"],
            "masters": r["masters"],
            "sim_h": round(r["hours"], 3),
            "runs": r["runs"],
            "wall_s": round(r["wall_s"], 2),
            "engine_wall_s": round(r.get("engine_wall_s", r["wall_s"]), 2),  # without the result
            # CPU time of the model's run: on a shared machine wall time also holds the
            # waits for a core; cpu_s / wall_s below 0.9 says the figures are loaded.
            "cpu_s": round(r.get("run_cpu_s", math.nan), 2),
            "wall_range_s": f"{r['wall_min']:.2f}-{r['wall_max']:.2f}" if r["runs"] > 1 else "",
            "build_s": round(r["build_s"] + r["gen_s"], 2),
            "process_s": round(r["process_s"], 2),
            "events": r["events"],
            "messages": r["messages"],
            "peak_rss_mb": round(r["peak_rss_mb"], 1),
            "worker_rss_mb": round(r.get("worker_rss_mb", 0.0), 1),
            "worker_cpu_s": round(t.get(WORKER_CPU, 0.0), 2),
            "worker_cpu_all_s": round((r.get("worker") or {}).get("worker_process_cpu_s", 0.0), 2),
            "worker_taken": int((r.get("worker") or {}).get("taken", 0)),
            "engine_ahead": int((r.get("worker") or {}).get("ahead", 0)),
            "rss_imports_mb": round(r["rss_imports_mb"], 1),
            **{f"{p}_s": round(t.get(p, 0.0), 2) for p in PARTS},
            "rest_s": round(rest, 2),
            "residual_kwh": f"{r['residual_kwh']:.2e}",
            "wall_per_day_s": round(day, 1),
            "extrapolated": r["hours"] < 24,
            "exp_wall": (round(exponent(results[i - 1], r), 3) if i else ""),
            "build": r.get("build", ""),
        }
        rows.append(row)
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    cols = ["N", "edges", "sim_h", "runs", "wall_s", "cpu_s", "process_s", "events", "peak_rss_mb", "worker_rss_mb", "worker_cpu_s",
            *(f"{p}_s" for p in PARTS), "rest_s", "residual_kwh", "wall_per_day_s",
            "exp_wall"]  # fmt: skip
    head = {"wall_s": "wall_s(run)", "cpu_s": "cpu_s(run)", "process_s": "wall_s(proc)",
            "wall_per_day_s": "s/24h",
            "peak_rss_mb": "peakRSS_MB", "worker_rss_mb": "workerRSS_MB",
            "worker_cpu_s": "worker_cpu", "residual_kwh": "residual_kWh"}  # fmt: skip
    cells = [[head.get(c, c) for c in cols]]
    for r in rows:
        cells.append([f"{r[c]:,}" if isinstance(r[c], int) and not isinstance(r[c], bool)
                      else ("~" if c == "wall_per_day_s" and r["extrapolated"] else "")
                      + str(r[c]) for c in cols])  # fmt: skip
    widths = [max(len(row[j]) for row in cells) for j in range(len(cols))]
    for k, row in enumerate(cells):
        print("  ".join(x.rjust(w) for x, w in zip(row, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def write_out(rows: list[dict[str, Any]], path: Path) -> list[Path]:
    paths = [path] if path.suffix in (".md", ".csv") else [path.with_suffix(path.suffix + s)
                                                          for s in (".csv", ".md")]  # fmt: skip
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        cols = list(rows[0])
        if p.suffix == ".csv":
            with p.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=cols)
                w.writeheader()
                w.writerows(rows)
        else:
            lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
            p.write_text("\n".join(lines) + "\n")
    return paths


def figure(results: list[dict], path: Path, note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [r["n"] for r in results]
    day = [per_hour(r) * 24 for r in results]
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    full = [(n, d) for n, d, r in zip(ns, day, results, strict=True) if r["hours"] >= 24]
    ext = [(n, d) for n, d, r in zip(ns, day, results, strict=True) if r["hours"] < 24]
    ax.plot(ns, day, "-", color="C0", lw=1)
    if full:
        ax.plot(*zip(*full, strict=True), "o", color="C0", label="model's run, 24 h")
    if ext:
        ax.plot(*zip(*ext, strict=True), "o", mfc="white", color="C0",
                label="model's run, shorter run x 24 h / hours")  # fmt: skip
    cpu = [r.get("run_cpu_s", math.nan) / r["hours"] * 24 for r in results]
    if not all(math.isnan(c) for c in cpu):
        ax.plot(ns, cpu, "s--", color="C1", lw=1, ms=4,
                label="CPU time of the model's run (wall less the waits for a core)")  # fmt: skip
    worker = [worker_cpu(r) / r["hours"] * 24 for r in results]
    if any(w > 0 for w in worker):
        both = [c + w for c, w in zip(cpu, worker, strict=True)]
        ax.plot(ns, both, "^:", color="C2", lw=1, ms=4,
                label="CPU time of the run and its solve worker in all (the second core)")  # fmt: skip
    lo, hi = min(ns), max([*ns, *TARGETS])
    ref = [day[0] * (x / ns[0]) for x in (lo, hi)]
    ax.plot([lo, hi], ref, ":", color="grey", label=r"$\propto N^1$ (through the first size)")
    for n, (t, _) in TARGETS.items():
        ax.plot([n], [t], "x", color="C3", ms=8)
    ax.plot([], [], "x", color="C3", label="issue 12 targets")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("GERs N")
    ax.set_ylabel("time per simulated day, s")
    ax.set_title("ger-abm scale: ring + chords, exact MMPC every 15 min", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.text(0.01, 0.01, note, fontsize=7, color="grey")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def print_profile(path: str, top: int) -> None:
    import pstats

    print(f"  cProfile ({path}), top {top} by tottime:")
    st = pstats.Stats(path)
    st.sort_stats("tottime").print_stats(top)


def print_big(big: list) -> None:
    if big:
        total = sum(mb for _, _, mb in big)
        print(f"  arrays of two axes of n or m (n x n, n x m), {total:.1f} MB in all: "
              + ", ".join(f"{w} {tuple(sh)} {mb:.1f} MB" for w, sh, mb in big))  # fmt: skip


def ints(text: str) -> list[int]:
    return [int(x.replace("_", "")) for x in text.split(",") if x.strip()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10,100,1000", help="N, comma-separated")
    ap.add_argument(
        "--hours", default="24", help="simulated hours: one for all sizes or one per size (24,24,2)"
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs of a small size (median)")
    ap.add_argument(
        "--repeat-under",
        type=float,
        default=60.0,
        help="repeat a size only if its first run took under this, s (process)",
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--blas-threads",
        type=int,
        default=1,
        help="OPENBLAS/OMP/MKL_NUM_THREADS in the children (0: leave as they are)",
    )
    ap.add_argument("--timeout", type=float, default=0, help="a child's limit, s (0: none)")
    ap.add_argument("--out", type=Path, help="the table: .md, .csv, or both (other names)")
    ap.add_argument("--figure", type=Path, help="log-log figure of wall per day against N")
    ap.add_argument("--profile", type=Path, help="cProfile each size's first run into DIR")
    ap.add_argument("--top", type=int, default=15, help="functions listed per profile")
    ap.add_argument("--child", nargs=3, metavar=("N", "HOURS", "SEED"), help=argparse.SUPPRESS)
    ap.add_argument("--profile-to", help=argparse.SUPPRESS)
    ap.add_argument("--workers-to", default="auto", help=argparse.SUPPRESS)
    ap.add_argument("--solve-workers", default="auto", choices=("auto", "0", "1"),
                    help="GridModel(solve_workers=...): the MMPC solve worker (auto: the "
                    "model's default, one from 100 GERs on two CPUs)")  # fmt: skip
    ap.add_argument(
        "--build-only",
        action="store_true",
        help="generate and build each size, no run: time, RSS, n x n / n x m arrays",
    )
    ap.add_argument("--replot", type=Path, metavar="TABLE.csv",
                    help="draw --figure from a table this script wrote (--out), no run")  # fmt: skip
    args = ap.parse_args()
    if args.replot:
        if args.figure is None:
            ap.error("--replot needs --figure")
        figure(table_from_csv(args.replot), args.figure, f"redrawn from {args.replot.name}")
        print(f"figure written to {args.figure}")
        return
    if args.child:
        n, h, s = args.child
        child(int(n), float(h), int(s), args.profile_to, args.build_only,
              None if args.workers_to == "auto" else int(args.workers_to))
        return

    sizes = ints(args.sizes)
    hours = [float(x) for x in args.hours.split(",") if x.strip()]
    if len(hours) == 1:
        hours *= len(sizes)
    if len(hours) != len(sizes):
        ap.error(f"--hours gives {len(hours)} values for {len(sizes)} sizes")
    blas = (f"{args.blas_threads} ({', '.join(BLAS_VARS)} set in the children)"
            if args.blas_threads > 0 else
            "as in this environment: " + ", ".join(f"{v}={os.environ.get(v, 'unset')}"
                                                   for v in BLAS_VARS))  # fmt: skip
    print(f"BLAS threads: {blas}; {os.cpu_count()} CPUs; Python {sys.version.split()[0]}; "
          f"seed {args.seed}; each run in a fresh process")  # fmt: skip
    if args.build_only:
        for n, h in zip(sizes, hours, strict=True):
            b = run_child(n, h, args, None)
            print(f"N = {n:,} ({b['edges']:,} edges), built only: generation {b['gen_s']:.2f} s, "
                  f"build {b['build_s']:.2f} s, process {b['process_s']:.2f} s; RSS after "
                  f"imports {b['rss_imports_mb']:.0f} MB, after the build {b['rss_built_mb']:.0f} "
                  f"MB, peak {b['peak_rss_mb']:.0f} MB", flush=True)  # fmt: skip
            print_big(b["big"])
        return
    results: list[dict] = []
    for n, h in zip(sizes, hours, strict=True):
        prof = None
        if args.profile:
            args.profile.mkdir(parents=True, exist_ok=True)
            prof = str(args.profile / f"scale_{n}.pstats")
        runs = [run_child(n, h, args, prof)]
        if args.repeat > 1 and runs[0]["process_s"] < args.repeat_under:
            runs += [run_child(n, h, args, None) for _ in range(args.repeat - 1)]
        med = median_run(runs)
        results.append(med)
        parts = ", ".join(f"{k} {v:.2f} s" for k, v in med["timings_s"].items()
                          if k != WORKER_CPU)
        rest = med["wall_s"] - sum(med["timings_s"].get(p, 0.0) for p in PARTS)
        print(f"N = {n:,}: {med['edges']:,} edges, {med['masters']} master(s), {med['hours']:g} h; "
              f"model's run {med['wall_s']:.2f} s (median of {len(runs)}; the result built in "
              f"{med['wall_s'] - med.get('engine_wall_s', med['wall_s']):.2f} s of it), build "
              f"{med['gen_s'] + med['build_s']:.2f} s, process {med['process_s']:.2f} s; "
              f"{med['events']:,} events, {med['messages']:,} messages; peak RSS "
              f"{med['peak_rss_mb']:.0f} MB (after imports {med['rss_imports_mb']:.0f}); "
              f"residual {med['residual_kwh']:.2e} kWh; {med['message']}", flush=True)  # fmt: skip
        print(f"  wall by part: {parts}; the rest (the kernel, the processes' plumbing and "
              f"building the result) "
              f"{rest:.2f} s", flush=True)  # fmt: skip
        if med.get("worker"):
            w = med["worker"]
            print(f"  solve worker: {w['taken']:.0f} of {w['submitted']:.0f} problems handed "
                  f"over taken from it, {w.get('ahead', 0):.0f} solved ahead by the run while "
                  f"it waited ({w.get('ahead_s', 0.0):.2f} s), {w['claimed']:.0f} claimed by "
                  f"the run before it got to them, {w['mismatched']:.0f} posed otherwise, "
                  f"{w['to_qps']:.0f} to the QPs; its CPU {w['worker_cpu_s']:.2f} s solving, "
                  f"{w.get('worker_process_cpu_s', 0.0):.2f} s in all, peak RSS "
                  f"{med['worker_rss_mb']:.0f} MB; the run waited {w['wait_s']:.2f} s on it "
                  f"(solving ahead included)", flush=True)  # fmt: skip
        print_big(med["big"])
        if not med["success"]:
            print("  NOTE: the run did not succeed (see the message above)")
        if prof:
            print_profile(prof, args.top)

    print()
    rows = rows_of(results)
    print_table(rows)
    print()
    for r1, r2 in itertools.pairwise(results):
        same = r1["hours"] == r2["hours"]
        what = ("wall" if same else f"wall per simulated hour, {r1['hours']:g} h against "
                f"{r2['hours']:g} h: the first hours' rate is not a day's")  # fmt: skip
        parts = ", ".join(f"{p} {exponent(r1, r2, p):.2f}" for p in PARTS)
        print(f"growth exponent N {r1['n']:,} -> {r2['n']:,} ({what}): "
              f"{exponent(r1, r2):.2f}; by part: {parts}")  # fmt: skip
    for r in results:
        if r["hours"] < 24:
            print(f"N = {r['n']:,} ran {r['hours']:g} h: 24 h extrapolated linearly in "
                  f"simulated time, {per_hour(r) * 24:.0f} s (model's run), "
                  f"{per_hour(r) * 24 / 60:.1f} min")  # fmt: skip
    for n, (t, mb) in TARGETS.items():
        r = next((x for x in results if x["n"] == n), None)
        if r is not None:
            both = r["peak_rss_mb"] + r.get("worker_rss_mb", 0.0)
            print(f"target N = {n:,}: {per_hour(r) * 24:.0f} s per day [<= {t:.0f} s], "
                  f"peak {both:.0f} MB (the run's and its solve worker's) [<= {mb:.0f} MB]"
                  + (" (peak of the shorter run)" if r["hours"] < 24 else ""))  # fmt: skip
    print("build: " + ", ".join(sorted({str(r.get("build", "?")) for r in results})))
    worst = max(r["residual_kwh"] for r in results)
    print(f"largest energy residual {worst:.2e} kWh [target <= 1e-6 at every size]")
    if args.out:
        for p in write_out(rows, args.out):
            print(f"table written to {p}")
    if args.figure:
        figure(results, args.figure, f"seed {args.seed}; BLAS threads {args.blas_threads or 'env'};"
               f" {os.cpu_count()} CPUs")  # fmt: skip
        print(f"figure written to {args.figure}")


if __name__ == "__main__":
    main()
