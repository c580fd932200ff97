"""Benchmark of the control core at the paper's size (2 R-ports x 24 intervals, Table 3).

Prints, in one run:
* exact (Clarabel) solve time: median and max over instances, both stages, with how many
  solves the proof needed, and stage 1 (the proof of (2)) alone;
* GA time and gap to the exact optimum, cold and warm-started from the previous period's plan
  shifted by one interval (the horizon rolls every 15 min);
* FLC evaluations per second on a batch of 10,000: the fast route against scikit-fuzzy.

Targets (issue "Control core"): GA within 2 % of the exact optimum in <= 2 s warm-started;
exact <= 20 ms; fast FLC >= 1,000,000 evaluations/s.

Usage: python benchmarks/bench_control.py [--instances N] [--repeats R]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

from ger_abm.control import FuzzyTracker, MmpcProblem, MmpcResult, shifted_plan, solve_mmpc

TABLE3 = dict(alpha=[0.2, 0.05], p_rn=[160.0, 160.0], e_min=10.0, e_max=40.0, p_bn=80.0)
T = 24


def rolling_instance(
    seed: int, family: str, n: int = 2 * T
) -> tuple[np.ndarray, np.ndarray, float]:
    """``n`` intervals of profiles (48: period 1 is [0, 24), period 2 is [1, 25)).

    ``random``: independent draws every interval (as measured while planning): P_ref uniform
    in [-100, 120] kW, variation N(0, 40 kW).  ``smooth``: daily shapes: P_ref a random
    level and sinusoid, variation two slow sinusoids (amplitudes up to 35 kW) plus N(0, 5 kW).
    """
    rng = np.random.default_rng(seed)
    if family == "random":
        p_ref = np.vstack([rng.uniform(-100, 120, n), rng.uniform(-100, 120, n)])
        p_u_var = rng.normal(0.0, 40.0, n)
    else:
        k = np.arange(n)
        p_ref = np.vstack(
            [
                rng.uniform(-60, 120)
                + rng.uniform(10, 40) * np.sin(2 * np.pi * (k / 48 + rng.uniform()))
                for _ in range(2)
            ]
        )
        p_u_var = (
            rng.uniform(10, 35) * np.sin(2 * np.pi * (k / 24 + rng.uniform()))
            + rng.uniform(0, 15) * np.sin(2 * np.pi * (k / 8 + rng.uniform()))
            + rng.normal(0.0, 5.0, n)
        )
    return p_ref, p_u_var, float(rng.uniform(12, 38))


#: Below this optimum of (2) (kW^2, weighted) every band is met: a relative gap means
#: nothing there, so the absolute one is reported instead.
TINY = 1.0


def gap(value: float, best: float) -> float:
    """Relative gap in % (for optima >= TINY)."""
    return 100.0 * (value - best) / best


def timed_exact(prob: MmpcProblem, repeats: int, **options: object) -> tuple[float, MmpcResult]:
    """(median wall time s, result) of ``repeats`` exact solves of ``prob``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = solve_mmpc(prob, "exact", **options)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), res


def run_family(family: str, args: argparse.Namespace) -> None:
    exact_t, stage1_t, unproven, solves = [], [], 0, []
    fast_t, fast_gap_abs, fast_gap_rel = [], [], []
    cold_t, warm_t, small_t = [], [], []
    cold_gap, warm_gap, small_gap, plain_gap, abs_gaps = [], [], [], [], []
    print(f"-- {family} profiles: {args.instances} rolling instances (period 2 of 2)")
    print(
        f"{'inst':>4} {'exact ms':>9} {'solves':>6} {'proven':>6} {'(2) opt':>10} "
        f"{'cold s':>7} {'cold gap':>9} {'warm s':>7} {'warm gap':>9}"
    )
    for seed in range(args.instances):
        p_ref, p_u_var, e0 = rolling_instance(seed, family)
        prob1 = MmpcProblem(p_ref=p_ref[:, :T], p_u_var=p_u_var[:T], e_init=e0, **TABLE3)
        # Period 1, as the GA would have planned it.
        ga1 = solve_mmpc(prob1, "ga", seed=seed, pop_size=args.pop, n_gen=args.cold_gen)
        prob2 = MmpcProblem(
            p_ref=p_ref[:, 1 : T + 1],
            p_u_var=p_u_var[1 : T + 1],
            e_init=float(ga1.e_ref[0]),
            **TABLE3,
        )
        # Exact: (2) proven optimal (stage 1), then the tie-break (stage 2).
        t_ex, ex = timed_exact(prob2, args.repeats)
        exact_t.append(t_ex)
        solves.append(int(ex.extras["qp_solves"]))  # type: ignore[call-overload]
        t_s1, _ = timed_exact(dataclasses.replace(prob2, tie_break=0.0), args.repeats)
        stage1_t.append(t_s1)
        proven = bool(ex.extras["proven_optimal"])
        unproven += not proven
        # The fast path: the relaxation and one sign-fixed re-solve, no proof.
        t_f, fast = timed_exact(prob2, args.repeats, max_nodes=2)
        fast_t.append(t_f)
        fast_gap_abs.append((fast.objective - ex.objective, ex.objective))
        if ex.objective >= TINY:
            fast_gap_rel.append(gap(fast.objective, ex.objective))
        t0 = time.perf_counter()
        cold = solve_mmpc(prob2, "ga", seed=1000 + seed, pop_size=args.pop, n_gen=args.cold_gen)
        cold_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        warm = solve_mmpc(
            prob2,
            "ga",
            seed=2000 + seed,
            warm_start=shifted_plan(ga1),
            pop_size=args.pop,
            n_gen=args.warm_gen,
        )
        warm_t.append(time.perf_counter() - t0)
        plain = solve_mmpc(
            prob2,
            "ga",
            seed=2000 + seed,
            warm_start=shifted_plan(ga1),
            pop_size=args.pop,
            n_gen=args.warm_gen,
            polish_iter=0,
        )
        # The same small budget without the warm start, to show what the warm start buys.
        t0 = time.perf_counter()
        small = solve_mmpc(prob2, "ga", seed=3000 + seed, pop_size=args.pop, n_gen=args.warm_gen)
        small_t.append(time.perf_counter() - t0)
        assert ex.success and cold.success and warm.success and small.success
        # (2) is what the exact solve proves; the GA minimises (2) plus eps x tie-break.
        best = ex.objective
        assert cold.objective >= ex.extras["lower_bound"] - 1e-5  # type: ignore[operator]
        if proven and best >= TINY:
            cold_gap.append(gap(cold.objective, best))
            warm_gap.append(gap(warm.objective, best))
            small_gap.append(gap(small.objective, best))
            plain_gap.append(gap(plain.objective, best))
            cg, wg = f"{cold_gap[-1]:.3f}%", f"{warm_gap[-1]:.3f}%"
        else:
            abs_gaps.append((cold.objective - best, warm.objective - best))
            cg = f"+{abs_gaps[-1][0]:.3g}"
            wg = f"+{abs_gaps[-1][1]:.3g}"
        print(
            f"{seed:>4} {exact_t[-1] * 1e3:>9.1f} {solves[-1]:>6} {'yes' if proven else 'NO':>6} "
            f"{best:>10.4g} {cold_t[-1]:>7.2f} {cg:>9} {warm_t[-1]:>7.2f} {wg:>9}"
        )

    def stats(v: list[float]) -> str:
        return f"median {np.median(v):.3f} %, max {np.max(v):.3f} %" if v else "n/a"

    ms = np.array(exact_t) * 1e3
    print(
        f"exact (both stages, median of {args.repeats} calls each): median {np.median(ms):.1f} "
        f"ms, max {ms.max():.1f} ms, {int(np.sum(ms <= 20.0))} of {ms.size} within 20 ms; "
        f"(2) proven optimal in {ms.size - unproven} of {ms.size}; solves median "
        f"{np.median(solves):.0f}, max {max(solves)} [target <= 20 ms]"
    )
    print(
        f"exact stage 1 alone (the proof of (2)): median {np.median(stage1_t) * 1e3:.1f} ms, "
        f"max {np.max(stage1_t) * 1e3:.1f} ms"
    )
    n_opt = sum(abs(g) <= max(1e-3, 1e-4 * abs(opt)) for g, opt in fast_gap_abs)
    print(
        f"exact fast path (max_nodes=2 a stage, no proof): median "
        f"{np.median(fast_t) * 1e3:.1f} ms, max {np.max(fast_t) * 1e3:.1f} ms; at the proven "
        f"optimum in {n_opt} of {len(fast_t)}; gap where optimum >= {TINY}: "
        f"{stats(fast_gap_rel)}"
    )
    print(
        f"GA cold (pop {args.pop}, {args.cold_gen} gen): median {np.median(cold_t):.2f} s; "
        f"gap in (2) {stats(cold_gap)}"
    )
    print(
        f"GA warm (pop {args.pop}, {args.warm_gen} gen, previous plan shifted): median "
        f"{np.median(warm_t):.2f} s; gap in (2) {stats(warm_gap)} "
        f"[target <= 2 % in <= 2 s]"
    )
    print(f"GA warm without the compass-search polish: gap in (2) {stats(plain_gap)}")
    print(
        f"GA cold on the warm budget ({args.warm_gen} gen): median {np.median(small_t):.2f} s; "
        f"gap in (2) {stats(small_gap)}"
    )
    if abs_gaps:
        print(
            f"instances with (2) optimum < {TINY} (bands met) or not proven: "
            f"{len(abs_gaps)}; absolute gaps in (2) cold/warm (kW^2): "
            + ", ".join(f"{a:.3g}/{b:.3g}" for a, b in abs_gaps)
        )
    print()


def long_horizons(args: argparse.Namespace) -> None:
    """The exact solve beyond the paper's 24 intervals: how the proof scales."""
    print("-- exact solve at longer horizons (2 ports, Table 3; instances as above, stretched)")
    for t in (48, 96):
        for family in ("smooth", "random"):
            times, solves, proven = [], [], 0
            for seed in range(args.long_instances):
                p_ref, p_u_var, e0 = rolling_instance(seed, family, n=t + 1)
                prob = MmpcProblem(p_ref=p_ref[:, 1:], p_u_var=p_u_var[1:], e_init=e0, **TABLE3)
                t_ex, ex = timed_exact(prob, 1)
                times.append(t_ex * 1e3)
                solves.append(int(ex.extras["qp_solves"]))  # type: ignore[call-overload]
                proven += bool(ex.extras["proven_optimal"])
            print(
                f"T = {t:>3} {family:>6}: median {np.median(times):7.1f} ms, max "
                f"{np.max(times):7.1f} ms; solves median {np.median(solves):.0f}, max "
                f"{max(solves)}; proven {proven} of {len(times)}"
            )
    print()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instances", type=int, default=10)
    ap.add_argument("--cold-gen", type=int, default=300)
    ap.add_argument("--warm-gen", type=int, default=120)
    ap.add_argument("--pop", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3, help="calls timed per exact solve")
    ap.add_argument("--long-instances", type=int, default=8, help="per horizon and family")
    args = ap.parse_args()

    solve_mmpc(MmpcProblem(p_ref=np.ones((2, T)), p_u_var=np.zeros(T), e_init=20.0, **TABLE3),
               "exact")  # fmt: skip  # warm-up of imports and the solver library
    for family in ("smooth", "random"):
        run_family(family, args)
    long_horizons(args)

    flc = FuzzyTracker(e_bd_kwh=30.0, p_cn_kw=80.0)
    rng = np.random.default_rng(0)
    n = 10_000
    de, ma = rng.uniform(-30, 30, n), rng.uniform(0, 1, n)
    flc.np_c(de, ma)
    reps = []
    for _ in range(30):
        t0 = time.perf_counter()
        flc.np_c(de, ma)
        reps.append(time.perf_counter() - t0)
    fast_rate = n / np.median(reps)
    n_ref = 2_000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        flc.np_c_reference(de[:10], ma[:10])  # builds the control system once
        t0 = time.perf_counter()
        ref = flc.np_c_reference(de[:n_ref], ma[:n_ref])
        ref_rate = n_ref / (time.perf_counter() - t0)
    err = np.max(np.abs(ref - flc.np_c(de[:n_ref], ma[:n_ref]))) / flc.p_cn_kw
    print(
        f"FLC fast route: {fast_rate:,.0f} evaluations/s (median of 30 batches of {n:,}) "
        f"[target >= 1,000,000]"
    )
    print(
        f"FLC scikit-fuzzy: {ref_rate:,.0f} evaluations/s (one batch of {n_ref:,}); ratio "
        f"fast/scikit-fuzzy = {fast_rate / ref_rate:,.0f}; "
        f"max difference {err:.2e} x P_cN"
    )


if __name__ == "__main__":
    main()
