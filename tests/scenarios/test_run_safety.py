"""Trustworthy runs: what ``ger-abm run`` may replace, what a signal or a failure leaves
behind, and the live stream's time-outs.

The subprocess tests start the real ``ger-abm`` command.  They find how far a run has got
from ``--status FILE`` (the simulated time, rewritten every 15 simulated minutes) and
send the signal once the run is past its first simulated hour.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ger_abm import cli
from ger_abm.cli import MARKER, main
from ger_abm.io.recording import read_scalars

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "ger_abm" / "scenarios"
DAY = str(SCEN / "ten_ger_day.toml")
EXE = str(Path(sys.executable).with_name("ger-abm"))
QUICK = ["--until", "15min", "--no-progress"]


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


# ------------------------------------------------------------------ --out and --force


def test_existing_folder_is_refused_and_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    before = listing(tmp_path)
    assert main(["run", DAY, "--out", str(out), *QUICK]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert str(out) in line and "--force" in line
    assert listing(tmp_path) == before and (out / "thesis.tex").read_text() == "years of work"


def test_force_does_not_replace_a_folder_ger_abm_did_not_write(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    before = listing(tmp_path)
    assert main(["run", DAY, "--out", str(out), "--force", *QUICK]) == 2
    assert MARKER in one_error_line(capsys.readouterr().err)
    assert listing(tmp_path) == before


@pytest.mark.parametrize("where", ["cwd", "ancestor", "root", "home", "file", "scenario"])
def test_out_that_must_never_be_replaced(
    where: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / "keep.txt").write_text("x")
    scen = tmp_path / "scen"
    scen.mkdir()
    shutil.copy(DAY, scen / "day.toml")
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "a"))
    # Even when the folder carries the marker, and with --force.
    for d in (work, tmp_path / "a", scen):
        (d / MARKER).write_text(json.dumps({"tool": "ger-abm"}))
    target = {"cwd": ".", "ancestor": str(tmp_path / "a"), "root": "/",
              "home": str(tmp_path / "a"), "file": str(work / "keep.txt"), "scenario": str(scen)}[where]  # fmt: skip
    before = listing(tmp_path)
    assert main(["run", str(scen / "day.toml"), "--out", target, "--force", *QUICK]) == 2
    one_error_line(capsys.readouterr().err)
    assert listing(tmp_path) == before


def test_empty_folder_is_used_and_marked(tmp_path: Path) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", DAY, "--out", str(out), *QUICK]) == 0
    marker = json.loads((out / MARKER).read_text())
    assert marker["tool"] == "ger-abm" and marker["scenario"].endswith("ten_ger_day.toml")
    assert marker["partial"] is False and (out / "summary.json").is_file()
    assert listing(tmp_path) - {f"empty/{n}" for n in listing(out)} == {"empty"}


def test_force_replaces_an_earlier_run_whole(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", DAY, "--out", str(out), "--seed", "1", *QUICK]) == 0
    (out / "stale.txt").write_text("from the first run's folder")
    assert main(["run", DAY, "--out", str(out), "--seed", "2", *QUICK]) == 2  # no --force
    assert "--force" in one_error_line(capsys.readouterr().err)
    assert json.loads((out / "summary.json").read_text())["seed"] == 1
    assert main(["run", DAY, "--out", str(out), "--seed", "2", "--force", *QUICK]) == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 2
    assert not (out / "stale.txt").exists()
    assert {p.name for p in tmp_path.iterdir()} == {"run"}  # no .old or .partial left


def test_force_keeps_the_earlier_run_when_the_new_one_cannot_move_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["run", DAY, "--out", str(out), "--seed", "1", *QUICK]) == 0
    before = {p: p.read_bytes() for p in out.iterdir()}
    real = os.rename

    def fails_moving_in(src: Any, dst: Any) -> None:
        if ".partial." in str(src):
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(dst))
        real(src, dst)

    monkeypatch.setattr(cli.os, "rename", fails_moving_in)
    assert main(["run", DAY, "--out", str(out), "--seed", "2", "--force", *QUICK]) == 1
    one_error_line(capsys.readouterr().err)
    assert {p: p.read_bytes() for p in out.iterdir()} == before  # the earlier run, intact
    assert {p.name for p in tmp_path.iterdir()} == {"run"}


# ------------------------------------------------------------------ --rrd


def test_rrd_directory_or_own_recording_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    for rrd in (tmp_path, out / "recording.rrd", out / "sub" / "x.rrd"):
        assert main(["run", DAY, "--out", str(out), "--rrd", str(rrd), *QUICK]) == 2
        one_error_line(capsys.readouterr().err)
        assert list(tmp_path.iterdir()) == []


def test_rrd_over_a_file_that_is_not_a_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    args = ["run", DAY, "--out", str(tmp_path / "run"), "--rrd", str(notes), *QUICK]
    assert main(args) == 2
    assert "--force" in one_error_line(capsys.readouterr().err)
    assert notes.read_text() == "mine" and {p.name for p in tmp_path.iterdir()} == {"notes.txt"}
    assert main([*args, "--force"]) == 0
    assert notes.read_bytes()[:4] == (tmp_path / "run" / "recording.rrd").read_bytes()[:4]
    # A file named .rrd that is not a recording needs --force too; a recording does not.
    rrd = tmp_path / "x.rrd"
    rrd.write_text("not a recording")
    args = ["run", DAY, "--out", str(tmp_path / "run2"), "--rrd", str(rrd), *QUICK]
    assert main(args) == 2
    assert "--force" in one_error_line(capsys.readouterr().err)
    shutil.copy(tmp_path / "run" / "recording.rrd", rrd)
    assert main(args) == 0
    assert {p.name for p in tmp_path.iterdir()} == {"notes.txt", "run", "run2", "x.rrd"}


# ------------------------------------------------------------------ failures of the environment


def _enospc(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_disk_full_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import ger_abm.studies.network_case as nc

    real = nc.write_timeseries_csv

    def half_then_full(res: Any, path: Path) -> None:
        real(res, path)
        with path.open("a") as fh:
            fh.write("1,2,")
        _enospc()

    monkeypatch.setattr(nc, "write_timeseries_csv", half_then_full)
    rrd = tmp_path / "r.rrd"
    assert main(["run", DAY, "--out", str(tmp_path / "run"), "--rrd", str(rrd), *QUICK]) == 1
    assert "No space left" in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_disk_full_writing_the_rrd_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = shutil.copyfile

    def half(src: Any, dst: Any, **kw: Any) -> Any:
        real(src, dst, **kw)
        with open(dst, "r+b") as fh:
            fh.truncate(100)
        _enospc()

    def elsewhere(*_: Any, **__: Any) -> None:  # the --rrd on another file system: copied
        raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))

    monkeypatch.setattr(shutil, "copyfile", half)
    monkeypatch.setattr(os, "link", elsewhere)
    rrd = tmp_path / "r.rrd"
    assert main(["run", DAY, "--out", str(tmp_path / "run"), "--rrd", str(rrd), *QUICK]) == 1
    assert "No space left" in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_read_only_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def read_only(*_: Any, **__: Any) -> str:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(tmp_path))

    monkeypatch.setattr(cli.tempfile, "mkdtemp", read_only)
    assert main(["run", DAY, "--out", str(tmp_path / "run"), *QUICK]) == 1
    assert "Read-only" in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a mode-555 folder")
def test_read_only_folder_for_real(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["run", DAY, "--out", str(ro / "run"), *QUICK]) == 1
        one_error_line(capsys.readouterr().err)
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# ------------------------------------------------------------------ signals


def _start(args: list[str], tmp_path: Path) -> tuple[subprocess.Popen[str], Path]:
    status = tmp_path / "status.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([EXE, "run", *args, "--status", str(status), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    return proc, status


def _wait_for(proc: subprocess.Popen[str], status: Path, sim_ms: int, phase: str = "with",
              limit_s: float = 300.0) -> dict[str, Any]:  # fmt: skip
    """Poll the status file until the run is in ``phase`` past ``sim_ms`` simulated."""
    t_end = time.monotonic() + limit_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        try:
            s = json.loads(status.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            s = {}
        if s.get("phase") == phase and s.get("sim_ms", 0) >= sim_ms:
            return s
        time.sleep(0.01)
    proc.kill()
    raise AssertionError("the run did not get there")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_mid_run_writes_the_partial_results(sig: int, code: int, tmp_path: Path) -> None:
    out, rrd = tmp_path / "day", tmp_path / "day.rrd"
    proc, status = _start([DAY, "--out", str(out), "--rrd", str(rrd)], tmp_path)
    seen = _wait_for(proc, status, 3_600_000)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    line = one_error_line(stderr)
    assert "interrupted" in line and str(out) in line
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True
    stop = s["stopped_at_ms"]
    assert seen["sim_ms"] <= stop < 86_400_000 and stop % 180_000 == 0
    assert s["sim_ms"] == stop and s["intervals"] == stop // 180_000
    assert json.loads((out / MARKER).read_text())["partial"] is True
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + s["intervals"]
    last = rows[-1].split(",")
    assert float(last[1]) * 60_000 == stop  # t_end_min of the last row
    arr = np.load(out / "arrays.npz")
    assert arr["e_b_kwh"].shape[0] == s["intervals"]
    data = read_scalars(rrd)
    t, v = data["/ger/DER1/soc"]
    assert t[-1] * 1000 == pytest.approx(stop) and v.size == s["intervals"]
    assert {p.name for p in tmp_path.iterdir()} == {"day", "day.rrd", "status.json"}


@pytest.mark.parametrize("phase", ["without", "with"])
def test_signal_during_a_pair(phase: str, tmp_path: Path) -> None:
    """compare_without runs twice.  Stopped in the second run: the run with sharing is
    whole, the one without partial, and the comparison covers what both completed.
    Stopped in the first: that run alone is written, partial, without a comparison."""
    pair = tmp_path / "pair.toml"
    pair.write_text(f'[case]\nextends = "{DAY}"\ncompare_without = true\n')
    out = tmp_path / "pair"
    proc, status = _start([str(pair), "--out", str(out), "--until", "12h"], tmp_path)
    _wait_for(proc, status, 3_600_000, phase=phase)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted" in one_error_line(stderr)
    s = json.loads((out / "summary.json").read_text())
    with_rows = (out / "timeseries.csv").read_text().splitlines()
    assert s["partial"] is True and s["success"] is False
    if phase == "without":
        assert s["stopped_at_ms"] == s["without"]["sim_ms"]
        assert s["with"]["partial"] is False and s["with"]["sim_ms"] == 12 * 3_600_000
        assert s["without"]["partial"] is True
        assert s["compared_intervals"] == s["without"]["intervals"] < s["with"]["intervals"]
        without_rows = (out / "timeseries_without.csv").read_text().splitlines()
        assert len(with_rows) == 1 + 240 and len(without_rows) == 1 + s["without"]["intervals"]
        assert (out / "fig13_tracking.png").is_file()
    else:
        assert s["with"]["partial"] is True and s["stopped_at_ms"] == s["with"]["sim_ms"]
        assert s["without"] is None and "compared_intervals" not in s
        assert len(with_rows) == 1 + s["with"]["intervals"]
        assert not (out / "timeseries_without.csv").exists()


def test_signal_between_device_subcases(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import ger_abm.studies.device_case as dc

    real = dc.run_subcase
    calls: list[str] = []

    def then_signal(case: Any, sub: Any, **kw: Any) -> Any:
        calls.append(sub.name)
        r = real(case, sub, **kw)
        os.kill(os.getpid(), signal.SIGTERM)
        return r

    monkeypatch.setattr(dc, "run_subcase", then_signal)
    old = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "dev"
    assert main(["run", str(SCEN / "case_4_3.toml"), "--out", str(out)]) == 143
    assert signal.getsignal(signal.SIGTERM) is old  # the handlers are put back
    assert "interrupted" in one_error_line(capsys.readouterr().err)
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and len(calls) == 1
    assert [x["name"] for x in s["subcases"]] == calls
    assert {p.name for p in tmp_path.iterdir()} == {"dev"}


@pytest.mark.parametrize("signals", [1, 2])
def test_signals_while_the_results_are_written(
    signals: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One signal after the run's end: the whole results are written, exit 130.  A second
    one aborts at once: nothing written, no temporary folder or file left."""

    class SignalsWhileDrawing(cli.NoFigures):
        def network(self, scenario: Any, result: Any, without: Any, out: Path) -> None:
            for _ in range(signals):
                os.kill(os.getpid(), signal.SIGINT)

    before = signal.getsignal(signal.SIGINT)
    args = ["run", DAY, "--out", str(tmp_path / "r"), "--rrd", str(tmp_path / "r.rrd"), *QUICK]
    assert main(args, figures=SignalsWhileDrawing()) == 130
    line = one_error_line(capsys.readouterr().err)
    assert signal.getsignal(signal.SIGINT) is before
    if signals == 2:
        assert "interrupted again" in line and list(tmp_path.iterdir()) == []
    else:
        assert "whole" in line and {p.name for p in tmp_path.iterdir()} == {"r", "r.rrd"}
        s = json.loads((tmp_path / "r" / "summary.json").read_text())
        assert s["partial"] is False and s["sim_ms"] == 900_000


def test_handlers_are_restored_after_a_run(tmp_path: Path) -> None:
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    assert main(["run", DAY, "--out", str(tmp_path / "r"), *QUICK]) == 0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


# ------------------------------------------------------------------ --connect and --spawn


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def _run_quick(extra: list[str], tmp_path: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """A 15-min run without figures (about 5 s here, most of it imports); the time-out is
    a guard against the old hangs (minutes), not a benchmark."""
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "ger_abm.cli", "run", DAY, "--out", str(out),
            "--rrd", str(tmp_path / "r.rrd"), *QUICK, *extra]  # fmt: skip
    return subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)  # a hang guard, not a timing check


def _env(**changes: str | None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    for k, v in changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def test_connect_to_a_closed_port_warns_and_runs_on(tmp_path: Path) -> None:
    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    r = _run_quick(["--connect", url], tmp_path, _env())
    assert r.returncode == 0, r.stderr
    line = one_error_line(r.stderr)
    assert line.startswith("warning: --connect") and url in line
    assert (tmp_path / "run" / "summary.json").is_file() and (tmp_path / "r.rrd").stat().st_size


@pytest.mark.parametrize("case", ["no viewer on PATH", "viewer on PATH", "a display that is not there"])
def test_spawn_without_a_display_warns_and_runs_on(case: str, tmp_path: Path) -> None:
    bindir = str(Path(sys.executable).parent)
    path = "/usr/bin:/bin" if case.startswith("no") else f"{bindir}:/usr/bin:/bin"
    env = _env(DISPLAY=None, WAYLAND_DISPLAY=None, WAYLAND_SOCKET=None, PATH=path)
    if case.startswith("a display"):
        if not (Path(bindir) / "rerun").is_file() or Path("/tmp/.X11-unix/X99").exists():
            pytest.skip("needs the rerun viewer and no X server on :99")
        env["DISPLAY"] = ":99"  # the viewer starts, finds no display and exits
    r = _run_quick(["--spawn"], tmp_path, env)
    assert r.returncode == 0, r.stderr
    assert one_error_line(r.stderr).startswith("warning: --spawn")
    assert (tmp_path / "run" / "summary.json").is_file() and (tmp_path / "r.rrd").stat().st_size


def test_bad_connect_url_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", DAY, "--out", str(tmp_path / "r"), "--connect", "localhost", *QUICK]) == 2
    assert "--connect" in one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_the_rrd_is_the_run_folder_s_recording_linked_or_copied(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rrd = tmp_path / "r.rrd"
    assert main(["run", DAY, "--out", str(tmp_path / "run"), "--rrd", str(rrd), *QUICK]) == 0
    inside = tmp_path / "run" / "recording.rrd"
    assert os.path.samefile(rrd, inside)  # one file system: one file, two names
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []

    def elsewhere(*_: Any, **__: Any) -> None:
        raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))

    monkeypatch.setattr(os, "link", elsewhere)
    other = tmp_path / "other.rrd"
    assert main(["run", DAY, "--out", str(tmp_path / "run2"), "--rrd", str(other), *QUICK]) == 0
    copy = tmp_path / "run2" / "recording.rrd"
    assert not os.path.samefile(other, copy) and other.read_bytes() == copy.read_bytes()
