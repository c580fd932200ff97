"""Figures of a network run: the tracking case (paper Fig. 13), the day's overview, the
topology (Fig. 12) and the DC-bus voltages, from simulation results.

Every figure is titled with the scenario and the seed (``label``, e.g. ``"case_4_2, seed
42"``), every axis names its quantity and unit, and no legend sits on the data: the GERs'
legend is outside the axes, and a network of more than :data:`LINES_MAX` GERs is drawn as
its minimum, mean and maximum with the focus GERs (largest RMS dE_ref) on top.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ger_abm.engine import SimulationResult
from ger_abm.engine.recorder import by_edge
from ger_abm.io.recording import (
    fit_positions,
    focus_gers,
    node_positions,
    soc_of,
    worst_u_bus_ger,
)
from ger_abm.studies.network_case import u_bus_deviation_pct

#: Up to this many GERs a panel draws one line per GER; above, the min-max band, the mean
#: and the focus GERs.
LINES_MAX = 12


def _title(fig: Any, what: str, label: str | None) -> None:
    fig.suptitle(f"{label}: {what}" if label else what, fontsize=11)


def _colours(n: int) -> list[Any]:
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _per_ger(ax: Any, x: np.ndarray, data: np.ndarray, names: tuple[str, ...],
             focus: tuple[int, ...], lw: float = 0.9) -> None:  # fmt: skip
    """One line per GER (a small network) or the band, mean and focus GERs (a large one)."""
    if len(names) <= LINES_MAX:
        for i, (name, c) in enumerate(zip(names, _colours(len(names)), strict=True)):
            ax.plot(x, data[:, i], lw=lw, color=c, label=name)
        return
    ax.fill_between(x, data.min(axis=1), data.max(axis=1), color="0.85", label="min-max of the GERs")
    ax.plot(x, data.mean(axis=1), color="k", lw=1.2, label="mean of the GERs")
    for i, c in zip(focus, _colours(len(focus)), strict=True):
        ax.plot(x, data[:, i], lw=lw, color=c, label=names[i])


def _legend_outside(fig: Any, ax: Any, ncol: int = 1) -> None:
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=8, ncol=ncol, frameon=False)


def plot_fig13(with_: SimulationResult, without: SimulationResult, path: str | Path,
               label: str | None = None) -> Path:  # fmt: skip
    """Fig. 13: (a) dP, (b) MP_c, (c) dE_ref without sharing, (d) dE_ref with FLC + FCS,
    (e) what sharing changed: the network's RMS dE_ref with and without, and per GER
    |dE_ref| without minus with, (f) the emergency factor m_a of every GER as a colour
    map (the lines of (f) would lie on one another); against the interval."""
    k = np.arange(1, with_.t_ms.size + 1)
    names = with_.names
    focus = focus_gers(with_)
    fig, axes = plt.subplots(3, 2, figsize=(13, 10.5), sharex=True, layout="constrained")
    panels = [
        (axes[0, 0], "(a) real-time variation dP", "dP (kW)", with_.dp_kw),
        (axes[0, 1], "(b) compensation carried out MP_c (> 0: sent)", "MP_c (kW)", with_.mp_c_kw),
        (axes[1, 0], "(c) ΔE_ref without sharing", "ΔE_ref (kWh)", without.delta_e_ref_kwh),
        (axes[1, 1], "(d) ΔE_ref with FLC + FCS", "ΔE_ref (kWh)", with_.delta_e_ref_kwh),
    ]
    for ax, title, ylabel, data in panels:
        _per_ger(ax, k, np.asarray(data), names, focus)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    lim = max(np.abs(without.delta_e_ref_kwh).max(), np.abs(with_.delta_e_ref_kwh).max()) * 1.05
    for ax in (axes[1, 0], axes[1, 1]):
        ax.set_ylim(-lim, lim)
    ax = axes[2, 0]
    rms_w_k = np.sqrt(np.mean(with_.delta_e_ref_kwh**2, axis=1))
    rms_wo_k = np.sqrt(np.mean(without.delta_e_ref_kwh**2, axis=1))
    ax.fill_between(k, rms_w_k, rms_wo_k, where=rms_wo_k >= rms_w_k, color="tab:green",
                    alpha=0.25, label="sharing lowers it")  # fmt: skip
    ax.fill_between(k, rms_w_k, rms_wo_k, where=rms_wo_k < rms_w_k, color="tab:red",
                    alpha=0.25, label="sharing raises it")  # fmt: skip
    ax.plot(k, rms_wo_k, color="0.3", lw=1.4, ls="--", label="RMS without sharing")
    ax.plot(k, rms_w_k, color="k", lw=1.6, label="RMS with FLC + FCS")
    ax.set_title("(e) what sharing changed: RMS of ΔE_ref over the GERs", fontsize=10)
    ax.set_ylabel("RMS ΔE_ref (kWh)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=2, frameon=False)
    ax.grid(alpha=0.3)
    ax = axes[2, 1]
    img = ax.imshow(np.asarray(with_.m_a).T, aspect="auto", cmap="viridis", vmin=0, vmax=1,
                    interpolation="nearest", extent=(0.5, k[-1] + 0.5, len(names) - 0.5, -0.5))  # fmt: skip
    ax.set_yticks(range(len(names)), names if len(names) <= 20 else [""] * len(names),
                  fontsize=7)  # fmt: skip
    ax.set_ylabel("GER")
    ax.set_title("(f) emergency factor m_a of each GER", fontsize=10)
    fig.colorbar(img, ax=ax, label="m_a (1)", pad=0.01)
    for ax in axes[-1]:
        ax.set_xlabel("interval k (3 min each)")
    _legend_outside(fig, axes[0, 0])
    rms_w = float(np.sqrt(np.mean(with_.delta_e_ref_kwh**2)))
    rms_wo = float(np.sqrt(np.mean(without.delta_e_ref_kwh**2)))
    _title(fig, f"tracking of {len(names)} GERs (ours; paper Fig. 13): RMS ΔE_ref "
           f"{rms_w:.2f} kWh with sharing, {rms_wo:.2f} kWh without", label)  # fmt: skip
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_day(res: SimulationResult, path: str | Path, label: str | None = None) -> Path:
    """The run's overview: SOC, buffer energy E_B, buffer power P_B and dE_ref of every
    GER (or the band, mean and focus GERs of a large network) against time."""
    t_h = (res.t_ms + 180_000) / 3.6e6  # each interval's end
    soc = soc_of(res)
    rows = [("E_B (kWh)", res.e_b_kwh), ("P_B, > 0 discharging (kW)", res.p_b_kw),
            ("ΔE_ref (kWh)", res.delta_e_ref_kwh)]  # fmt: skip
    if soc is not None:
        rows.insert(0, ("SOC (1)", soc))
    fig, axes = plt.subplots(len(rows), 1, figsize=(12, 2.6 * len(rows) + 0.8), sharex=True,
                             layout="constrained")  # fmt: skip
    focus = focus_gers(res)
    for ax, (ylabel, data) in zip(axes, rows, strict=True):
        _per_ger(ax, t_h, np.asarray(data), res.names, focus, lw=0.8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (h)")
    _legend_outside(fig, axes[0])
    _title(fig, f"overview of {len(res.names)} GERs over {res.sim_ms / 3.6e6:g} h", label)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------- topology


def _overlaps(boxes: list[Any], box: Any) -> bool:
    return any(box.overlaps(b) for b in boxes)


def draw_topology(ax: Any, res: SimulationResult, masters: tuple[int, ...] = (),
                  positions: np.ndarray | None = None, cax: Any = None) -> list[Any]:  # fmt: skip
    """The network on ``ax`` as the recording draws it: the same fixed positions, nodes
    coloured by the run's mean SOC, links as wide as their mean |power|, each labelled
    with its mean power (kW, into its first GER) and the messages it lost, placed along
    the link where it overlaps no other label or node.  Returns the label artists."""
    mapped = getattr(res, "positions", None)
    if positions is None and mapped is not None:
        positions = fit_positions(mapped)  # the scenario's map, as the recording's
    xy = node_positions(len(res.names), res.edges) if positions is None else positions
    xy = np.asarray(xy, dtype=float)
    p = np.asarray(res.edge_kw, dtype=float)
    mean = p.mean(axis=0) if p.size else np.zeros(len(res.edges))
    top = float(np.abs(mean).max()) or 1.0
    log = res.message_log
    lost = np.zeros(len(res.edges), dtype=int)
    if log is not None and log["kind"].size:
        bad = log["delay_ms"] < 0
        if "status" in log:
            bad &= log["status"] != "in_flight"
        per_edge = by_edge(log["src"], log["dst"], np.flatnonzero(bad), res.edges,
                           len(res.names))  # (work ~ messages, not x links)  # fmt: skip
        lost[:] = [mine.size for mine in per_edge]
    cmap = plt.get_cmap("Oranges")
    for k, (a, b) in enumerate(res.edges):
        s = abs(mean[k]) / top
        ax.plot(*zip(xy[a], xy[b], strict=True), color=cmap(0.3 + 0.7 * s), lw=1.0 + 6.0 * s,
                solid_capstyle="round", zorder=1)  # fmt: skip
    soc = soc_of(res)
    colour = soc.mean(axis=0) if soc is not None else np.full(len(res.names), 0.5)
    small = len(res.names) <= 40
    size = 900 if small else max(10.0, 9000.0 / len(res.names))
    sc = ax.scatter(xy[:, 0], xy[:, 1], s=size, c=colour, cmap="viridis", vmin=0, vmax=1,
                    edgecolors=["tab:red" if i in masters else "k" for i in range(len(res.names))],
                    linewidths=[3.0 if i in masters else 0.8 for i in range(len(res.names))],
                    zorder=3)  # fmt: skip
    if cax is not None:
        ax.figure.colorbar(sc, cax=cax, label="mean SOC over the run (1)")
    texts = []
    if small:
        for i, name in enumerate(res.names):
            texts.append(ax.text(*xy[i], name, ha="center", va="center", fontsize=7.5, zorder=4,
                                 color="w" if colour[i] < 0.6 else "k"))  # fmt: skip
    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    # Node discs in display space (squares around them), so no label sits on a node.
    r_px = np.sqrt(size) / 2 * fig.dpi / 72
    disp = ax.transData.transform(xy)
    from matplotlib.transforms import Bbox

    taken = [Bbox.from_extents(x - r_px, y - r_px, x + r_px, y + r_px) for x, y in disp]
    if not small:
        return texts
    labels = []
    for k, (a, b) in enumerate(res.edges):
        text = f"{mean[k]:+.0f} kW" + (f"\n{lost[k]} lost" if lost[k] else "")
        placed = None
        for f in (0.5, 0.38, 0.62, 0.28, 0.72, 0.2, 0.8):
            at = xy[a] + f * (xy[b] - xy[a])
            t = ax.text(*at, text, ha="center", va="center", fontsize=7, zorder=5,
                        color="tab:red" if lost[k] else "k",
                        bbox={"boxstyle": "round,pad=0.15", "fc": "w", "ec": "none", "alpha": 0.9})  # fmt: skip
            box = t.get_window_extent(renderer).expanded(1.05, 1.1)
            if not _overlaps(taken, box):
                placed = (t, box)
                break
            t.remove()
        if placed is None:  # nowhere free: the middle, and the test reports it
            t = ax.text(*(xy[a] + 0.5 * (xy[b] - xy[a])), text, ha="center", va="center",
                        fontsize=7, zorder=5, bbox={"boxstyle": "round,pad=0.15", "fc": "w",
                                                    "ec": "none", "alpha": 0.9})  # fmt: skip
            placed = (t, t.get_window_extent(renderer))
        taken.append(placed[1])
        labels.append(placed[0])
    return texts + labels


def plot_topology(res: SimulationResult, path: str | Path, masters: tuple[int, ...] = (),
                  label: str | None = None, positions: np.ndarray | None = None) -> Path:  # fmt: skip
    """Fig. 12: the network as the recording's picture draws it (:func:`draw_topology`)."""
    # A fixed layout: the labels are placed where they overlap nothing, in the final frame.
    fig = plt.figure(figsize=(8.5, 7.5))
    ax = fig.add_axes((0.02, 0.07, 0.8, 0.82))
    cax = fig.add_axes((0.86, 0.2, 0.025, 0.55))
    ax.set_aspect("equal")
    ax.margins(0.08)
    draw_topology(ax, res, masters, positions, cax=cax)
    ax.axis("off")
    import textwrap

    example = ""
    if res.edges and res.t_ms.size:
        (a, b), m0 = res.edges[0], float(np.mean(res.edge_kw[:, 0]))
        na, nb = res.names[a], res.names[b]
        example = (f" (here {m0:+.0f} kW on {na}-{nb}: {abs(m0):.0f} kW "
                   f"{'into' if m0 >= 0 else 'out of'} {na})")  # fmt: skip
    note = ("Red ring: a master GER (with a grid port).  Link width and colour: mean |power| "
            "over the run; label: the mean power into the link's first GER as the scenario "
            f"lists it{example}, and the messages it lost.  Node colour: mean SOC.  The "
            "positions are the recording's.")  # fmt: skip
    fig.text(0.02, 0.012, textwrap.fill(note, 150), fontsize=7.5, va="bottom")
    _title(fig, f"topology of {len(res.names)} GERs (ours; paper Fig. 12)", label)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------------- u_bus


def plot_u_bus(res: SimulationResult, path: str | Path, label: str | None = None) -> Path:
    """The device model in a network run.  Top: each GER's largest |u_bus - rated| in each
    second (%, volts on the right axis), every GER in grey and the one furthest from rated
    highlighted, with the 1 % band and the 5 % limit.  Bottom: u_bus every ms in the first
    capture window, the same GER highlighted, with the ±1 % band (and ±5 % when the axis
    reaches it)."""
    u = res.u_bus
    if u is None or u["t_ms"].size == 0:
        raise ValueError("res.u_bus is None: the run had no device model")
    rated = float(u["u_rated_v"])
    worst = worst_u_bus_ger(res)
    assert worst is not None
    has_trace = u["trace_t_ms"].size > 0
    fig, axes = plt.subplots(2 if has_trace else 1, 1, figsize=(12, 8 if has_trace else 4.5),
                             squeeze=False, layout="constrained")  # fmt: skip
    ax = axes[0, 0]
    t_h = u["t_ms"] / 3.6e6
    dev = u_bus_deviation_pct(u)
    for i in range(len(res.names)):
        if i != worst:
            ax.plot(t_h, dev[:, i], lw=0.4, color="0.7")
    ax.plot([], [], lw=0.8, color="0.7", label="the other GERs")
    j = int(np.argmax(dev[:, worst]))
    ax.plot(t_h, dev[:, worst], lw=0.7, color="tab:red",
            label=f"{res.names[worst]}: furthest from rated, {dev[j, worst]:.2f} % at "
                  f"{u['t_ms'][j] / 1000:g} s")  # fmt: skip
    ax.annotate(f"{res.names[worst]} {dev[j, worst]:.2f} %", (t_h[j], dev[j, worst]),
                xytext=(12, 6), textcoords="offset points", fontsize=8, color="tab:red",
                arrowprops={"arrowstyle": "->", "color": "tab:red"})  # fmt: skip
    ax.axhspan(0, 1.0, color="tab:green", alpha=0.12, label="within 1 %")
    ax.axhline(5.0, color="r", ls="--", lw=0.9, label="the 5 % limit")
    ax.set_ylim(0, max(5.5, 1.1 * float(dev.max())))
    ax.set_ylabel("largest |u_bus - rated| in each second (%)")
    ax.set_xlabel("time (h)")
    sec = ax.secondary_yaxis("right", functions=(lambda x: x * rated / 100, lambda v: v * 100 / rated))
    sec.set_ylabel("(V)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.06, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    if has_trace:
        ax = axes[1, 0]
        tt = u["trace_t_ms"]
        first = np.flatnonzero(np.diff(tt) != 1)
        end = first[0] + 1 if first.size else tt.size
        tr = u["trace_v"][:end]
        for i in range(len(res.names)):
            if i != worst:
                ax.plot(tt[:end] / 1000.0, tr[:, i], lw=0.6, color="0.7")
        ax.plot([], [], lw=0.8, color="0.7", label="the other GERs")
        ax.plot(tt[:end] / 1000.0, tr[:, worst], lw=0.9, color="tab:red", label=res.names[worst])
        span = max(1.3 * float(np.abs(tr - rated).max()), 0.012 * rated)
        ax.set_ylim(rated - span, rated + span)
        ax.axhspan(rated * 0.99, rated * 1.01, color="tab:green", alpha=0.12, label="±1 % of rated")
        if span >= 0.05 * rated:
            for sign in (-1.0, 1.0):
                ax.axhline(rated * (1 + sign * 0.05), color="r", ls="--", lw=0.9)
            ax.plot([], [], color="r", ls="--", lw=0.9, label="±5 % of rated")
        ax.set_ylabel("u_bus (V), every ms")
        ax.set_xlabel(f"time (s), the first capture window {tt[0] / 1000:g}-{tt[end - 1] / 1000:g} s")
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.06, 1.0), frameon=False)
        ax.grid(alpha=0.3)
    _title(fig, f"DC-bus voltage u_bus of {len(res.names)} GERs (rated {rated:g} V)", label)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
