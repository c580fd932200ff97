"""Case 4.1 of the paper: the MMPC of a master GER, GA and exact side by side.

Usage:
    python scenarios/case_4_1.py [--config scenarios/case_4_1.toml] [--out runs/case_4_1] [--seed N]

Writes ``summary.json``, ``plans.csv``, ``fig08_subcase1.png`` .. ``fig10_subcase3.png`` and
``fig11_flc_surface.png`` into the output folder (built in a temporary folder, then moved into
place), and prints a table next to the paper's figures.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from ger_abm.control import FuzzyTracker
from ger_abm.errors import ConfigError
from ger_abm.studies.mmpc_case import (
    load_mmpc_case,
    run_mmpc_case,
    summary,
    write_plans_csv,
    write_summary,
)
from viz.mmpc import plot_flc_surface, plot_mmpc_subcase

HERE = Path(__file__).resolve().parent


def _fmt(x: object) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(HERE / "case_4_1.toml"))
    ap.add_argument("--out", default="runs/case_4_1")
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args(argv)
    try:
        config = load_mmpc_case(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seed = config.seed if args.seed is None else args.seed
    runs = run_mmpc_case(config, seed)
    data = summary(config, runs, seed)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    write_summary(data, tmp / "summary.json")
    write_plans_csv(runs, config.ports, tmp / "plans.csv")
    for idx in (1, 2, 3):
        sub = [r for r in runs if r.index == idx]
        title = (
            f"Case 4.1 sub-case {idx}: E_init = {sub[0].problem.e_init:.2f} kWh "
            f"(ours; paper Fig. {7 + idx})"
        )
        fig = tmp / f"fig{7 + idx:02d}_subcase{idx}.png"
        plot_mmpc_subcase(sub[0].problem, [r.result for r in sub], fig, title, config.ports)
    plot_flc_surface(FuzzyTracker(e_bd_kwh=30.0, p_cn_kw=80.0), tmp / "fig11_flc_surface.png")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)

    print(f"{config.title}  (seed {seed}; t_a, t_b 1-based)")
    cols = [
        ("sub", 3),
        ("method", 6),
        ("E_init", 7),
        ("UC_2", 8),
        ("UC_3", 8),
        ("dE_sh", 7),
        ("t_a", 4),
        ("t_b", 4),
        ("time_s", 7),
    ]
    print(" ".join(f"{name:>{width}}" for name, width in cols))
    for row in data["subcases"]:
        print(
            f"{row['subcase']:>3} {row['method']:>6} {row['e_init_kwh']:>7.2f} "
            f"{row['uc'][0]:>8.4f} {row['uc'][1]:>8.4f} {row['delta_e_sh_kwh']:>7.3f} "
            f"{_fmt(row['t_a']):>4} {_fmt(row['t_b']):>4} {row['solve_time_s']:>7.3f}"
        )
    for i, row in enumerate(data["paper"], start=1):
        uc = row.get("uc", [None, None])
        print(
            f"{i:>3} {'paper':>6} {row['e_init_kwh']:>7.2f} {uc[0]:>8.4f} {uc[1]:>8.4f} "
            f"{row['delta_e_sh_kwh']:>7.3f} {_fmt(row.get('t_a')):>4} {_fmt(row.get('t_b')):>4}"
        )
    print(f"wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
