"""The power-flow check of a SimBench run (pandapower; the data extra).

The paper leaves the grid's power-flow constraints out; this shows whether a dispatch is
feasible on the feeder.  At every 15-min step of the run, the SimBench grid is solved
(``pandapower.runpp``, Newton-Raphson) with:

* each part's loads and generators at their own buses at their SimBench values for the
  step (the forecast; reactive power of the loads as SimBench gives it);
* at each GER's bus, what its R-ports exchange beyond that: ``-(sum of its R-port powers
  into the GER, grid port included) - (its part's net SimBench power)``, i.e. its buffer
  power and the real-time deviations, the mean over the step's five 3-min intervals (from
  the run's ``edge_kw`` and ``ext_kw``), at unity power factor.

So each part injects into the feeder what the GER's ports carry in the run, and the lines
carry the rest.  Per step: the buses' voltage range (the MV buses), the worst line loading
and which line, the transformers' worst loading; in ``summary.json`` under ``power_flow``
(also the steps whose voltages leave SimBench's bus limits ``min_vm_pu``/``max_vm_pu`` or
whose lines exceed 100 %), in ``power_flow.csv`` one row per step, and the figure
``fig_power_flow.png``.
"""

from __future__ import annotations

import copy
import csv
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.errors import Problems
from ger_abm.io import simbench

SLOT_MS = 900_000


def _runpp(net: Any) -> bool:
    import pandapower as pp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, numba=False, init="results", max_iteration=30)
        return True
    except pp.LoadflowNotConverged:
        try:  # from a flat start, as a first solve would
            pp.runpp(net, numba=False, init="flat", max_iteration=50)
            return True
        except pp.LoadflowNotConverged:
            return False


def check(raw: dict[str, Any], res: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The check of run ``res`` of the ``[simbench]`` scenario ``raw``: (the summary, the
    per-step columns)."""
    import pandas as pd

    t_wall = time.perf_counter()
    settings = simbench.read_settings(Problems("simbench"), raw["simbench"])
    assert settings is not None
    options = simbench.read_power_flow(Problems("power_flow"), raw.get("power_flow", {}))
    reference = options["reference"]
    grid = simbench.load_grid(settings.code)
    lay = simbench.layout(grid.tables, settings.gers)
    net = copy.deepcopy(grid.net)
    n = len(lay.ger_bus)
    names = list(res.names)
    if names != lay.names:
        raise ValueError(f"the run's GERs {names} are not the feeder's {lay.names}")
    k0 = int((pd.Timestamp(settings.start) - pd.Timestamp(simbench.YEAR_START)) / pd.Timedelta("15min"))
    t_ms = np.asarray(res.t_ms)
    edge_kw = np.asarray(res.edge_kw, dtype=float)
    ext_kw = np.zeros((t_ms.size, n)) if res.ext_kw is None else np.asarray(res.ext_kw, dtype=float)
    ea = np.array([a for a, _ in res.edges], dtype=int)
    eb = np.array([b for _, b in res.edges], dtype=int)
    into = ext_kw.copy()  # (K, n) kW into each GER through its R-ports
    np.add.at(into.T, ea, edge_kw.T)
    np.subtract.at(into.T, eb, edge_kw.T)
    inj = -into  # what each GER puts into the feeder
    steps = int(t_ms.size // 5)
    per = SLOT_MS // 180_000
    # the step's five intervals (the run's intervals start at 0, 3, 6, ... min)
    inj_step = inj[: steps * per].reshape(steps, per, n).mean(axis=1)
    load_bus = net.load.bus.to_numpy()
    sgen_bus = net.sgen.bus.to_numpy()
    part_of = np.vectorize(lambda b: lay.part.get(int(b), -1))
    load_part, sgen_part = part_of(load_bus), part_of(sgen_bus)
    import pandapower as pp

    first_ger = len(net.sgen)
    for g in range(n):
        pp.create_sgen(net, lay.ger_bus[g], p_mw=0.0, q_mvar=0.0, name=f"GER {names[g]}")
    mv = net.bus.index[net.bus.vn_kv < 100].to_numpy()
    vmin_lim = net.bus.min_vm_pu.reindex(mv).to_numpy(dtype=float) if "min_vm_pu" in net.bus else None
    vmax_lim = net.bus.max_vm_pu.reindex(mv).to_numpy(dtype=float) if "max_vm_pu" in net.bus else None
    cols: dict[str, list[Any]] = {k: [] for k in (
        "t_start_min", "vm_min_pu", "vm_max_pu", "worst_line_loading_pct", "worst_line",
        "trafo_loading_max_pct", "converged", "ger_injection_mw", "feeder_load_mw",
        "feeder_generation_mw", "ref_vm_min_pu", "ref_vm_max_pu", "ref_worst_line_loading_pct")}  # fmt: skip
    outside = overloaded = failed = 0
    ref_counts = {"outside": 0, "overloaded": 0, "failed": 0}

    def limits_broken(vm: np.ndarray) -> bool:
        return vmin_lim is not None and vmax_lim is not None and bool(
            np.any(vm < vmin_lim - 1e-9) or np.any(vm > vmax_lim + 1e-9))  # fmt: skip

    for s in range(steps):
        k = k0 + s
        lp, lq, sp = grid.load_p[k], grid.load_q[k], grid.sgen_p[k]
        net.load["p_mw"] = lp
        net.load["q_mvar"] = lq
        p_sgen = np.concatenate([sp, np.zeros(n)])
        own = np.zeros(n)  # each part's net SimBench power, MW
        np.add.at(own, sgen_part[sgen_part >= 0], sp[sgen_part >= 0])
        np.subtract.at(own, load_part[load_part >= 0], lp[load_part >= 0])
        if reference:  # SimBench's own values, no GER
            net.sgen["p_mw"] = p_sgen
            if _runpp(net):
                vm = net.res_bus.vm_pu.reindex(mv).to_numpy(dtype=float)
                ref_worst = float(net.res_line.loading_percent.max())
                cols["ref_vm_min_pu"].append(float(np.nanmin(vm)))
                cols["ref_vm_max_pu"].append(float(np.nanmax(vm)))
                cols["ref_worst_line_loading_pct"].append(ref_worst)
                ref_counts["outside"] += limits_broken(vm)
                ref_counts["overloaded"] += ref_worst > 100.0
            else:
                ref_counts["failed"] += 1
                for key in ("ref_vm_min_pu", "ref_vm_max_pu", "ref_worst_line_loading_pct"):
                    cols[key].append(float("nan"))
        p_sgen[first_ger:] = inj_step[s] / 1000.0 - own
        net.sgen["p_mw"] = p_sgen
        ok = _runpp(net)
        cols["t_start_min"].append(s * 15)
        cols["converged"].append(ok)
        cols["ger_injection_mw"].append(float(np.sum(inj_step[s]) / 1000.0))
        cols["feeder_load_mw"].append(float(lp.sum()))
        cols["feeder_generation_mw"].append(float(sp.sum()))
        if not ok:
            failed += 1
            for key in ("vm_min_pu", "vm_max_pu", "worst_line_loading_pct", "trafo_loading_max_pct"):
                cols[key].append(float("nan"))
            cols["worst_line"].append("")
            continue
        vm = net.res_bus.vm_pu.reindex(mv).to_numpy(dtype=float)
        load = net.res_line.loading_percent.to_numpy(dtype=float)
        j = int(np.nanargmax(load))
        cols["vm_min_pu"].append(float(np.nanmin(vm)))
        cols["vm_max_pu"].append(float(np.nanmax(vm)))
        cols["worst_line_loading_pct"].append(float(load[j]))
        cols["worst_line"].append(str(net.line.name.iloc[j]))
        cols["trafo_loading_max_pct"].append(float(net.res_trafo.loading_percent.max()))
        if limits_broken(vm):
            outside += 1
        if load[j] > 100.0:
            overloaded += 1
    if not reference:
        for key in ("ref_vm_min_pu", "ref_vm_max_pu", "ref_worst_line_loading_pct"):
            del cols[key]
    arr = {k: np.asarray(v) for k, v in cols.items()}
    summary: dict[str, Any] = {"steps": steps, "not_converged": failed}
    if steps > failed:
        vmin, vmax = arr["vm_min_pu"], arr["vm_max_pu"]
        worst = arr["worst_line_loading_pct"]
        i_lo, i_hi, i_w = int(np.nanargmin(vmin)), int(np.nanargmax(vmax)), int(np.nanargmax(worst))
        summary.update({
            "vm_min_pu": float(vmin[i_lo]), "vm_min_at_min": int(arr["t_start_min"][i_lo]),
            "vm_max_pu": float(vmax[i_hi]), "vm_max_at_min": int(arr["t_start_min"][i_hi]),
            "worst_line_loading_pct": float(worst[i_w]), "worst_line": str(arr["worst_line"][i_w]),
            "worst_line_at_min": int(arr["t_start_min"][i_w]),
            "trafo_loading_max_pct": float(np.nanmax(arr["trafo_loading_max_pct"])),
            "bus_limits_pu": [float(np.nanmin(vmin_lim)) if vmin_lim is not None else None,
                              float(np.nanmax(vmax_lim)) if vmax_lim is not None else None],
            "steps_outside_bus_limits": outside, "steps_line_over_100pct": overloaded,
        })  # fmt: skip
    if reference and steps > ref_counts["failed"]:
        summary["reference"] = {
            "what": "SimBench's own loads and generators at the same steps, no GER",
            "vm_min_pu": float(np.nanmin(arr["ref_vm_min_pu"])),
            "vm_max_pu": float(np.nanmax(arr["ref_vm_max_pu"])),
            "worst_line_loading_pct": float(np.nanmax(arr["ref_worst_line_loading_pct"])),
            "steps_outside_bus_limits": ref_counts["outside"],
            "steps_line_over_100pct": ref_counts["overloaded"],
            "not_converged": ref_counts["failed"],
        }
    summary["per_step"] = {
        "t_start_min": [int(x) for x in arr["t_start_min"]],
        "vm_min_pu": [_num(x) for x in arr["vm_min_pu"]],
        "vm_max_pu": [_num(x) for x in arr["vm_max_pu"]],
        "worst_line_loading_pct": [_num(x) for x in arr["worst_line_loading_pct"]],
    }
    summary["wall_s"] = round(time.perf_counter() - t_wall, 3)
    summary["how"] = ("pandapower runpp at every 15-min step: each part's loads and generators "
                      "at their SimBench values, each GER's bus the rest of its R-ports' exchange")  # fmt: skip
    return summary, arr


def _num(x: Any) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def write_csv(arr: dict[str, np.ndarray], path: Path) -> None:
    keys = list(arr)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for i in range(len(arr[keys[0]])):
            w.writerow([arr[k][i].item() if hasattr(arr[k][i], "item") else arr[k][i] for k in keys])


def figure(arr: dict[str, np.ndarray], summary: dict[str, Any], path: Path, title: str) -> None:
    """Voltage range and worst line loading per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_h = arr["t_start_min"] / 60.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
    a1.fill_between(t_h, arr["vm_min_pu"], arr["vm_max_pu"], step="post", alpha=0.4,
                    label="MV bus voltages (min to max)")  # fmt: skip
    if "ref_vm_min_pu" in arr:
        a1.step(t_h, arr["ref_vm_min_pu"], where="post", color="0.4", ls=":", lw=1,
                label="without GERs (SimBench's values)")  # fmt: skip
        a1.step(t_h, arr["ref_vm_max_pu"], where="post", color="0.4", ls=":", lw=1)
        a2.step(t_h, arr["ref_worst_line_loading_pct"], where="post", color="0.4", ls=":", lw=1,
                label="worst line without GERs")  # fmt: skip
    lim = summary.get("bus_limits_pu") or [None, None]
    for v in lim:
        if v is not None:
            a1.axhline(v, color="C3", ls="--", lw=1)
    a1.set_ylabel("voltage (p.u.)")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title(title)
    a2.step(t_h, arr["worst_line_loading_pct"], where="post", label="worst line")
    a2.step(t_h, arr["trafo_loading_max_pct"], where="post", label="transformers")
    a2.axhline(100.0, color="C3", ls="--", lw=1)
    a2.set_ylabel("loading (%)")
    a2.set_xlabel("time since the start (h)")
    a2.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_check(raw: dict[str, Any], res: Any, folder: Path, name: str) -> dict[str, Any]:
    """The check, its CSV and its figure in the run's folder; the summary's entry."""
    summary, arr = check(raw, res)
    write_csv(arr, folder / "power_flow.csv")
    if summary["steps"] > summary["not_converged"]:
        figure(arr, summary, folder / "fig_power_flow.png", f"{name}: power flow at every 15-min step")
    return summary
