"""Case 4.1: the MMPC of one master GER, three sub-cases, GA and exact side by side.

The case file is read by :mod:`ger_abm.io.mmpc_toml` (``load_mmpc_case`` and
``MmpcCaseConfig`` are re-exported here for existing callers).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.control import MmpcProblem, MmpcResult, solve_mmpc
from ger_abm.io.mmpc_toml import MmpcCaseConfig, load_mmpc_case

__all__ = ["MmpcCaseConfig", "SubcaseRun", "load_mmpc_case", "run_mmpc_case", "summary",
           "write_plans_csv", "write_summary"]  # fmt: skip


@dataclass(frozen=True)
class SubcaseRun:
    """One sub-case solved by one method."""

    index: int  # 1-based sub-case number
    method: str
    problem: MmpcProblem
    result: MmpcResult


def run_mmpc_case(
    config: MmpcCaseConfig,
    seed: int | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> list[SubcaseRun]:
    """Solve the three sub-cases with every configured method (asking ``should_stop``
    before each solve: when it returns True, the solves done so far are returned).

    Sub-case 3 starts from ``E_init`` of sub-case 2 plus the ``dE_sh`` that the same method
    computed for sub-case 2, held in ``[E_min, E_max]``: the shift moves the reference, and
    a buffer's energy cannot leave its bounds (with E_init at a bound, or a shift larger
    than the room before it, the sum would lie outside them).
    """
    seed = config.seed if seed is None else seed
    streams = np.random.SeedSequence(seed).spawn(3 * len(config.methods))
    runs: list[SubcaseRun] = []
    for mi, method in enumerate(config.methods):
        e_inits = list(config.e_init_kwh)
        for idx in range(3):
            if idx == 2:
                e3 = e_inits[1] + runs[-1].result.delta_e_sh
                e_inits.append(min(max(e3, config.base["e_min"]), config.base["e_max"]))
            if should_stop is not None and should_stop():
                return runs
            problem = MmpcProblem(**config.base, e_init=e_inits[idx])
            opts: dict[str, Any] = dict(config.ga_options) if method == "ga" else {}
            rng = np.random.default_rng(streams[3 * mi + idx])
            result = solve_mmpc(problem, method, seed=rng, **opts)  # type: ignore[arg-type]
            runs.append(SubcaseRun(idx + 1, method, problem, result))
    return runs


def summary(config: MmpcCaseConfig, runs: list[SubcaseRun], seed: int) -> dict[str, Any]:
    """The case's ``summary.json``: one entry per sub-case and method (t_a, t_b 1-based)."""

    def one_based(k: int | None) -> int | None:
        return None if k is None else k + 1

    return {
        "case": config.name,
        "seed": seed,
        "subcases": [
            {
                "subcase": r.index,
                "method": r.method,
                "e_init_kwh": r.problem.e_init,
                "uc": [float(u) for u in r.result.uc],
                "delta_e_sh_kwh": r.result.delta_e_sh,
                "t_a": one_based(r.result.t_a),
                "t_b": one_based(r.result.t_b),
                "branch": r.result.branch,
                "objective": r.result.objective,
                "total_objective": r.result.total_objective,
                "success": r.result.success,
                "message": r.result.message,
                "solve_time_s": r.result.solve_time_s,
            }
            for r in runs
        ],
        "paper": list(config.paper),
        "ports": list(config.ports),
    }


def summary_json(config: MmpcCaseConfig, runs: list[SubcaseRun], seed: int) -> dict[str, Any]:
    """The case's ``summary.json``: :func:`summary` and whether sub-case solves are missing
    (``partial``: a run stopped between them)."""
    return {**summary(config, runs, seed), "partial": len(runs) < 3 * len(config.methods)}


def write_plans_csv(runs: list[SubcaseRun], ports: tuple[str, ...], path: Path) -> None:
    """Every plan as rows: sub-case, method, k (1-based), port powers, P_B, E_ref, ME_ref, J."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "subcase",
                "method",
                "k",
                *[f"p_{n}_kw" for n in ports],
                *[f"p_ref_{n}_kw" for n in ports],
                "p_b_kw",
                "e_ref_kwh",
                "me_ref_kwh",
                *[f"j_{n}_kw" for n in ports],
            ]
        )
        for r in runs:
            res = r.result
            for k in range(r.problem.horizon):
                w.writerow(
                    [
                        r.index,
                        r.method,
                        k + 1,
                        *res.p_r[:, k],
                        *r.problem.p_ref[:, k],
                        res.p_b[k],
                        res.e_ref[k],
                        res.me_ref[k],
                        *res.j[:, k],
                    ]
                )


def write_summary(data: dict[str, Any], path: Path) -> None:
    """Write ``summary.json``."""
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
