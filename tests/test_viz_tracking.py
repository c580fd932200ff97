"""The network-run figures read at a glance: a title naming the scenario and the seed,
every axis with its quantity and unit, legends off the data, Fig. 13's difference panel,
the u_bus bands that the axes show, and Fig. 12's labels overlapping nothing."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

import viz.tracking as vt
from ger_abm.engine import simulate
from ger_abm.engine.model import SimulationResult
from tests.engine_helpers import random_scenario

LABEL = "my_case, seed 7"
UNIT = re.compile(r"\((?:kWh|kW|V|%|1|h|s|3 min each)\)")  # "ΔE_ref (kWh)": quantity (unit)


@pytest.fixture(scope="module")
def pair() -> tuple[SimulationResult, SimulationResult]:
    sc = random_scenario(3, n=8, p_edge=0.35, loss=0.2, duration_ms=1_800_000)
    return simulate(sc), simulate(dataclasses.replace(
        sc, gers=tuple(dataclasses.replace(g, tracking="none") for g in sc.gers)))  # fmt: skip


def _kept(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Keep the figures the plot functions close, to look at them."""
    kept: list[Any] = []
    monkeypatch.setattr(vt.plt, "close", lambda fig=None: kept.append(fig))
    return kept


def _check_axes(fig: Any) -> None:
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.axison]
    for ax in axes:
        assert UNIT.search(ax.get_ylabel()) or ax.get_ylabel() == "GER", (ax.get_title(), ax.get_ylabel())
        if ax.get_xlabel():
            assert UNIT.search(ax.get_xlabel()), ax.get_xlabel()
    # Legends sit where no axes draws data.
    for leg in [*fig.legends, *(ax.get_legend() for ax in axes if ax.get_legend())]:
        box = leg.get_window_extent(r)
        for ax in axes:
            assert not box.overlaps(ax.get_window_extent(r)), ax.get_title()


def test_fig13_overview_titles_units_legends(pair: Any, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    with_, without = pair
    kept = _kept(monkeypatch)
    vt.plot_fig13(with_, without, tmp_path / "f13.png", LABEL)
    vt.plot_day(with_, tmp_path / "day.png", LABEL)
    for fig in kept:
        assert fig._suptitle.get_text().startswith(LABEL)
        _check_axes(fig)
    f13 = kept[0]
    titles = [ax.get_title() for ax in f13.axes]
    assert not any("FLC's input" in t for t in titles)  # (d) and (e) of old looked alike
    # (e): the network's RMS dE_ref per interval, with and without sharing.
    (e,) = [ax for ax in f13.axes if ax.get_title().startswith("(e)")]
    lines = {ln.get_label(): ln.get_ydata() for ln in e.get_lines()}
    np.testing.assert_allclose(lines["RMS with FLC + FCS"],
                               np.sqrt(np.mean(with_.delta_e_ref_kwh**2, axis=1)))  # fmt: skip
    np.testing.assert_allclose(lines["RMS without sharing"],
                               np.sqrt(np.mean(without.delta_e_ref_kwh**2, axis=1)))  # fmt: skip
    # (f): every GER's m_a as a row of a colour map, none hidden under another.
    (f,) = [ax for ax in f13.axes if ax.get_title().startswith("(f)")]
    np.testing.assert_array_equal(f.get_images()[0].get_array(), np.asarray(with_.m_a).T)


def test_many_gers_draw_the_band_and_the_focus(pair: Any, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    res = simulate(random_scenario(5, n=vt.LINES_MAX + 4, p_edge=0.2, duration_ms=540_000))
    kept = _kept(monkeypatch)
    vt.plot_day(res, tmp_path / "day.png", LABEL)
    for ax in kept[0].axes:
        assert len(ax.get_lines()) == 1 + 3  # the mean and the focus GERs
        assert len(ax.collections) == 1  # the min-max band


def _u_bus(res: SimulationResult, peak: float) -> SimulationResult:
    s = np.arange(1, 301, dtype=np.int64) * 1000
    rng = np.random.default_rng(1)
    n = len(res.names)
    end = 600 + rng.normal(0, 0.3, (s.size, n))
    hi = end + 0.5
    hi[100, 2] = 600 * (1 + peak / 100)  # GER 2 strays furthest
    tt = np.arange(179_001, 181_000, dtype=np.int64)
    tv = 600 + rng.normal(0, 0.5, (tt.size, n))
    u = {"t_ms": s, "min_v": end - 0.5, "max_v": hi, "end_v": end, "u_rated_v": 600.0,
         "trace_t_ms": tt, "trace_v": tv, "trace_p_b_kw": np.zeros_like(tv)}  # fmt: skip
    return dataclasses.replace(res, u_bus=u)


def test_u_bus_bands_and_the_worst_ger(pair: Any, tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    res = _u_bus(pair[0], peak=2.5)
    kept = _kept(monkeypatch)
    vt.plot_u_bus(res, tmp_path / "u.png", LABEL)
    fig = kept[0]
    assert fig._suptitle.get_text().startswith(LABEL)
    _check_axes(fig)
    top, bottom = [ax for ax in fig.axes if ax.get_legend() is not None]
    red = [ln for ln in top.get_lines() if ln.get_color() == "tab:red"]
    assert red and res.names[2] in red[0].get_label()  # the worst GER, named
    for ax in (top, bottom):
        lo, hi = ax.get_ylim()
        for text in ax.get_legend().get_texts():
            for pct in map(float, re.findall(r"(\d+(?:\.\d+)?) %", text.get_text())):
                if "furthest" in text.get_text():
                    continue
                # a band or limit the legend names is inside the axis it is drawn on
                level = pct if ax is top else 600 * (1 + pct / 100)
                assert lo <= level <= hi, (text.get_text(), (lo, hi))


def test_topology_labels_overlap_nothing(pair: Any) -> None:
    res = pair[0]
    assert len(res.edges) >= 12 and (res.message_log["delay_ms"] < 0).any()  # type: ignore[index]
    fig = plt.figure(figsize=(8.5, 7.5))
    ax = fig.add_axes((0.02, 0.07, 0.8, 0.82))
    ax.set_aspect("equal")
    ax.margins(0.08)
    texts = vt.draw_topology(ax, res, (0,))
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    names = texts[: len(res.names)]
    labels = texts[len(res.names):]
    assert len(labels) == len(res.edges)
    assert any("lost" in t.get_text() for t in labels)
    boxes = [t.get_window_extent(r) for t in labels]
    for i, a in enumerate(boxes):
        for j, b in enumerate(boxes[:i]):
            assert not a.overlaps(b), (labels[i].get_text(), labels[j].get_text())
        for t in names:
            assert not a.overlaps(t.get_window_extent(r)), (labels[i].get_text(), t.get_text())
    plt.close(fig)
