"""Screenshots of a recording in the real rerun viewer, on a machine without a screen.

:class:`Viewer` starts a virtual X server (``Xvfb``, unless a display is already there),
the rerun viewer on it (software rendering through Mesa's lavapipe), and drives the viewer
through rerun's ``ViewerClient``: open a recording, wait until it is loaded, show a tab,
move the time cursor, save the window or one view as a PNG.  ``python -m viz.screenshots``
writes the README's screenshots (``docs/figures/viewer_*.png``).

What the machine needs (Debian/Ubuntu): ``apt-get install -y xvfb xauth
mesa-vulkan-drivers libgl1-mesa-dri``; :func:`unavailable` says what is missing.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

#: The background of the viewer's dark theme, RGB (views are drawn on it).
BACKGROUND = (13, 13, 13)


def rerun_executable() -> str | None:
    """The ``rerun`` viewer beside this Python (a venv's), else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return str(beside)
    return shutil.which("rerun")


def unavailable() -> str | None:
    """Why no viewer can be started here (None: it can)."""
    if rerun_executable() is None:
        return "no 'rerun' executable beside this Python or on PATH"
    if not os.environ.get("DISPLAY") and shutil.which("Xvfb") is None:
        return "no display and no Xvfb (apt-get install -y xvfb xauth)"
    vulkan = [Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d")]
    if sys.platform.startswith("linux") and not any(
        d.is_dir() and any(d.glob("*.json")) for d in vulkan
    ):
        return "no Vulkan driver (apt-get install -y mesa-vulkan-drivers libgl1-mesa-dri)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Viewer:
    """A rerun viewer on a virtual screen, driven from Python (a context manager).

    Args:
        size: the window, ``"WIDTHxHEIGHT"`` in logical points.
        timeout_s: how long to wait for the viewer to come up and for a recording to load.
    """

    def __init__(self, size: str = "1400x900", timeout_s: float = 60.0) -> None:
        self.size = size
        self.timeout_s = timeout_s
        self._xvfb: subprocess.Popen[bytes] | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._home = tempfile.TemporaryDirectory(prefix="rerun-home-")
        self.client: Any = None

    def __enter__(self) -> Viewer:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()

    def _start(self) -> None:
        from rerun.experimental import ViewerClient

        why = unavailable()
        if why is not None:
            raise RuntimeError(why)
        env = {**os.environ, "HOME": self._home.name, "XDG_RUNTIME_DIR": self._home.name}
        if not env.get("DISPLAY"):
            w, h = (int(x) for x in self.size.split("x"))
            r, wfd = os.pipe()
            self._xvfb = subprocess.Popen(
                ["Xvfb", "-displayfd", str(wfd), "-screen", "0", f"{w + 100}x{h + 100}x24",
                 "-nolisten", "tcp"], pass_fds=(wfd,), stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
            os.close(wfd)
            with os.fdopen(r) as fh:
                number = fh.readline().strip()
            if not number:
                raise RuntimeError("Xvfb did not start")
            env["DISPLAY"] = f":{number}"
        port = _free_port()
        exe = rerun_executable()
        assert exe is not None
        self._proc = subprocess.Popen(
            [exe, "--port", str(port), "--window-size", self.size, "--hide-welcome-screen"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=env, start_new_session=True,
        )  # fmt: skip
        deadline = time.monotonic() + self.timeout_s
        while True:
            if self._proc.poll() is not None:
                raise RuntimeError(f"the viewer exited with code {self._proc.returncode}")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
                self.client = client
                return
            except Exception:
                if time.monotonic() > deadline:
                    raise RuntimeError("the viewer did not answer in time") from None
                time.sleep(0.2)

    def close(self) -> None:
        for proc in (self._proc, self._xvfb):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        self._proc = self._xvfb = None
        self._home.cleanup()

    def open(self, *paths: str | Path) -> Any:
        """Open recordings / blueprint files and wait until they are loaded; the state."""
        for p in paths:
            # A blueprint file opens in the background: shown, it would take the viewer to
            # the catalog's page instead of the recording.
            self.client.open(str(Path(p).resolve()), navigate=Path(p).suffix != ".rbl")
        deadline = time.monotonic() + self.timeout_s
        while True:
            st = self.client.get_state()
            if not st.loading and st.recordings and all(r.timelines for r in st.recordings):
                shown = [r for r in st.recordings if r.store_id == st.active_recording]
                if shown and st.location != shown[0].location:
                    self.client.set_location(shown[0].location)
                return st
            if time.monotonic() > deadline:
                raise RuntimeError(f"still loading after {self.timeout_s:g} s: {st.loading}")
            time.sleep(0.2)

    def state(self) -> Any:
        return self.client.get_state()

    def set_time(self, seconds: float, timeline: str = "sim_time") -> None:
        """Move the time cursor (and pause there)."""
        self.client.set_time(timeline, duration=seconds, play_state="paused")

    def screenshot(self, path: str | Path, settle_s: float = 1.0) -> Path:
        """The whole window as a PNG, once ``settle_s`` has let it paint."""
        time.sleep(settle_s)
        out = Path(path).resolve()
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(self.client.take_screenshot())
        return out

    def view_png(self, view_id: str) -> bytes:
        """One view as a PNG."""
        return bytes(self.client.take_screenshot(view_id))


def filled_share(png: bytes, background: tuple[int, int, int] = BACKGROUND,
                 tolerance: int = 12) -> float:  # fmt: skip
    """The share of a PNG's pixels that differ from ``background`` by more than
    ``tolerance`` in some channel (0: an empty panel)."""
    import io

    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    diff = np.abs(img - np.array(background)).max(axis=2)
    return float((diff > tolerance).mean())


def coloured_share(png: bytes, chroma: int = 60) -> float:
    """The share of a PNG's pixels in colour (the spread of R, G, B at least ``chroma``):
    data drawn in a view; the viewer's own background, grid, text and frames are grey."""
    import io

    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    return float(((img.max(axis=2) - img.min(axis=2)) >= chroma).mean())


def changed_share(png_a: bytes, png_b: bytes, tolerance: int = 40) -> float:
    """The share of pixels that differ by more than ``tolerance`` between two PNGs of the
    same size (the same view at two times)."""
    import io

    import numpy as np
    from PIL import Image

    a, b = (np.asarray(Image.open(io.BytesIO(x)).convert("RGB"), dtype=int) for x in (png_a, png_b))
    if a.shape != b.shape:
        raise ValueError(f"sizes differ: {a.shape} and {b.shape}")
    return float((np.abs(a - b).max(axis=2) > tolerance).mean())


# ----------------------------------------------------------------------------- the README's


def _case_4_2() -> Any:
    from ger_abm.engine import GridModel
    from ger_abm.io.scenarios import load_scenario

    _, sc = load_scenario("case_4_2")
    return GridModel(sc, seed=sc.seed).run()


def first_exchange_s(res: Any) -> float:
    """15 ms after the first FCS round is sent (after t = 0): messages are on their way."""
    import numpy as np

    log = res.message_log
    sent = log["sent_ms"][log["sent_ms"] > 0] if log is not None else np.array([180_000])
    return (int(sent.min()) + 15) / 1000.0


def write_readme_shots(out: Path, at_s: float | None = None, res: Any = None) -> list[Path]:
    """Run case 4.2 (or take ``res``), write its recording and two screenshots into ``out``:
    the Overview as it opens (``viewer_overview.png``) and the Network tab during the first
    FCS exchange (``viewer_network.png``, at ``at_s``, default :func:`first_exchange_s`)."""
    from ger_abm.io.recording import write_recording

    res = _case_4_2() if res is None else res
    at_s = first_exchange_s(res) if at_s is None else at_s
    shots = []
    with tempfile.TemporaryDirectory() as d:
        for tab, name, t in (("Overview", "viewer_overview.png", None),
                             ("Network", "viewer_network.png", at_s)):  # fmt: skip
            rrd = write_recording(res, Path(d) / f"{tab}.rrd", active=tab)
            with Viewer() as v:
                v.open(rrd)
                if t is not None:
                    v.set_time(t)
                # the viewer's start-up notes fade within a few seconds
                shots.append(v.screenshot(out / name, settle_s=8.0))
    return shots


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="docs/figures")
    ap.add_argument("--at", type=float, default=None, help="the Network tab's time, s")
    args = ap.parse_args(argv)
    why = unavailable()
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
        return 1
    for p in write_readme_shots(Path(args.out), args.at):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
