"""Case 4.1: the MMPC of one master GER, three sub-cases, GA and exact side by side."""

from __future__ import annotations

import csv
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.control import MmpcProblem, MmpcResult, solve_mmpc
from ger_abm.errors import ConfigError, Problems

#: MmpcProblem's field names -> the scenario file's.
_FILE_NAMES = {
    "alpha": "ger.alpha", "p_rn": "ger.p_rn_kw", "p_bn": "ger.p_bn_kw",
    "e_min": "ger.e_min_kwh", "e_max": "ger.e_max_kwh", "eta_ch": "ger.eta_ch",
    "eta_dis": "ger.eta_dis", "dt_h": "ger.dt_h", "p_ref": "profiles.p_ref_kw",
    "p_u_var": "profiles.p_u_var_kw",
}  # fmt: skip


@dataclass(frozen=True)
class MmpcCaseConfig:
    """A validated case-4.1 scenario file."""

    name: str
    title: str
    ports: tuple[str, ...]
    base: dict[str, Any]  # MmpcProblem keyword arguments without e_init
    e_init_kwh: tuple[float, ...]
    methods: tuple[str, ...]
    seed: int
    ga_options: dict[str, int]
    paper: tuple[dict[str, Any], ...]


@dataclass(frozen=True)
class SubcaseRun:
    """One sub-case solved by one method."""

    index: int  # 1-based sub-case number
    method: str
    problem: MmpcProblem
    result: MmpcResult


def _get(p: Problems, table: dict[str, Any], key: str, where: str) -> Any:
    if key not in table:
        p.add(f"{where}.{key}", "<missing>", "is required")
        return None
    return table[key]


def load_mmpc_case(path: str | Path) -> MmpcCaseConfig:
    """Read and validate a case-4.1 TOML file; every problem is reported at once.

    Raises:
        ConfigError: naming each bad field and its value.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError([f"{path}: {exc}"]) from exc
    p = Problems(str(path))
    case = raw.get("case", {})
    ger = raw.get("ger", {})
    prof = raw.get("profiles", {})
    sub = raw.get("subcases", {})
    solver = raw.get("solver", {})
    ports = tuple(_get(p, ger, "ports", "ger") or ())
    base: dict[str, Any] = {
        "alpha": _get(p, ger, "alpha", "ger"),
        "p_rn": _get(p, ger, "p_rn_kw", "ger"),
        "p_bn": _get(p, ger, "p_bn_kw", "ger"),
        "e_min": _get(p, ger, "e_min_kwh", "ger"),
        "e_max": _get(p, ger, "e_max_kwh", "ger"),
        "eta_ch": ger.get("eta_ch", 0.9),
        "eta_dis": ger.get("eta_dis", 0.9),
        "dt_h": ger.get("dt_h", 0.25),
        "p_ref": _get(p, prof, "p_ref_kw", "profiles"),
        "p_u_var": _get(p, prof, "p_u_var_kw", "profiles"),
    }
    e_init = tuple(float(x) for x in (_get(p, sub, "e_init_kwh", "subcases") or ()))
    methods = tuple(solver.get("methods", ["exact", "ga"]))
    for m in methods:
        if m not in ("exact", "ga"):
            p.add("solver.methods", m, "must be 'exact' or 'ga'")
    seed = solver.get("seed", 0)
    if not isinstance(seed, int) or seed < 0:
        p.add("solver.seed", seed, "must be a non-negative integer")
    ga = {k: int(v) for k, v in solver.get("ga", {}).items()}
    if len(e_init) != 2:
        p.add("subcases.e_init_kwh", list(e_init), "must list sub-cases 1 and 2 (3 is computed)")
    p.raise_if_any()
    # Let MmpcProblem check the physics, with the file's field names in the message.
    problems: list[str] = []
    for k, e0 in enumerate(e_init):
        try:
            MmpcProblem(**base, e_init=e0)
        except ConfigError as exc:
            for prob in exc.problems:
                name, _, rest = prob.partition(" = ")
                head = name.split("[")[0].split(".")[0]
                renamed = _FILE_NAMES.get(head, head) + name[len(head) :]
                if head == "e_init":
                    renamed = f"subcases.e_init_kwh[{k}]"
                line = f"{renamed} = {rest}"
                if line not in problems:
                    problems.append(line)
    if problems:
        raise ConfigError(problems, str(path))
    if len(ports) != np.asarray(base["p_ref"]).shape[0]:
        raise ConfigError(
            [f"ger.ports = {list(ports)} must name every row of profiles.p_ref_kw"], str(path)
        )
    return MmpcCaseConfig(
        name=str(case.get("name", path.stem)),
        title=str(case.get("title", path.stem)),
        ports=ports,
        base=base,
        e_init_kwh=e_init,
        methods=methods,
        seed=seed,
        ga_options=ga,
        paper=tuple(raw.get("paper", [])),
    )


def run_mmpc_case(config: MmpcCaseConfig, seed: int | None = None) -> list[SubcaseRun]:
    """Solve the three sub-cases with every configured method.

    Sub-case 3 starts from ``E_init`` of sub-case 2 plus the ``dE_sh`` that the same method
    computed for sub-case 2.
    """
    seed = config.seed if seed is None else seed
    streams = np.random.SeedSequence(seed).spawn(3 * len(config.methods))
    runs: list[SubcaseRun] = []
    for mi, method in enumerate(config.methods):
        e_inits = list(config.e_init_kwh)
        for idx in range(3):
            if idx == 2:
                e_inits.append(e_inits[1] + runs[-1].result.delta_e_sh)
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
