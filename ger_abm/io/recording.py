"""rerun recordings of a run: every GER's series, the network graph, the messages.

Timeline ``sim_time`` (a duration since the start of the run).  Entity paths:

=================================  =================================================  =====
path                               what                                               unit
=================================  =================================================  =====
``ger/<name>/soc``                 state of charge ``(E_B - E_min)/(E_max - E_min)``   1
``ger/<name>/e_b``                 buffer energy at the end of each 3-min interval     kWh
``ger/<name>/e_ref``               the plan's reference E_ref at the interval's start  kWh
``ger/<name>/me_ref``              shifted reference ME_ref at the interval's start    kWh
``ger/<name>/p_b``                 mean buffer power (> 0 discharging)                 kW
``ger/<name>/r/<port>/p``          mean power of R-port ``<port>`` into the GER        kW
                                   (``<port>`` = the neighbour's name, or ``grid``)
``ger/<name>/mp_c``                compensation carried out (> 0 sent)                 kW
``ger/<name>/p_c``                 the FLC's clipped request (18)                      kW
``ger/<name>/de_ref``              dE_ref at the interval's end (16)                   kWh
``ger/<name>/m_a``                 emergency factor (17)                               1
``ger/<name>/dp``                  mean real-time variation                            kW
``ger/<name>/u_bus``               DC-bus voltage (device model on): at the end of     V
                                   every variation sample, and every ms in the
                                   scenario's capture windows
``ger/<name>/u_bus_min``, ``_max``  the bus voltage's extremes over each sample         V
``ger/<name>/p_b_ms``              B-layer power, every ms in the capture windows      kW
``network/graph``                  the GERs and their links (GraphNodes/GraphEdges)    -
``network/edge/<a>-<b>/p``         mean power on the link, into ``<a>``                kW
``network/delay/<a>-<b>``          each delivered message's one-way delay, at its      ms
                                   arrival
``network/messages``               one TextLog line per message: kind, sender,         -
                                   receiver, delay (or "lost")
=================================  =================================================  =====

A device case (case 4.3) records, per sub-case ``<sub>``, at every millisecond:
``ger/<sub>/u_bus`` (V), ``ger/<sub>/p_b`` and ``ger/<sub>/p_u`` (kW),
``ger/<sub>/conv/<C>/p`` (each converter's power from its node a to its node b, kW),
``ger/<sub>/port/<node>/u`` (each port's voltage, V) and the fault/fallback log as
``ger/<sub>/log`` (TextLog); see :func:`write_device_recording`.

Dense data goes through ``send_columns`` (one call per series), so a day of ten GERs
writes in well under a second.  ``set_log_time_enabled(False)`` keeps wall-clock times out
of the file.  A blueprint lays the recording out: one time-series panel per quantity with
the GERs as series, the graph, and the message log.

A live viewer gets the same data on a stream of its own, once it has been reached within a
time-out (:func:`reach_viewer` for ``--connect``, :func:`spawn_viewer` for ``--spawn``) and
delivered within another (:func:`stream_recording`); no viewer is never a reason to hang or
to lose the file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

if TYPE_CHECKING:
    from ger_abm.engine import SimulationResult

TIMELINE = "sim_time"
PANELS = (
    ("SOC", "soc"),
    ("E_B, E_ref and ME_ref (kWh)", ("e_b", "e_ref", "me_ref")),
    ("P_B (kW)", "p_b"),
    ("MP_c (kW)", "mp_c"),
    ("ΔE_ref (kWh)", "de_ref"),
    ("dP (kW)", "dp"),
    ("m_a", "m_a"),
    ("u_bus (V)", ("u_bus", "u_bus_min", "u_bus_max")),
)


def blueprint(names: tuple[str, ...]) -> rrb.Blueprint:
    """One panel per quantity, the GERs as its series; the graph and the message log."""
    views: list[rrb.View] = []
    for title, q in PANELS:
        qs = q if isinstance(q, tuple) else (q,)
        views.append(rrb.TimeSeriesView(name=title, origin="/ger",
                                        contents=[f"/ger/{n}/{x}" for n in names for x in qs]))  # fmt: skip
    views.append(rrb.TimeSeriesView(name="R-port powers (kW)", origin="/ger",
                                    contents=[f"/ger/{n}/r/**" for n in names]))  # fmt: skip
    views.append(rrb.GraphView(name="Network", origin="/network/graph"))
    views.append(rrb.TextLogView(name="Messages", origin="/network/messages"))
    views.append(rrb.TimeSeriesView(name="One-way delays (ms)", origin="/network/delay"))
    return rrb.Blueprint(rrb.Grid(*views), collapse_panels=True)


def dense_series(
    rec: rr.RecordingStream, entity: str, t_ms: np.ndarray, values: np.ndarray
) -> None:
    """Millisecond data in one columnar call: ``t_ms`` (N,) int ms, ``values`` (N,)."""
    rr.send_columns(
        entity,
        indexes=[
            rr.TimeColumn(
                TIMELINE, duration=np.asarray(t_ms, dtype=np.int64).astype("timedelta64[ms]")
            )
        ],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        recording=rec,
    )


def _series(rec: rr.RecordingStream, path: str, t_s: np.ndarray, values: np.ndarray) -> None:
    rr.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        recording=rec,
    )


def write_recording(
    res: SimulationResult,
    path: str | Path,
    *,
    application_id: str = "ger-abm",
    recording_id: str = "ger-abm-run",
    messages: bool = True,
) -> Path:
    """Write a run's recording to an ``.rrd`` file.

    Args:
        res: the run.
        path: the file to write.
        application_id, recording_id: the recording's identity (fixed: reproducible files).
        messages: include the message log.

    Returns:
        The file written.
    """
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(out)
    log_run(rec, res, messages=messages)
    rec.flush()
    rec.disconnect()
    return out


def log_run(rec: rr.RecordingStream, res: SimulationResult, *, messages: bool = True) -> None:
    """Log a run into ``rec`` (a file or a viewer): the blueprint, every series, the graph
    and the message log."""
    rr.send_blueprint(blueprint(res.names), recording=rec)
    # Series are stamped at the end of their interval, references at its start.
    t0 = res.t_ms / 1000.0
    t_end = t0 + 180.0
    e_lo, e_hi = res.e_min_kwh, res.e_max_kwh
    for i, name in enumerate(res.names):
        base = f"ger/{name}"
        if e_lo is not None and e_hi is not None:
            soc = (res.e_b_kwh[:, i] - e_lo[i]) / (e_hi[i] - e_lo[i])
            _series(rec, f"{base}/soc", t_end, soc)
        _series(rec, f"{base}/e_b", t_end, res.e_b_kwh[:, i])
        if res.me_ref_kwh is not None:
            _series(rec, f"{base}/me_ref", t0, res.me_ref_kwh[:, i])
        if res.e_ref_kwh is not None:
            _series(rec, f"{base}/e_ref", t0, res.e_ref_kwh[:, i])
        _series(rec, f"{base}/p_b", t_end, res.p_b_kw[:, i])
        _series(rec, f"{base}/mp_c", t_end, res.mp_c_kw[:, i])
        _series(rec, f"{base}/p_c", t0, res.p_c_kw[:, i])
        _series(rec, f"{base}/de_ref", t_end, res.delta_e_ref_kwh[:, i])
        _series(rec, f"{base}/m_a", t0, res.m_a[:, i])
        _series(rec, f"{base}/dp", t_end, res.dp_kw[:, i])
        if res.u_bus is not None and res.u_bus["t_ms"].size:
            _u_bus_series(rec, base, res.u_bus, i)
        if res.ext_kw is not None and np.any(res.ext_kw[:, i] != 0):
            _series(rec, f"{base}/r/grid/p", t_end, res.ext_kw[:, i])
    for k, (a, b) in enumerate(res.edges):
        na, nb = res.names[a], res.names[b]
        _series(rec, f"ger/{na}/r/{nb}/p", t_end, res.edge_kw[:, k])
        _series(rec, f"ger/{nb}/r/{na}/p", t_end, -res.edge_kw[:, k])
        _series(rec, f"network/edge/{na}-{nb}/p", t_end, res.edge_kw[:, k])
    rr.log("network/graph", rr.GraphNodes(list(res.names), labels=list(res.names)),
           rr.GraphEdges([(res.names[a], res.names[b]) for a, b in res.edges],
                         graph_type="undirected"), static=True, recording=rec)  # fmt: skip
    log = res.message_log
    if messages and log is not None and log["kind"].size:
        order = np.argsort(log["sent_ms"], kind="stable")
        status = log.get("status")
        why = {"lost": "lost", "down": "dropped: link down", "in_flight": "in flight at the end"}
        text = [
            f"{log['kind'][j]} {res.names[log['src'][j]]} -> {res.names[log['dst'][j]]}: "
            + (f"delay {log['delay_ms'][j]} ms" if log["delay_ms"][j] >= 0
               else why.get(str(status[j]) if status is not None else "lost", "lost"))
            for j in order
        ]  # fmt: skip
        rr.send_columns(
            "network/messages",
            indexes=[rr.TimeColumn(TIMELINE, duration=log["sent_ms"][order] / 1000.0)],
            columns=rr.TextLog.columns(text=text),
            recording=rec,
        )
        _delay_series(rec, res.names, res.edges, log)


def _delay_series(rec: rr.RecordingStream, names: tuple[str, ...],
                  edges: tuple[tuple[int, int], ...], log: dict[str, np.ndarray]) -> None:  # fmt: skip
    """``network/delay/<a>-<b>``: each delivered message's one-way delay (ms), stamped at
    its arrival; the link named by its GERs as its edge ``(a, b)`` is."""
    ok = log["delay_ms"] >= 0
    lo = np.minimum(log["src"], log["dst"])
    hi = np.maximum(log["src"], log["dst"])
    arrive = log["sent_ms"] + log["delay_ms"]
    for a, b in edges:
        mine = ok & (lo == min(a, b)) & (hi == max(a, b))
        if not mine.any():
            continue
        order = np.argsort(arrive[mine], kind="stable")
        _series(rec, f"network/delay/{names[a]}-{names[b]}", arrive[mine][order] / 1000.0,
                log["delay_ms"][mine][order].astype(float))  # fmt: skip


# ------------------------------------------------------------------ live viewers
#
# rerun's own ``connect_grpc`` returns at once and then retries in the background: a
# closed port shows only when the data is flushed (minutes of retries, or an error on
# exit), and ``spawn`` without a display waits for a viewer that has already died.  So a
# viewer is reached first with a plain TCP probe within a time-out, and the data goes to it
# on a stream of its own (the file is written by :func:`write_recording` either way).

VIEWER_PORT = 9876
_URL_SCHEMES = {"rerun": 9876, "rerun+http": 9876, "rerun+https": 443}


class ViewerUnavailable(Exception):
    """No viewer could be reached in time; the message says why (one line)."""


def parse_viewer_url(url: str) -> tuple[str, int]:
    """``rerun+http://HOST:PORT/proxy`` -> (host, port); ValueError if it is not one."""
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"{url!r}: {exc}") from None
    if parts.scheme not in _URL_SCHEMES or not parts.hostname or parts.path != "/proxy":
        raise ValueError(
            f"{url!r} must be a viewer's gRPC URL, e.g. rerun+http://127.0.0.1:9876/proxy"
        )
    return parts.hostname, port if port is not None else _URL_SCHEMES[parts.scheme]


def _listening(host: str, port: int, timeout_s: float) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def reach_viewer(url: str, timeout_s: float = 3.0) -> str:
    """Check that something listens at ``url`` within ``timeout_s``; return the URL."""
    host, port = parse_viewer_url(url)
    if not _listening(host, port, timeout_s):
        raise ViewerUnavailable(f"no viewer answers at {host}:{port} (within {timeout_s:g} s)")
    return url


def spawn_viewer(
    port: int = VIEWER_PORT,
    timeout_s: float = 8.0,
    give_up: Callable[[], bool] | None = None,
) -> str:
    """Start a rerun viewer listening on ``port`` (or use one that already listens there,
    as rerun's own spawn does) and return its URL once it listens, within ``timeout_s``.

    Raises ViewerUnavailable at once when there is no display (Linux: neither DISPLAY nor
    WAYLAND_DISPLAY; checked first) or no ``rerun`` executable (on PATH or beside this
    Python), and when the viewer exits or does not listen in time (it is then stopped)."""
    import os
    import shutil
    import subprocess
    import sys
    import time

    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if sys.platform.startswith("linux") and not any(
        os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
    ):
        raise ViewerUnavailable("no display (DISPLAY and WAYLAND_DISPLAY are unset)")
    if _listening("127.0.0.1", port, 0.5):
        return url
    exe = shutil.which("rerun")
    if exe is None:
        beside = Path(sys.executable).with_name("rerun")
        exe = str(beside) if beside.is_file() else None
    if exe is None:
        raise ViewerUnavailable("no 'rerun' viewer executable on PATH")
    proc = subprocess.Popen(
        [exe, "--port", str(port), "--expect-data-soon"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, env={**os.environ, "RERUN_APP_ONLY": "true"},
    )  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (give_up is not None and give_up()):
        if proc.poll() is not None:
            raise ViewerUnavailable(f"the viewer exited (code {proc.returncode}) before it listened")
        if _listening("127.0.0.1", port, 0.2):
            # Its server listens before its window opens: one that cannot open a window
            # exits a moment later.
            time.sleep(0.5)
            if proc.poll() is not None:
                raise ViewerUnavailable(f"the viewer exited (code {proc.returncode}) as it "
                                        "opened its window")  # fmt: skip
            return url
        time.sleep(0.1)
    proc.terminate()
    if give_up is not None and give_up():
        raise ViewerUnavailable("stopped waiting for the viewer (the run was interrupted)")
    raise ViewerUnavailable(f"the viewer did not listen on port {port} within {timeout_s:g} s")


def stream_recording(
    res: SimulationResult,
    url: str,
    *,
    timeout_s: float = 5.0,
    application_id: str = "ger-abm",
    recording_id: str = "ger-abm-run",
    messages: bool = True,
) -> None:
    """Send a run to the viewer at ``url`` (reached with :func:`reach_viewer` or
    :func:`spawn_viewer`); raise ViewerUnavailable if it is not all delivered in
    ``timeout_s``.  The viewer is probed again first (it may have gone during the run)."""
    reach_viewer(url, timeout_s=1.0)
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.connect_grpc(url)
    try:
        log_run(rec, res, messages=messages)
        rec.flush(timeout_sec=timeout_s)
    except RuntimeError as exc:
        raise ViewerUnavailable(str(exc).splitlines()[0]) from None
    finally:
        rec.disconnect()


def _u_bus_series(rec: rr.RecordingStream, base: str, u: dict[str, np.ndarray], i: int) -> None:
    """One GER's u_bus: sample ends merged with the 1 ms captures; the per-sample extremes."""
    t_ms = np.concatenate([u["t_ms"], u["trace_t_ms"]])
    vals = np.concatenate([u["end_v"][:, i], u["trace_v"][:, i] if u["trace_v"].size else []])
    order = np.argsort(t_ms, kind="stable")
    t_ms, vals = t_ms[order], vals[order]
    keep = np.concatenate([[True], np.diff(t_ms) > 0])  # a sample end inside a capture
    dense_series(rec, f"{base}/u_bus", t_ms[keep], vals[keep])
    dense_series(rec, f"{base}/u_bus_min", u["t_ms"], u["min_v"][:, i])
    dense_series(rec, f"{base}/u_bus_max", u["t_ms"], u["max_v"][:, i])
    if u["trace_t_ms"].size:
        dense_series(rec, f"{base}/p_b_ms", u["trace_t_ms"], u["trace_p_b_kw"][:, i])


def write_device_recording(
    runs: list[Any],
    path: str | Path,
    *,
    application_id: str = "ger-abm",
    recording_id: str = "ger-abm-device",
) -> Path:
    """Write a device case's sub-cases (``SubcaseRun``s of :mod:`ger_abm.studies.device_case`)
    at 1 ms, columnar, with a panel per quantity and the sub-cases as series."""
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(out)
    subs = [r.sub.name for r in runs]
    views = [
        rrb.TimeSeriesView(name="u_bus (V)", origin="/ger", contents=[f"/ger/{s}/u_bus" for s in subs]),
        rrb.TimeSeriesView(name="P_B and P_U (kW)", origin="/ger",
                           contents=[f"/ger/{s}/{q}" for s in subs for q in ("p_b", "p_u")]),
        rrb.TimeSeriesView(name="Converter powers (kW)", origin="/ger",
                           contents=[f"/ger/{s}/conv/**" for s in subs]),
        rrb.TimeSeriesView(name="Port voltages (V)", origin="/ger",
                           contents=[f"/ger/{s}/port/**" for s in subs]),
        rrb.TextLogView(name="Faults and fallbacks", origin="/ger"),
    ]  # fmt: skip
    rr.send_blueprint(rrb.Blueprint(rrb.Grid(*views), collapse_panels=True), recording=rec)
    for r in runs:
        base = f"ger/{r.sub.name}"
        dense_series(rec, f"{base}/u_bus", r.t_ms, r.u_bus_v)
        dense_series(rec, f"{base}/p_b", r.t_ms, r.p_b_kw)
        dense_series(rec, f"{base}/p_u", r.t_ms, r.p_u_kw)
        for name, p in r.p_conv_kw.items():
            dense_series(rec, f"{base}/conv/{name}/p", r.t_ms, p)
        for node, v in r.port_v.items():
            dense_series(rec, f"{base}/port/{node}/u", r.t_ms, v)
        if r.log:
            rr.send_columns(
                f"{base}/log",
                indexes=[
                    rr.TimeColumn(TIMELINE, duration=np.array([t for t, _ in r.log]) / 1000.0)
                ],
                columns=rr.TextLog.columns(text=[m for _, m in r.log]),
                recording=rec,
            )
    rec.flush()
    rec.disconnect()
    return out


def read_scalars(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read every scalar series of a recording back: ``{entity: (t_s, values)}``."""
    import rerun.chunk as rc

    out: dict[str, tuple[list[float], list[float]]] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "Scalars:scalars" not in names or TIMELINE not in names:
            continue
        t = batch.column(TIMELINE).to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
        v = [x[0] for x in batch.column("Scalars:scalars").to_pylist()]
        ts, vs = out.setdefault(chunk.entity_path, ([], []))
        ts.extend(t.tolist())
        vs.extend(v)
    return {k: (np.array(t), np.array(v)) for k, (t, v) in out.items()}
