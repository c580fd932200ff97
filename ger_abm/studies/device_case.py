"""Case 4.3: the device model through scripted events, at 1 ms, on the engine's kernel.

The case file is read by :mod:`ger_abm.io.device_toml` (``load_device_case``,
``DeviceCase`` and ``Subcase`` are re-exported here for existing callers).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ger_abm.device.model import DeviceModel
from ger_abm.engine.kernel import Kernel, Priority
from ger_abm.io.device_toml import DeviceCase, Subcase, load_device_case

__all__ = ["DeviceCase", "Subcase", "SubcaseRun", "case_summary", "load_device_case",
           "run_subcase", "voltage_metrics"]  # fmt: skip


@dataclass
class SubcaseRun:
    sub: Subcase
    t_ms: np.ndarray
    u_bus_v: np.ndarray
    p_b_kw: np.ndarray
    p_conv_kw: dict[str, np.ndarray]
    p_u_kw: np.ndarray
    port_v: dict[str, np.ndarray]
    ledger: dict[str, float]
    log: list[tuple[int, str]]
    per_event: list[dict[str, Any]] = field(default_factory=list)


def run_subcase(case: DeviceCase, sub: Subcase, naive: bool = False) -> SubcaseRun:
    """Run one sub-case on the kernel: each event is a kernel event that first advances the
    device to its instant (Priority.INTEGRATION), then acts."""
    dev = DeviceModel(case.spec)
    x0, e0 = dev.x.copy(), dev.e_b_kwh
    kernel = Kernel()
    step = dev.advance_naive if naive else dev.advance

    def fallback() -> None:
        step(kernel.now_ms)
        dev.reroute()

    def act(ev: dict[str, Any]) -> None:
        step(kernel.now_ms)
        if "u_kw" in ev:
            dev.set_u_layer(ev["u_kw"])
        elif "route" in ev:
            dev.set_route(ev["route"], ev["src"], ev["dst"], ev["p_kw"])
        else:
            dev.fail(ev["fault"])
            kernel.call_at(kernel.now_ms + case.detect_ms, Priority.INTEGRATION, fallback)

    def caller(ev: dict[str, Any]) -> Callable[[], None]:
        return lambda: act(ev)

    for ev in sorted(sub.events, key=lambda e: e["t_ms"]):
        kernel.call_at(ev["t_ms"], Priority.INTEGRATION, caller(ev))
    kernel.run(sub.duration_ms)
    step(sub.duration_ms)
    t, x = dev.traced()
    # A 1 ms grid for figures: a jump leaves a constant run (the state had settled).
    grid = np.arange(sub.duration_ms + 1)
    idx = np.searchsorted(t, grid, side="right") - 1
    xg = x[idx]
    p_u = np.zeros(grid.size)
    level = 0.0
    for ev in sorted((e for e in sub.events if "u_kw" in e), key=lambda e: e["t_ms"]):
        p_u[grid >= ev["t_ms"]] = ev["u_kw"]
        level = ev["u_kw"]
    del level
    return SubcaseRun(
        sub=sub, t_ms=grid, u_bus_v=dev.u_bus_v(xg), p_b_kw=xg[:, 2] / 1000.0,
        p_conv_kw={c.name: xg[:, 3 + k] / 1000.0 for k, c in enumerate(dev.conv)},
        p_u_kw=p_u, port_v=dev.port_voltage_v(xg), ledger=dev.ledger_kwh(x0, e0), log=dev.log,
    )  # fmt: skip


def voltage_metrics(run: SubcaseRun, u_rated: float, band: float = 0.01) -> list[dict[str, Any]]:
    """Per event instant: the worst |u_bus - rated| (in %) until the next one, and the time
    after which it stays inside ``band`` (ms)."""
    times = sorted({int(e["t_ms"]) for e in run.sub.events} | {int(t) for t, _ in run.log})
    out = []
    for k, t0 in enumerate(times):
        t1 = times[k + 1] if k + 1 < len(times) else run.sub.duration_ms
        seg = slice(t0, t1 + 1)
        dev = np.abs(run.u_bus_v[seg] - u_rated) / u_rated
        outside = np.flatnonzero(dev > band)
        settle = 0 if outside.size == 0 else int(outside[-1] + 1)
        out.append({"t_ms": t0, "max_deviation_pct": float(100 * dev.max()), "settling_ms": settle,
                    "settled_before_next_event": bool(outside.size == 0 or outside[-1] + 1 < dev.size)})  # fmt: skip
    return out


def case_summary(case: DeviceCase, runs: list[SubcaseRun]) -> dict[str, Any]:
    u = case.spec.bus.v_rated_v
    subs = []
    worst_dev, worst_settle = 0.0, 0
    for r in runs:
        ev = voltage_metrics(r, u)
        r.per_event = ev
        ports = {n: float(100 * np.max(np.abs(v - case.spec.nodes[[m.name for m in case.spec.nodes].index(n)].v_rated_v)
                                      / case.spec.nodes[[m.name for m in case.spec.nodes].index(n)].v_rated_v))
                 for n, v in r.port_v.items()}  # fmt: skip
        worst_dev = max(worst_dev, max(e["max_deviation_pct"] for e in ev))
        worst_settle = max(worst_settle, max(e["settling_ms"] for e in ev))
        subs.append({
            "name": r.sub.name, "title": r.sub.title, "events": ev,
            "u_bus_max_deviation_pct": max(e["max_deviation_pct"] for e in ev),
            "u_bus_settling_ms": max(e["settling_ms"] for e in ev),
            "port_voltage_max_deviation_pct": ports, "energy_kwh": r.ledger,
            "log": [f"{t} ms: {m}" for t, m in r.log],
        })  # fmt: skip
    return {
        "case": case.name, "u_bus_rated_v": u, "c_dc_f": case.spec.c_dc_f,
        "u_bus_max_deviation_pct": worst_dev, "u_bus_settling_ms": worst_settle,
        "energy_residual_kwh": max(abs(s["energy_kwh"]["residual"]) for s in subs),
        "subcases": subs,
    }  # fmt: skip


def summary_json(case: DeviceCase, runs: list[SubcaseRun]) -> dict[str, Any]:
    """The case's ``summary.json``: :func:`case_summary`, the sub-cases planned, and whether
    some did not run (``partial``: a run stopped between them)."""
    return {
        **case_summary(case, runs),
        "partial": len(runs) < len(case.subcases),
        "subcases_planned": [s.name for s in case.subcases],
    }
