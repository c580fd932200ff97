"""A sweep's figures: metrics against a grid parameter, the mean and 95 % band over seeds."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _number(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float):
        return float(v)
    return None


def use_log(values: np.ndarray, log_x: bool | str) -> bool:
    """``log_x`` as given, or with "auto": no value is negative and the positive ones span
    two decades or more (0 is drawn at a tick of its own)."""
    if log_x != "auto":
        return bool(log_x)
    if (values < 0).any():
        return False
    pos = values[values > 0]
    return pos.size >= 2 and pos.max() / pos.min() >= 100.0


def _series(agg: list[dict[str, Any]], x: str, metric: str, where: dict[str, Any]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    rows = [a for a in agg if all(a.get(k) == v for k, v in where.items())]
    xs = np.array([_number(a[x]) for a in rows], dtype=float)
    mean = np.array([a.get(f"{metric}:mean", math.nan) for a in rows], dtype=float)
    half = np.array([a.get(f"{metric}:ci95", math.nan) for a in rows], dtype=float)
    order = np.argsort(xs, kind="stable")
    return xs[order], mean[order], half[order]


def line_parameters(parameters: Any, x: str, agg: list[dict[str, Any]]) -> list[str]:
    """The grid parameters other than ``x`` that make lines of their own: those whose value
    does not follow from x's.  A parameter zipped with x (``combine = "zip"``: the accept
    deadline beside the offer deadline, each GER's clock offset beside the largest) or
    with a single value moves along x's line; one crossed with x (or zipped so that one x
    value meets several of its values) draws a line per value."""
    key = lambda v: json.dumps(v, sort_keys=True, default=str)  # noqa: E731
    out = []
    for p in parameters:
        if p == x:
            continue
        seen: dict[str, str] = {}
        if any(seen.setdefault(key(a.get(x)), key(a.get(p))) != key(a.get(p)) for a in agg):
            out.append(p)
    return out


def plot_figure(study: Any, spec: Any, agg: list[dict[str, Any]], path: Path) -> Path:
    """One ``[[figure]]``: a line per metric (and per value of the grid parameters that do
    not follow from x, :func:`line_parameters`), its mean over seeds with the 95 %
    confidence band; the reference dashed."""
    others = line_parameters(study.parameters, spec.x, agg)
    combos = sorted({json.dumps({p: a[p] for p in others}, sort_keys=True) for a in agg})
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    xs_all = np.array([v for a in agg if (v := _number(a.get(spec.x))) is not None], dtype=float)
    log = use_log(xs_all, spec.log_x)
    zero = log and xs_all.size and (xs_all == 0).any()
    pos = xs_all[xs_all > 0]
    x_zero = pos.min() / 10.0 if zero and pos.size else None
    for metric in [*spec.y, *([spec.reference] if spec.reference else [])]:
        dashed = metric == spec.reference
        for combo in combos:
            where = json.loads(combo)
            xs, mean, half = _series(agg, spec.x, metric, where)
            if x_zero is not None:
                xs = np.where(xs == 0, x_zero, xs)
            label = metric + ("".join(f", {k} = {v}" for k, v in where.items()))
            line = ax.plot(xs, mean, "--" if dashed else "-o", ms=4, label=label)[0]
            ok = np.isfinite(half)
            if ok.any():
                ax.fill_between(xs[ok], (mean - half)[ok], (mean + half)[ok],
                                color=line.get_color(), alpha=0.2, lw=0)  # fmt: skip
    if log:
        ax.set_xscale("log")
        if x_zero is not None:  # 0 drawn a decade below the smallest value, labelled "0"
            ax.axvline(x_zero, color="0.8", lw=0.8)
            lo, hi = math.ceil(math.log10(pos.min())), math.floor(math.log10(pos.max()))
            ticks = [x_zero, *(10.0**k for k in range(lo, hi + 1))]
            ax.set_xticks(ticks, ["0", *(f"$10^{{{k}}}$" for k in range(lo, hi + 1))])
    ax.set_xlabel(spec.x)
    ax.set_ylabel(spec.y_label or ", ".join(spec.y))
    seeds = len(study.seeds)
    ax.set_title(spec.title or f"{study.title or study.name}: mean and 95 % band over "
                 f"{seeds} seed{'s' if seeds != 1 else ''}", fontsize=10)  # fmt: skip
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_study(study: Any, agg: list[dict[str, Any]], out: Path) -> list[Path]:
    """Every figure of the study into ``out`` (the figure's ``file``)."""
    return [plot_figure(study, spec, agg, out / spec.file) for spec in study.figures]
