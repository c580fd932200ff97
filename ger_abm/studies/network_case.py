"""Network runs (case 4.2, the ten-GER day): with sharing and, for comparison, without.

The "without" run is the same scenario, seed and variation draws with every GER's tracking
policy set to ``"none"``.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.engine import NetworkScenario, SimulationResult, simulate


def without_sharing(scenario: NetworkScenario) -> NetworkScenario:
    """The same scenario with every GER's tracking off."""
    gers = tuple(dataclasses.replace(g, tracking="none") for g in scenario.gers)
    return dataclasses.replace(scenario, gers=gers)


def run_pair(
    scenario: NetworkScenario, seed: int | None = None, **kwargs: Any
) -> tuple[SimulationResult, SimulationResult]:
    """(with sharing, without sharing), same seed."""
    return simulate(scenario, seed=seed, **kwargs), simulate(without_sharing(scenario), seed=seed)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def u_bus_deviation_pct(u: dict[str, np.ndarray]) -> np.ndarray:
    """(S, n) %: the largest |u_bus - rated| over each sample, from ``SimulationResult.u_bus``."""
    rated = float(u["u_rated_v"])
    return np.asarray(np.maximum(rated - u["min_v"], u["max_v"] - rated) / rated * 100.0)


def u_bus_summary(res: SimulationResult) -> dict[str, Any]:
    """With the device model on: u_bus's worst deviation (over every GER and second), where,
    and how much of the time it is outside +-1 %."""
    u = res.u_bus
    if u is None or u["t_ms"].size == 0:
        return {}
    dev = u_bus_deviation_pct(u)
    k, i = np.unravel_index(int(np.argmax(dev)), dev.shape)
    return {
        "u_bus_max_deviation_pct": float(dev[k, i]),
        "u_bus_worst_at_ms": int(u["t_ms"][k]),
        "u_bus_worst_ger": res.names[i] if res.names else int(i),
        "u_bus_max_deviation_pct_per_ger": [float(x) for x in dev.max(axis=0)],
        "u_bus_share_of_seconds_outside_1pct": float(np.mean(dev > 1.0)),
        "u_bus_share_of_seconds_outside_5pct": float(np.mean(dev > 5.0)),
        "bus_stored_kwh": float(res.ledger["bus_stored"].sum()),
    }


def run_summary(res: SimulationResult) -> dict[str, Any]:
    """The keys every run's summary holds (and u_bus's, with the device model on)."""
    return {
        **u_bus_summary(res),
        "energy_residual_kwh": res.energy_residual_kwh,
        "events": res.events,
        "wall_s": res.wall_s,
        "sim_ms": res.sim_ms,
        "intervals": int(res.t_ms.size),
        "messages": res.messages,
        "curtailed_kwh": [float(x) for x in res.ledger["curtailed"]],
        "losses_kwh": float(res.ledger["losses"].sum()),
        "timings_s": res.timings_s,
        "success": res.success,
        "message": res.message,
    }


def pair_summary(
    scenario: NetworkScenario, with_: SimulationResult, without: SimulationResult, seed: int
) -> dict[str, Any]:
    """Case 4.2's ``summary.json``."""
    r_with, r_without = rms(with_.delta_e_ref_kwh), rms(without.delta_e_ref_kwh)
    return {
        "case": scenario.name,
        "seed": seed,
        "gers": list(with_.names),
        "edges": [list(e) for e in with_.edges],
        "rms_delta_e_with_kwh": r_with,
        "rms_delta_e_without_kwh": r_without,
        "rms_ratio_with_over_without": r_with / r_without if r_without > 0 else None,
        "max_abs_delta_e_with_kwh": float(np.max(np.abs(with_.delta_e_ref_kwh))),
        "max_abs_delta_e_without_kwh": float(np.max(np.abs(without.delta_e_ref_kwh))),
        "rms_delta_e_with_per_ger_kwh": [rms(c) for c in with_.delta_e_ref_kwh.T],
        "rms_delta_e_without_per_ger_kwh": [rms(c) for c in without.delta_e_ref_kwh.T],
        "mean_abs_mp_c_kw": float(np.mean(np.abs(with_.mp_c_kw))),
        # The run with sharing is the main one; both ledgers must close.
        "energy_residual_kwh": max(with_.energy_residual_kwh, without.energy_residual_kwh),
        "events": with_.events,
        "wall_s": with_.wall_s + without.wall_s,
        "sim_ms": with_.sim_ms,
        **u_bus_summary(with_),
        "with": run_summary(with_),
        "without": run_summary(without),
    }


def write_timeseries_csv(res: SimulationResult, path: Path) -> None:
    """Per-interval arrays, one row per interval, columns ``<quantity>:<GER>`` (units in names)."""
    arrays = res.arrays()
    per_ger = [k for k, v in arrays.items() if v.ndim == 2 and v.shape[1] == len(res.names)]
    per_edge = ["edge_kw", "edge_sched_kw"]
    header = ["t_min"]
    header += [f"{k}:{n}" for k in per_ger for n in res.names]
    header += [f"{k}:{a}-{b}" for k in per_edge for a, b in res.edges]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in range(res.t_ms.size):
            row: list[float] = [res.t_ms[r] / 60_000]
            for k in per_ger:
                row.extend(arrays[k][r])
            for k in per_edge:
                row.extend(arrays[k][r])
            w.writerow(row)
