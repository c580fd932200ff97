"""The recording of case 4.2 in the real rerun viewer, on a virtual screen (Xvfb, software
Vulkan): it opens at the run's end on the Overview, every panel there draws data, and the
network picture shows the messages of an FCS exchange while they are on their way.

Skipped, with the reason, where no viewer can run (no Xvfb or Vulkan driver: CI installs
them with apt, see ``.ci/run``)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from viz.screenshots import Viewer, changed_share, coloured_share, first_exchange_s, unavailable

WHY = unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no viewer here: {WHY}")

#: A panel that draws data has at least this share of its pixels in colour (measured: the
#: Overview's panels 1.0-6.9 %; the same panels with nothing to draw 0-0.2 %).
DRAWN = 0.005


@pytest.fixture(scope="module")
def case_4_2() -> Any:
    from ger_abm.engine import GridModel
    from ger_abm.io.scenarios import load_scenario

    _, sc = load_scenario("case_4_2")
    return GridModel(sc, seed=sc.seed).run()


def _quiet_time(res: Any, after_s: float) -> float:
    """A time after ``after_s`` in the same 3-min interval with no message on its way."""
    log = res.message_log
    sent, stop = log["sent_ms"], log["sent_ms"] + np.maximum(log["delay_ms"], 1000)
    t0 = int(after_s * 1000)
    for t in range(t0 + 1000, (t0 // 180_000 + 1) * 180_000, 1000):
        if not ((sent <= t) & (t < stop)).any():
            return t / 1000.0
    raise AssertionError("no quiet moment in the interval")


def test_case_4_2_in_the_viewer(case_4_2: Any, tmp_path: Path) -> None:
    from ger_abm.io.recording import write_recording

    res = case_4_2
    rrd = write_recording(res, tmp_path / "case_4_2.rrd")
    with Viewer() as v:
        st = v.open(rrd)
        (rec,) = st.recordings
        (tl,) = [t for t in rec.timelines if t.name == "sim_time"]
        assert tl.start == 0 and tl.end == res.sim_ms * 1_000_000  # ns
        # It opens at the run's end (following the newest data).
        assert rec.current_timeline == "sim_time" and rec.current_time == tl.end
        for attempt in range(4):  # a loaded machine may not have painted every view yet
            st = v.state()
            shown = {}
            for view in st.views:
                assert not view.reports, (view.name, view.reports)
                try:
                    shown[view.view_id] = (view, v.view_png(view.view_id))
                except ConnectionError:  # on another tab (or not painted yet): not drawn
                    continue
            if len(shown) == 4:
                break
            time.sleep(3.0 * (attempt + 1))
        names = sorted(view.name for view, _ in shown.values())
        assert len(names) == 4 and any(n.startswith("Network") for n in names), names
        for view, png in shown.values():
            share = coloured_share(png)
            assert share >= DRAWN, f"{view.name!r} looks empty: {100 * share:.2f} % in colour"
        # The picture during the first FCS exchange differs from the same interval at a
        # quiet moment by the messages on their way, and only then.
        (pic,) = [vid for vid, (view, _) in shown.items() if view.view_class == "2D"]
        at = first_exchange_s(res)
        quiet = _quiet_time(res, at)
        pngs = {}
        for t in (at, quiet, quiet + 1.0):
            v.set_time(t)
            v.screenshot(tmp_path / "settle.png", settle_s=1.0)
            pngs[t] = v.view_png(pic)
        assert changed_share(pngs[at], pngs[quiet]) > 0.002  # the dots of the messages
        assert changed_share(pngs[quiet], pngs[quiet + 1.0]) < 0.0005
