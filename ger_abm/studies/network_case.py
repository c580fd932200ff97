"""Network runs (case 4.2, the ten-GER day): with sharing and, for comparison, without.

The "without" run is the same scenario, seed and variation draws with every GER's tracking
policy set to ``"none"``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.engine import TRACKING_PERIOD_MS, NetworkScenario, SimulationResult, simulate
from ger_abm.engine.recorder import COLUMNS, Column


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


def _partial(res: SimulationResult) -> bool:
    return bool(res.partial)


def _failures(res: SimulationResult) -> list[dict[str, Any]]:
    return [dict(f) for f in res.mmpc_failures]


def run_summary(res: SimulationResult) -> dict[str, Any]:
    """The keys every run's summary holds (and u_bus's, with the device model on).

    ``partial`` is True when the run was stopped early (a signal): its results then hold the
    intervals completed by ``stopped_at_ms``.  ``success``: the run reached its end and
    every MMPC solve succeeded (but those a solver fault made fail); ``mmpc_failures``
    lists the solves that did not.  ``kernel_events``: events the kernel scheduled.
    ``faults``: each fault with its window and the response taken; ``invariants``: each
    check, how often, its violations and worst value; ``events``: what happened (faults,
    responses, protections, trips, invariant violations) with times and GERs
    (:class:`~ger_abm.engine.SimulationResult`).
    ``network`` and ``plans``: see :class:`~ger_abm.engine.SimulationResult`."""
    partial = _partial(res)
    failures = _failures(res)
    return {
        "partial": partial,
        **({"stopped_at_ms": res.sim_ms} if partial else {}),
        "success": res.success,
        "message": res.message,
        "mmpc_failure_count": len(failures),
        "mmpc_failures": failures,
        **u_bus_summary(res),
        "energy_residual_kwh": res.energy_residual_kwh,
        "kernel_events": res.events,
        # Faults and what the model did; every invariant checked while running.
        "faults": [dict(f) for f in res.faults],
        "invariants": res.invariants,
        "events": [dict(e) for e in res.event_log],
        "wall_s": res.wall_s,
        "sim_ms": res.sim_ms,
        "intervals": int(res.t_ms.size),
        "messages": res.messages,
        # What a timing study reads: messages per kind, delays, exchanges, plans.
        "network": res.network,
        "plans": res.plans,
        "curtailed_kwh": [float(x) for x in res.ledger["curtailed"]],
        "losses_kwh": float(res.ledger["losses"].sum()),
        "timings_s": res.timings_s,
    }


def pair_summary(
    scenario: NetworkScenario,
    with_: SimulationResult,
    without: SimulationResult | None,
    seed: int,
) -> dict[str, Any]:
    """Case 4.2's ``summary.json``: the run with sharing against the one without.

    An interrupted pair is ``partial``: stopped during the first run, ``without`` is None
    (it never started) and there is no comparison; stopped during the second, the run with
    sharing is whole and the comparison covers the intervals both runs completed
    (``compared_intervals``, up to ``stopped_at_ms``)."""
    partial = _partial(with_) or (without is not None and _partial(without))
    head: dict[str, Any] = {
        "case": scenario.name,
        "seed": seed,
        "gers": list(with_.names),
        "edges": [list(e) for e in with_.edges],
        "partial": bool(partial),
    }
    if partial:
        head["stopped_at_ms"] = (with_ if without is None else without).sim_ms
    head["success"] = bool(with_.success and (without is not None and without.success))
    failures = [*_failures(with_), *(_failures(without) if without is not None else [])]
    head["mmpc_failure_count"] = len(failures)
    compare: dict[str, Any] = {}
    if without is not None:
        k = min(with_.t_ms.size, without.t_ms.size)
        d_with, d_without = with_.delta_e_ref_kwh[:k], without.delta_e_ref_kwh[:k]
        r_with, r_without = rms(d_with), rms(d_without)
        compare = {
            "compared_intervals": k,
            "rms_delta_e_with_kwh": r_with,
            "rms_delta_e_without_kwh": r_without,
            "rms_ratio_with_over_without": r_with / r_without if r_without > 0 else None,
            "max_abs_delta_e_with_kwh": float(np.max(np.abs(d_with))),
            "max_abs_delta_e_without_kwh": float(np.max(np.abs(d_without))),
            "rms_delta_e_with_per_ger_kwh": [rms(c) for c in d_with.T],
            "rms_delta_e_without_per_ger_kwh": [rms(c) for c in d_without.T],
        }
    return {
        **head,
        **compare,
        "mean_abs_mp_c_kw": float(np.mean(np.abs(with_.mp_c_kw))),
        # The run with sharing is the main one; both ledgers must close.
        "energy_residual_kwh": max(
            with_.energy_residual_kwh, without.energy_residual_kwh if without else 0.0
        ),
        "kernel_events": with_.events,
        "wall_s": with_.wall_s + (without.wall_s if without else 0.0),
        "sim_ms": with_.sim_ms,
        **u_bus_summary(with_),
        "with": run_summary(with_),
        "without": run_summary(without) if without is not None else None,
    }


def scenario_summary(
    scenario: NetworkScenario,
    res: SimulationResult,
    without: SimulationResult | None,
    seed: int,
    compare: bool,
) -> dict[str, Any]:
    """A network run's ``summary.json``: :func:`pair_summary` for a scenario with
    ``compare_without``, else the run's own (:func:`run_summary` plus its RMS dE_ref)."""
    if compare:
        return pair_summary(scenario, res, without, seed)
    return {
        "case": scenario.name,
        "seed": seed,
        "gers": list(res.names),
        "edges": [list(e) for e in res.edges],
        **run_summary(res),
        "rms_delta_e_kwh": float(np.sqrt(np.mean(res.delta_e_ref_kwh**2))),
    }


@dataclass(frozen=True)
class Quantity:
    """One per-interval quantity of a network run, as written to ``timeseries.csv``.

    Attributes:
        array: its name in ``arrays.npz`` (a recorded column, or ``soc``).
        per: ``"ger"`` (a column per GER, ``<quantity>:<GER>``), ``"edge"`` (a column per
            edge, ``<quantity>:<a>-<b>``) or ``"interval"`` (one column, ``<quantity>``).
        unit: ``kWh``, ``kW``, ``1``, ...
        description: what it is and when in the interval it is taken.
    """

    array: str
    per: str
    unit: str
    description: str


#: When a recorded column is taken (:attr:`ger_abm.engine.recorder.Column.at`).
AT = {
    "start": "at the interval's start",
    "tracking": "at the GER's tracking instant (the interval's start with synchronised clocks)",
    "end": "at the interval's end (a mean: over the interval)",
}
#: CSV names that differ from the array's, to say when a value is taken.
CSV_NAMES = {"e_b_kwh": "e_b_end_kwh"}
SOC = Quantity("soc", "ger", "1",
               "state of charge (E_B - E_min)/(E_max - E_min) at the interval's end")  # fmt: skip


def quantities(columns: tuple[Column, ...] = COLUMNS) -> dict[str, Quantity]:
    """The CSV's quantities by column prefix, in column order, from the recorded columns'
    metadata (the engine's :data:`~ger_abm.engine.recorder.COLUMNS`, or a model's own):
    never from the arrays' shapes.  ``t_ms`` becomes ``t_start_min``/``t_end_min``;
    ``soc_end`` follows ``e_b_end_kwh``."""
    out: dict[str, Quantity] = {}
    for c in columns:
        if c.name == "t_ms":
            continue
        out[CSV_NAMES.get(c.name, c.name)] = Quantity(c.name, c.per, c.unit, f"{c.what}, {AT[c.at]}")
        if c.name == "e_b_kwh":
            out["soc_end"] = SOC
    return out


#: The quantities of a run with the engine's columns.  The README's table is checked
#: against it.
QUANTITIES: dict[str, Quantity] = quantities()

#: The two time columns of ``timeseries.csv``: each row is the interval [start, end).
TIME_COLUMNS = {
    "t_start_min": "the interval's start, minutes since the start of the run",
    "t_end_min": "the interval's end (start + 3 min)",
}


def npz_units(columns: tuple[Column, ...] = COLUMNS) -> dict[str, dict[str, str]]:
    """``arrays.npz``'s ``units_json``: per array, its unit, ``per`` and description."""
    out = {c.name: {"unit": c.unit, "per": c.per, "at": c.at, "description": c.what}
           for c in columns}  # fmt: skip
    out.setdefault("soc", {"unit": SOC.unit, "per": SOC.per, "at": "end",
                           "description": SOC.description})  # fmt: skip
    return out


def edge_names(res: SimulationResult) -> list[str]:
    """``<a>-<b>`` per edge, with the GERs' names (power > 0 into ``<a>``)."""
    return [f"{res.names[a]}-{res.names[b]}" for a, b in res.edges]


def csv_columns(
    names: tuple[str, ...],
    edges: tuple[tuple[int, int], ...],
    columns: tuple[Column, ...] = COLUMNS,
) -> list[str]:
    """The header of ``timeseries.csv`` for these GER names, edges (agent-index pairs) and
    recorded columns.

    Raises ValueError when two columns would carry the same name (GER names that make
    ``<a>-<b>`` ambiguous, or repeated names)."""
    enames = [f"{names[a]}-{names[b]}" for a, b in edges]
    header = list(TIME_COLUMNS)
    for key, q in quantities(columns).items():
        if q.per == "interval":
            header.append(key)
        else:
            header += [f"{key}:{x}" for x in (names if q.per == "ger" else enames)]
    seen: set[str] = set()
    for col in header:
        if col in seen:
            raise ValueError(
                f"column {col!r} would appear twice in timeseries.csv: give the GERs distinct "
                "names, without '-' or ':'"
            )
        seen.add(col)
    return header


def soc(res: SimulationResult) -> np.ndarray:
    """(K, n) state of charge at each interval's end: ``(E_B - E_min) / (E_max - E_min)``."""
    if res.e_min_kwh is None or res.e_max_kwh is None:
        return np.full_like(res.e_b_kwh, np.nan)
    return np.asarray((res.e_b_kwh - res.e_min_kwh) / (res.e_max_kwh - res.e_min_kwh))


def npz_arrays(res: SimulationResult, columns: tuple[Column, ...] = COLUMNS) -> dict[str, np.ndarray]:
    """What ``arrays.npz`` holds: every recorded column, ``soc``, the names
    (``ger_names``; ``edge_names`` ``<a>-<b>``, ``edge_a``/``edge_b`` indices into
    ``ger_names``) and ``units_json`` (a JSON string: array -> unit, per, at, description)."""
    out = {k: v for k, v in res.arrays().items() if v is not None}
    out.setdefault("soc", soc(res))
    out["ger_names"] = np.array(res.names, dtype=str)
    out["edge_names"] = np.array(edge_names(res), dtype=str)
    out["edge_a"] = np.array([a for a, _ in res.edges], dtype=np.int64)
    out["edge_b"] = np.array([b for _, b in res.edges], dtype=np.int64)
    out["units_json"] = np.array(json.dumps(npz_units(columns)))
    return out


def _table(
    res: SimulationResult, columns: tuple[Column, ...] = COLUMNS
) -> tuple[list[str], np.ndarray, list[tuple[Quantity, np.ndarray]]]:
    """What ``timeseries.csv`` and ``timeseries.parquet`` hold: the header, the (K, 2)
    int64 interval starts and ends in minutes, and per quantity its (K, width) float64
    block, in column order."""
    header = csv_columns(res.names, res.edges, columns)
    arrays = res.arrays()
    arrays.setdefault("soc", soc(res))
    k, width = res.t_ms.size, {"ger": len(res.names), "edge": len(res.edges), "interval": 1}
    blocks = []
    for q in quantities(columns).values():
        a = arrays.get(q.array)
        if a is None:
            raise ValueError(f"the run has no column {q.array!r} to write")
        blocks.append((q, np.asarray(a, dtype=float).reshape(k, width[q.per])))
    t0 = np.asarray(res.t_ms, dtype=np.int64).reshape(k)
    times = np.stack([t0 // 60_000, (t0 + TRACKING_PERIOD_MS) // 60_000], axis=1)
    return header, times, blocks


def write_timeseries_csv(
    res: SimulationResult, path: Path, columns: tuple[Column, ...] = COLUMNS
) -> None:
    """One row per 3-min interval: ``t_start_min``, ``t_end_min``, then the quantities of
    :func:`quantities` (the recorded ``columns``' metadata), ``<quantity>:<GER>``,
    ``<quantity>:<a>-<b>`` or ``<quantity>`` (see the README)."""
    header, times, blocks = _table(res, columns)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in range(times.shape[0]):
            row: list[float] = times[r].tolist()
            for _, c in blocks:
                row.extend(c[r].tolist())
            w.writerow(row)


def write_timeseries_parquet(
    res: SimulationResult,
    path: Path,
    columns: tuple[Column, ...] = COLUMNS,
    *,
    case: str | None = None,
    seed: int | None = None,
) -> None:
    """``timeseries.csv``'s table as Parquet: the same columns, names, order and values
    (``t_start_min``/``t_end_min`` int64, the rest float64), each field's metadata its
    ``unit``, ``description``, ``quantity``, ``per`` and the GER or edge it is for; the
    schema's metadata ``case`` and ``seed`` when given.  ``pandas.read_parquet(path)``
    reads it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    header, times, blocks = _table(res, columns)
    enames = edge_names(res)
    fields, data = [], []
    for j, name in enumerate(TIME_COLUMNS):
        meta = {"unit": "min", "description": TIME_COLUMNS[name], "quantity": name,
                "per": "interval"}  # fmt: skip
        fields.append(pa.field(name, pa.int64(), nullable=False, metadata=meta))
        data.append(pa.array(times[:, j], type=pa.int64()))
    for q, block in blocks:
        who: list[str | None] = [None]  # one column, for the interval
        if q.per != "interval":
            who = list(res.names if q.per == "ger" else enames)
        for j, x in enumerate(who):
            key = header[len(fields)]
            meta = {"unit": q.unit, "description": q.description,
                    "quantity": key.split(":", 1)[0], "per": q.per}  # fmt: skip
            if x is not None:
                meta[q.per] = x  # the GER's or edge's name
            fields.append(pa.field(key, pa.float64(), metadata=meta))
            data.append(pa.array(block[:, j], type=pa.float64()))
    assert [f.name for f in fields] == header
    schema_meta = {k: str(v) for k, v in (("case", case), ("seed", seed)) if v is not None}
    table = pa.Table.from_arrays(data, schema=pa.schema(fields, metadata=schema_meta or None))
    pq.write_table(table, path)
