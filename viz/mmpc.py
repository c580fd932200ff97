"""Figures of the MMPC case (paper Fig. 8-10) and the FLC surface (Fig. 11)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ger_abm.control import FuzzyTracker, MmpcProblem, MmpcResult, port_band

_STYLE = {"exact": ("-", "tab:blue"), "ga": ("--", "tab:orange")}


def plot_mmpc_subcase(
    problem: MmpcProblem,
    results: Sequence[MmpcResult],
    path: str | Path,
    title: str,
    port_names: Sequence[str] = ("R2", "R3"),
) -> Path:
    """Fig. 8-10: each R-port's power with its band bounds, and E_ref and ME_ref.

    Args:
        problem: the sub-case's problem.
        results: one result per method (drawn solid for exact, dashed for GA).
        path: the PNG to write.
        title: the figure title.
        port_names: labels of the ports, in order.

    Returns:
        The path written.
    """
    t = problem.horizon
    k = np.arange(1, t + 1)  # 1-based, as in the paper
    lo, hi = port_band(problem.p_ref, problem.alpha)
    b1, b2 = (
        (1 - problem.alpha[:, None]) * problem.p_ref,
        (1 + problem.alpha[:, None]) * problem.p_ref,
    )
    fig, axes = plt.subplots(
        problem.n_ports + 1, 1, figsize=(8, 2.6 * (problem.n_ports + 1)), sharex=True
    )
    for i, ax in enumerate(axes[:-1]):
        name = port_names[i] if i < len(port_names) else f"R{i + 1}"
        ax.fill_between(k, lo[i], hi[i], step="mid", color="0.9", label="permitted band")
        ax.step(k, b1[i], where="mid", color="0.5", lw=0.8, label=f"$P_{{{name}-b1}}$ (1-α)P_ref")
        ax.step(
            k,
            b2[i],
            where="mid",
            color="0.3",
            lw=0.8,
            ls=":",
            label=f"$P_{{{name}-b2}}$ (1+α)P_ref",
        )
        for res in results:
            ls, col = _STYLE.get(res.method, ("-", None))
            ax.step(
                k,
                res.p_r[i],
                where="mid",
                ls=ls,
                color=col,
                label=f"$P_{{{name}}}$ ({res.method}, UC={res.uc[i]:.4f})",
            )
        ax.set_ylabel(f"$P_{{{name}}}$ (kW)")
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    ax = axes[-1]
    for res in results:
        ls, col = _STYLE.get(res.method, ("-", None))
        ax.plot(
            k, res.e_ref, ls=ls, color=col, marker="o", ms=3, label=f"$E_{{ref}}$ ({res.method})"
        )
        label = f"$ME_{{ref}}$ ({res.method}, ΔE_sh={res.delta_e_sh:.2f} kWh)"
        me_col = "tab:red" if res.method == "exact" else "tab:pink"
        ax.plot(k, res.me_ref, ls=ls, color=me_col, lw=1.2, label=label)
        if res.t_a is not None:
            ax.axvline(res.t_a + 1, color=col, lw=0.6, ls=":")
    ax.axhline(problem.e_min, color="k", lw=0.7)
    ax.axhline(problem.e_max, color="k", lw=0.7)
    ax.set_ylabel("E (kWh)")
    ax.set_xlabel("interval k (15 min, 1-based)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_flc_surface(tracker: FuzzyTracker, path: str | Path, n: int = 61) -> Path:
    """Fig. 11: NP_c over (dE_ref, m_a)."""
    de, ma, npc = tracker.surface(n)
    d, m = np.meshgrid(de, ma)
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection="3d")
    surf = ax.plot_surface(d, m, npc, cmap="viridis", linewidth=0, antialiased=True)
    ax.set_xlabel("ΔE_ref (kWh)")
    ax.set_ylabel("m_a")
    ax.set_zlabel("NP_c (kW)", labelpad=8)
    ax.set_title(
        f"FLC control surface (E_bd = {tracker.e_bd_kwh:g} kWh, P_cN = {tracker.p_cn_kw:g} kW)"
    )
    fig.colorbar(surf, shrink=0.6, pad=0.12, label="NP_c (kW), > 0 sends")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
