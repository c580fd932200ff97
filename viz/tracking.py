"""Figures of the tracking case (paper Fig. 13 (a)-(f)) from simulation results."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ger_abm.engine import SimulationResult
from ger_abm.studies.network_case import u_bus_deviation_pct


def plot_fig13(with_: SimulationResult, without: SimulationResult, path: str | Path) -> Path:
    """Fig. 13: (a) dP, (b) MP_c, (c) dE_ref without sharing, (d) the FLC's input dE_ref,
    (e) dE_ref with sharing, (f) m_a; one line per GER, against the interval number."""
    k = np.arange(1, with_.t_ms.size + 1)
    panels = [
        ("(a) real-time variation dP (kW)", with_.dp_kw),
        ("(b) compensation carried out MP_c (kW, > 0 sends)", with_.mp_c_kw),
        ("(c) ΔE_ref without sharing (kWh)", without.delta_e_ref_kwh),
        ("(d) ΔE_ref, the FLC's input (kWh)", with_.delta_e_ref_in_kwh),
        ("(e) ΔE_ref with FLC + FCS (kWh)", with_.delta_e_ref_kwh),
        ("(f) emergency factor m_a", with_.m_a),
    ]
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    for ax, (title, data) in zip(axes.ravel(), panels, strict=True):
        for i, name in enumerate(with_.names):
            ax.plot(k, data[:, i], lw=0.9, label=name)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    lim = max(np.abs(without.delta_e_ref_kwh).max(), np.abs(with_.delta_e_ref_kwh).max()) * 1.05
    for ax in (axes[1, 0], axes[2, 0]):
        ax.set_ylim(-lim, lim)
    for ax in axes[-1]:
        ax.set_xlabel("interval (3 min)")
    axes[0, 0].legend(fontsize=7, ncol=5, loc="upper left")
    rms_w = float(np.sqrt(np.mean(with_.delta_e_ref_kwh**2)))
    rms_wo = float(np.sqrt(np.mean(without.delta_e_ref_kwh**2)))
    fig.suptitle(
        f"Ten-GER tracking (ours; paper Fig. 13): RMS ΔE_ref {rms_w:.2f} kWh with "
        f"sharing, {rms_wo:.2f} kWh without"
    )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_day(res: SimulationResult, path: str | Path) -> Path:
    """A day's overview: buffer energy, buffer power and dE_ref per GER over time."""
    t_h = res.t_ms / 3.6e6
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    for ax, (title, data) in zip(
        axes,
        [
            ("E_B (kWh)", res.e_b_kwh),
            ("P_B (kW, > 0 discharging)", res.p_b_kw),
            ("ΔE_ref (kWh)", res.delta_e_ref_kwh),
        ],
        strict=True,
    ):
        for i, name in enumerate(res.names):
            ax.plot(t_h, data[:, i], lw=0.8, label=name)
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=5)
    axes[-1].set_xlabel("time (h)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_topology(res: SimulationResult, path: str | Path, masters: tuple[int, ...] = ()) -> Path:
    """Fig. 12: the network, edges labelled with their mean power over the run (kW)."""
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(range(len(res.names)))
    g.add_edges_from(res.edges)
    pos = nx.circular_layout(g)
    fig, ax = plt.subplots(figsize=(6, 6))
    colors = ["tab:red" if i in masters else "tab:blue" for i in g.nodes]
    nx.draw_networkx(g, pos, ax=ax, labels=dict(enumerate(res.names)), node_color=colors,
                     node_size=900, font_color="white", font_size=8)  # fmt: skip
    mean = res.edge_kw.mean(axis=0)
    nx.draw_networkx_edge_labels(g, pos, ax=ax, font_size=7,
                                 edge_labels={e: f"{mean[k]:+.0f}" for k, e in enumerate(res.edges)})  # fmt: skip
    ax.set_title(
        "Topology (ours; paper Fig. 12)\nred: master GER; edge label: mean kW into its first GER",
        fontsize=9,
    )
    ax.axis("off")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_u_bus(res: SimulationResult, path: str | Path) -> Path:
    """The device model in a network run: every GER's u_bus envelope per second (top) and
    the first 1 ms capture window (bottom), with the +-1 % and +-5 % bands."""
    u = res.u_bus
    if u is None or u["t_ms"].size == 0:
        raise ValueError("res.u_bus is None: the run had no device model")
    rated = float(u["u_rated_v"])
    has_trace = u["trace_t_ms"].size > 0
    fig, axes = plt.subplots(2 if has_trace else 1, 1, figsize=(11, 7 if has_trace else 4),
                             squeeze=False)  # fmt: skip
    ax = axes[0, 0]
    t_h = u["t_ms"] / 3.6e6
    dev = u_bus_deviation_pct(u)
    for i, name in enumerate(res.names):
        ax.plot(t_h, dev[:, i], lw=0.5, label=name)
    ax.axhline(1.0, color="0.5", ls="--", lw=0.8)
    ax.axhline(5.0, color="r", ls="--", lw=0.8)
    ax.set_ylabel("max |u_bus - rated| per second (%)")
    ax.set_xlabel("time (h)")
    ax.legend(fontsize=7, ncol=5)
    ax.grid(alpha=0.3)
    if has_trace:
        ax = axes[1, 0]
        tt = u["trace_t_ms"]
        first = np.flatnonzero(np.diff(tt) != 1)
        end = first[0] + 1 if first.size else tt.size
        for i, name in enumerate(res.names):
            ax.plot(tt[:end] / 1000.0, u["trace_v"][:end, i], lw=0.8, label=name)
        for k, colour in ((0.01, "0.5"), (0.05, "r")):
            for sign in (-1.0, 1.0):
                ax.axhline(rated * (1 + sign * k), color=colour, ls="--", lw=0.8)
        # Always show the +-1 % lines; the +-5 % ones once the trace comes near them.
        span = max(1.3 * float(np.abs(u["trace_v"][:end] - rated).max()), 0.012 * rated)
        ax.set_ylim(rated - span, rated + span)
        ax.set_ylabel("u_bus (V), every ms\n(dashed: +-1 %, +-5 %)")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
