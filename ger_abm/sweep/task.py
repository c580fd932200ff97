"""One task of a sweep: a point's scenario run with one seed, as ``ger-abm run`` runs it.

:func:`run_task` is what a Dask worker executes: it builds the scenario from its tables,
runs it (the run without sharing too, where the scenario compares), and returns the same
``summary.json`` that ``ger-abm run`` writes for that file and seed, with the task's wall
time.  A sweep's row is that summary flattened (:func:`flatten`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from typing import Any

from ger_abm.io.scenarios import scenario_from_dict


def run_summary(kind: str, sc: Any, raw: dict[str, Any], seed: int) -> dict[str, Any]:
    """The summary.json of a whole run of scenario ``sc`` (of ``kind``) with ``seed``."""
    if kind == "network":
        from ger_abm.engine import GridModel
        from ger_abm.studies import network_case as nc

        # A sweep runs its runs side by side on the cores: no solve worker per run.
        res = GridModel(sc, seed=seed, solve_workers=0).run()
        compare = bool(raw.get("case", {}).get("compare_without", False))
        off = (GridModel(nc.without_sharing(sc), seed=seed, solve_workers=0).run()
               if compare else None)  # fmt: skip
        return nc.scenario_summary(sc, res, off, seed, compare)
    if kind == "device":
        from ger_abm.studies import device_case

        return device_case.summary_json(sc, [device_case.run_subcase(sc, s) for s in sc.subcases])
    from ger_abm.studies.mmpc_case import run_mmpc_case, summary_json

    return summary_json(sc, run_mmpc_case(sc, seed), seed)


def run_task(raw: dict[str, Any], source: str, seed: int) -> dict[str, Any]:
    """Run a point's scenario (its merged tables ``raw``; ``source`` names its file) with
    ``seed``: ``{"summary": ..., "task_wall_s": ..., "worker": ...}``.  The summary is made
    JSON-plain (as summary.json holds it), so a row compares with a file bit for bit."""
    t0 = time.perf_counter()
    kind, sc = scenario_from_dict(raw, source)
    data = run_summary(kind, sc, raw, seed)
    plain = json.loads(json.dumps(data))
    return {
        "summary": plain,
        "task_wall_s": time.perf_counter() - t0,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


#: Summary fields that measure the machine, not the model: left out when two runs of the
#: same task are compared (everything else must be equal bit for bit).
def is_wall_field(name: str) -> bool:
    last = name.rsplit(".", 1)[-1]
    return last.endswith("wall_s") or last == "solve_time_s" or ".timings_s." in f".{name}."


#: The longest list of tables that :func:`flatten` spreads into columns by position.
MAX_LISTED = 32
#: Lists kept as JSON text whatever they hold: a run's log of events and its faults (their
#: number and fields vary from run to run; by position they would make ragged columns).
AS_TEXT = ("events", "faults")


def _named_tables(value: list[Any]) -> bool:
    """A list of tables each with its own distinct ``name`` (a device case's sub-cases)."""
    names = [v.get("name") for v in value if isinstance(v, dict)]
    return (len(names) == len(value) > 0 and all(isinstance(n, str) and n for n in names)
            and len(set(names)) == len(names))  # fmt: skip


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted keys; a list of tables with distinct names as
    ``key.<name>.field``, other lists of up to :data:`MAX_LISTED` tables as
    ``key.<i>.field``; a non-empty list of numbers stays a list (a Parquet list column);
    any other list (and :data:`AS_TEXT`'s) as JSON text, an empty one as null (so that a
    column keeps one type whether a run's list is empty or not)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            if value:
                out.update(flatten(value, f"{name}."))
            continue
        if isinstance(value, list):
            if not value:
                out[name] = None
            elif key in AS_TEXT:
                out[name] = json.dumps(value)
            elif _named_tables(value):
                out[name] = json.dumps([v["name"] for v in value])
                for v in value:
                    out.update(flatten({k: x for k, x in v.items() if k != "name"},
                                       f"{name}.{v['name']}."))  # fmt: skip
            elif len(value) <= MAX_LISTED and all(isinstance(v, dict) for v in value):
                # A short list of tables (an MMPC case's sub-case solves): by position.
                for i, v in enumerate(value):
                    out.update(flatten(v, f"{name}.{i}."))
            elif all(v is None or (isinstance(v, int | float) and not isinstance(v, bool))
                     for v in value):  # fmt: skip
                out[name] = [None if v is None else float(v) for v in value]
            else:
                out[name] = json.dumps(value)
            continue
        out[name] = value
    return out


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """A flattened summary without its wall-time fields (NaN made comparable)."""
    flat = flatten(summary)
    return {
        k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
        for k, v in flat.items()
        if not is_wall_field(k)
    }
