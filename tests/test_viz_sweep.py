"""A sweep's figures (viz/sweep.py): which grid parameters draw lines of their own."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest

import viz.sweep as vs
from ger_abm.sweep.study import FigureSpec


def _agg(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**p, "m:mean": float(i), "m:ci95": 0.1, "m:n": 2} for i, p in enumerate(points)]


def test_zipped_parameters_follow_x_crossed_ones_make_lines() -> None:
    # The FCS deadlines zipped (accept and exchange follow the offer deadline), crossed by
    # hand with a latency: one line per latency, of three points each.
    pts = [{"offer": o, "accept": 2 * o, "exchange": 3 * o, "lat": lat}
           for lat in (25, 100) for o in (100, 1000, 2000)]  # fmt: skip
    params = ("offer", "accept", "exchange", "lat")
    assert vs.line_parameters(params, "offer", _agg(pts)) == ["lat"]
    # A crossed grid: every other parameter makes lines; one with one value does not.
    cross = [{"a": a, "b": b, "c": 7} for a in (1, 2, 3) for b in (0.1, 0.2)]
    assert vs.line_parameters(("a", "b", "c"), "a", _agg(cross)) == ["b"]
    # Tables as values (a link per point) are compared as their JSON.
    tables = [{"x": x, "link": {"loss": x / 10}} for x in (1, 2)]
    assert vs.line_parameters(("x", "link"), "x", _agg(tables)) == []


@pytest.mark.parametrize("zipped", [True, False])
def test_a_zip_study_draws_one_line_through_its_points(tmp_path: Path, zipped: bool,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    pts = [{"offer": o, "accept": 2 * o if zipped else 4000} for o in (100, 1000, 2000)]
    study = SimpleNamespace(parameters=("offer", "accept"), seeds=(0, 1), title="t", name="t")
    lines: list[int] = []
    real = plt.Axes.plot

    def spy(self: Any, *args: Any, **kwargs: Any) -> Any:
        lines.append(len(args[0]))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(plt.Axes, "plot", spy)
    vs.plot_figure(study, FigureSpec(x="offer", y=("m",)), _agg(pts), tmp_path / "f.png")
    assert lines == [3]  # one line of three points (the zipped accept deadline follows)
    assert (tmp_path / "f.png").stat().st_size > 0


def test_auto_log_axis_only_without_negative_values() -> None:
    """Negative values (a clock drift of -1000 ppm) were drawn at the '0' tick of a log
    axis that 'auto' chose from the positive ones."""
    from viz.sweep import use_log

    assert use_log(np.array([0.0, 10.0, 1000.0]), "auto")
    assert not use_log(np.array([-1000.0, -10.0, 0.0, 1.0, 1000.0]), "auto")
    assert not use_log(np.array([1.0, 10.0]), "auto")
    assert use_log(np.array([1.0, 10.0]), True)
