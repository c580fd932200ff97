"""Figures of the converter-level case (paper Fig. 14 (a)-(d), Fig. 15, Fig. 4 faults)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ger_abm.studies.device_case import SubcaseRun

R_LAYER = ("C3", "C4", "C5", "C6")
F_LAYER = ("C1", "C2")


def _finish(fig: plt.Figure, path: str | Path) -> Path:
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_fig14(run: SubcaseRun, path: str | Path, label: str | None = None) -> Path:
    """(a) R-, B- and U-layer powers, (b) F-layer powers, (c) DC voltages, (d) u_a2; 1 ms.
    ``label`` (the case) starts the title."""
    t = run.t_ms / 1000.0
    fig, ax = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    for c in R_LAYER:
        ax[0].plot(t, run.p_conv_kw[c], lw=1, label=f"{c} (R-layer, into bus)")
    ax[0].plot(t, run.p_b_kw, lw=1.4, color="k", label="P_B (B-layer)")
    ax[0].plot(t, run.p_u_kw, lw=1.2, ls="--", color="tab:red", label="P_U (U-layer)")
    ax[0].set_ylabel("power (kW)")
    ax[0].set_title("(a) R-, B- and U-layer powers (> 0 into the DC bus)", fontsize=10)
    for c in F_LAYER:
        ax[1].plot(t, run.p_conv_kw[c], lw=1.2, label=f"{c} (F-layer)")
    ax[1].set_ylabel("power (kW)")
    ax[1].set_title("(b) F-layer forwarding powers", fontsize=10)
    ax[2].plot(t, run.u_bus_v, lw=1.2, label="u_bus")
    ax[2].plot(t, run.port_v["D1"], lw=1.0, label="u_d1")
    ax[2].plot(t, run.port_v["D2"], lw=1.0, label="u_d2")
    for v in (600.0,):
        ax[2].axhspan(v * 0.95, v * 1.05, color="0.92", zorder=0)
    ax[2].set_ylabel("voltage (V)")
    ax[2].set_title("(c) DC voltages (grey: u_bus +-5 %)", fontsize=10)
    ax[3].plot(t, run.port_v["A2"], lw=1.2, label="u_a2 (phase to phase, magnitude)")
    ax[3].set_ylim(300, 340)
    ax[3].set_ylabel("voltage (V)")
    ax[3].set_title("(d) u_a2", fontsize=10)
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    fig.suptitle(f"{label}: {run.sub.title}" if label else run.sub.title, fontsize=10)
    return _finish(fig, path)


def plot_powers_and_bus(run: SubcaseRun, path: str | Path, label: str | None = None) -> Path:
    """Fig. 15 and the Fig. 4 faults: every converter's power and u_bus, at 1 ms.
    ``label`` (the case) starts the title."""
    t = run.t_ms / 1000.0
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for c, p in run.p_conv_kw.items():
        if abs(p).max() > 1e-6:
            ax[0].plot(t, p, lw=1.1, label=c)
    ax[0].plot(t, run.p_b_kw, lw=1.4, color="k", label="P_B")
    ax[0].plot(t, run.p_u_kw, lw=1.1, ls="--", color="tab:red", label="P_U")
    ax[0].set_ylabel("power (kW)")
    ax[1].plot(t, run.u_bus_v, lw=1.2)
    ax[1].axhspan(594, 606, color="0.9", zorder=0, label="+-1 %")
    ax[1].set_ylabel("u_bus (V)")
    ax[1].set_xlabel("time (s)")
    for msg_t, msg in run.log:
        ax[1].annotate(msg, (msg_t / 1000, run.u_bus_v[msg_t]), fontsize=7, rotation=0,
                       xytext=(5, 10), textcoords="offset points")  # fmt: skip
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    fig.suptitle(f"{label}: {run.sub.title}" if label else run.sub.title, fontsize=10)
    return _finish(fig, path)
