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
``network/messages``               one TextLog line per message: send time, kind,      -
                                   sender, receiver, delay (or "lost")
``network/<q>/min``, ``mean``,      over the GERs (``<q>``: soc, de_ref, p_b, mp_c,      as q
``max``                            u_bus)
``network/u_bus/band_lo``, ``_hi``  99 % and 101 % of rated                             V
``network/delay_all``              every delivered message's delay, all links          ms
``network/lost/<a>-<b>``, ``all``   messages lost or dropped so far                     1
``network/map/...``                the network picture (nodes, names, links, flow,     -
                                   messages on their way); ``network/key`` its key
``network/events``                 TextLog: every event of ``res.event_log`` at its    -
                                   ``t_ms``, prefixed by its GER, ``link <a>-<b>`` or
                                   ``network``; WARN (fault, trip, invariant) or INFO
``ger/<name>/events``              TextLog: the events of GER ``<name>`` (those that   -
                                   have any)
``ger/<name>/fault_active``        1 while a fault or protection episode of the GER    1
                                   is open, else 0 (steps; GERs that have any)
``network/fault_active/<a>-<b>``   the same for a link's own episodes (no GER)         1
``network/faults_open``            fault and protection episodes open, all GERs and    1
                                   links (steps)
``ger/<name>/soc_events/<kind>``   a marker at each event of the kind, on the GER's    1
                                   SOC line (interpolated between interval ends)
=================================  =================================================  =====

A fault or protection episode is open from ``t_ms`` to ``end_ms`` (at least 1 ms;
``end_ms`` None: to the run's end); a TextLog line of an event with an end reads
``... (until 12.345 s)``.  A run without events writes none of these paths.

A device case (case 4.3) records, per sub-case ``<sub>``, at every millisecond:
``ger/<sub>/u_bus`` (V), ``ger/<sub>/p_b`` and ``ger/<sub>/p_u`` (kW),
``ger/<sub>/conv/<C>/p`` (each converter's power from its node a to its node b, kW),
``ger/<sub>/port/<node>/u`` (each port's voltage, V) and the fault/fallback log as
``ger/<sub>/log`` (TextLog); see :func:`write_device_recording`.

Dense data goes through ``send_columns`` (one call per series); the per-interval series
of all GERs go in one Arrow batch per time vector (:func:`_many_series`), so a day of ten
GERs writes in well under a second and a 1,000-GER hour in a few seconds.
``set_log_time_enabled(False)`` keeps wall-clock times out of the file.  A blueprint
(:func:`blueprint`) lays the recording out: a tab per topic, every time-series view on the
whole run, the time cursor at the run's end, an Events tab where the run has events; above
:data:`PER_GER_MAX` GERs the default views draw the network's aggregates and the focus
GERs (and no GER's own event log).  ``docs/viewing.md`` describes
every view.

A live viewer gets the same data on a stream of its own, once it has been reached within a
time-out (:func:`reach_viewer` for ``--connect``, :func:`spawn_viewer` for ``--spawn``) and
delivered within another (:func:`stream_recording`); no viewer is never a reason to hang or
to lose the file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ger_abm.engine.recorder import by_edge

if TYPE_CHECKING:
    from ger_abm.engine import SimulationResult

TIMELINE = "sim_time"
#: Up to this many GERs the default views draw every GER; above it they draw the network's
#: aggregates and the focus GERs (every GER's series is recorded either way).
PER_GER_MAX = 12
#: How many focus GERs (the largest RMS dE_ref first) get views of their own.
FOCUS = 3
#: The viewer plays a whole run in about this many seconds.
PLAY_S = 60.0
#: A lost (or dropped) message stays marked on its link this long after it was sent, ms.
LOST_SHOW_MS = 1000
#: A message in flight moves along its link in steps of this many ms.
FLIGHT_STEP_MS = 4
#: The network picture spans [-MAP_SCALE, MAP_SCALE] in both directions.
MAP_SCALE = 100.0
#: Above this many message positions the picture leaves the messages in flight out (the
#: message log, delays and losses are recorded whatever the size).
MAX_FLIGHT_POINTS = 3_000_000
AGGREGATES = ("min", "mean", "max")
_AGG_COLOURS = {"min": (90, 150, 255), "mean": (235, 235, 235), "max": (255, 110, 90)}
_KIND_COLOURS = {"pc": (255, 210, 60), "offer": (60, 210, 255), "accept": (90, 230, 120),
                 "plan": (230, 110, 255)}  # fmt: skip
_LOST_COLOUR = (255, 40, 40)
# viridis at 0, 0.25, 0.5, 0.75, 1 (node colour by SOC)
_VIRIDIS = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)],
                    dtype=float)  # fmt: skip


def _colormap(x: np.ndarray, stops: np.ndarray = _VIRIDIS) -> np.ndarray:
    """RGB uint8 of ``x`` in [0, 1] (clipped) on a piecewise-linear map through ``stops``."""
    x = np.clip(np.nan_to_num(np.asarray(x, dtype=float)), 0.0, 1.0) * (len(stops) - 1)
    k = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - k)[..., None]
    return np.round(stops[k] * (1 - f) + stops[k + 1] * f).astype(np.uint8)


def node_positions(n: int, edges: tuple[tuple[int, int], ...] | list[tuple[int, int]],
                   seed: int = 0) -> np.ndarray:  # fmt: skip
    """Fixed positions of a network's GERs, (n, 2), centred, the largest coordinate 1.

    Kamada-Kawai's layout up to 300 GERs (deterministic: it starts from the circle), a
    spring layout seeded by ``seed`` above; the same graph always gets the same picture."""
    import networkx as nx

    if n == 0:
        return np.zeros((0, 2))
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(edges)
    if n == 1:
        pos = {0: np.zeros(2)}
    elif n <= 300:
        pos = nx.kamada_kawai_layout(g)
    else:
        pos = nx.spring_layout(g, seed=seed, iterations=15)
    xy = np.array([pos[i] for i in range(n)], dtype=float)
    xy -= (xy.max(axis=0) + xy.min(axis=0)) / 2
    span = float(np.abs(xy).max())
    return xy / span if span > 0 else xy


def soc_of(res: SimulationResult) -> np.ndarray | None:
    """(K, n) state of charge at each interval's end, or None without the buffers' bounds."""
    if res.e_min_kwh is None or res.e_max_kwh is None:
        return None
    return np.asarray((res.e_b_kwh - res.e_min_kwh) / (res.e_max_kwh - res.e_min_kwh))


def focus_gers(res: SimulationResult, k: int = FOCUS) -> tuple[int, ...]:
    """The ``k`` GERs with the largest RMS dE_ref (ties: the first), largest first."""
    rms = np.sqrt(np.mean(np.asarray(res.delta_e_ref_kwh) ** 2, axis=0))
    return tuple(int(i) for i in np.argsort(-rms, kind="stable")[:k])


def worst_u_bus_ger(res: SimulationResult) -> int | None:
    """The GER whose bus voltage strays furthest from rated (None without a device model)."""
    u = res.u_bus
    if u is None or u["t_ms"].size == 0:
        return None
    rated = float(u["u_rated_v"])
    dev = np.maximum(np.abs(u["max_v"] - rated), np.abs(u["min_v"] - rated)).max(axis=0)
    return int(np.argmax(dev))


def _full_range() -> dict[str, Any]:
    """A time-series view's arguments that show the whole run, whatever the time cursor."""
    inf = rrb.TimeRangeBoundary.infinite()
    return {"time_ranges": rrb.VisibleTimeRange(TIMELINE, start=inf, end=inf),
            "axis_x": rrb.TimeAxis(view_range=rrb.TimeRange(start=inf, end=inf))}  # fmt: skip


def _ts(name: str, contents: list[str] | str, origin: str = "/",
        legend: bool = True) -> rrb.TimeSeriesView:  # fmt: skip
    """A time-series view on the whole run; ``legend=False`` for many series (a legend
    would hide some: hovering a line names it)."""
    return rrb.TimeSeriesView(name=name, origin=origin, contents=contents, **_full_range(),
                              plot_legend=rrb.PlotLegend(visible=legend))  # fmt: skip


def _per_ger(res: SimulationResult, q: str, title: str, unit: str,
             marks: tuple[str, ...] = ()) -> rrb.TimeSeriesView:  # fmt: skip
    """Every GER's ``q`` (a small network) or the network's min, mean and max (a large one);
    ``marks``: the GERs whose events are marked on their line (``ger/<name>/<q>_events``;
    the legend is then left off, hovering names a line or a marker)."""
    if len(res.names) <= PER_GER_MAX:
        return _ts(f"{title} of each GER ({unit})" + (", events marked" if marks else ""),
                   [f"/ger/{n}/{q}" for n in res.names]
                   + [f"/ger/{n}/{q}_events/**" for n in marks],
                   origin="/ger", legend=len(res.names) <= 4 and not marks)
    return _ts(f"{title}: network min, mean, max ({unit})", "$origin/**", origin=f"/network/{q}")


def blueprint(res: SimulationResult, *, active: str | None = None) -> rrb.Blueprint:
    """The recording's layout: a tab per topic, every time-series view on the whole run, the
    time cursor at the run's end, playing the run in about :data:`PLAY_S` s.

    Tabs: Overview (network SOC, dE_ref and u_bus as min/mean/max, the picture), Energy,
    Powers, Voltages (with the device model), Messages, Network, and Events where the run
    has any (:func:`_events_tab`); ``active`` names the tab shown first (default Overview).
    Up to :data:`PER_GER_MAX` GERs, a GER's panel of its own (E_B of a focus GER, u_bus of
    the worst) has its event log beside it, and the SOC view marks the events."""
    names = res.names
    focus = [names[i] for i in focus_gers(res)]
    small = len(names) <= PER_GER_MAX
    has_u = res.u_bus is not None and res.u_bus["t_ms"].size > 0
    with_events = set(event_gers(res)[0]) & set(names) if small else set()

    def beside_log(view: rrb.TimeSeriesView, name: str) -> rrb.View | rrb.Container:
        """``view`` with GER ``name``'s event log on its right, where it has events."""
        if name not in with_events:
            return view
        return rrb.Horizontal(view, _event_log_view(f"{name}: events", f"/ger/{name}/events"),
                              column_shares=[3, 2])  # fmt: skip

    def network_map() -> rrb.Spatial2DView:
        return rrb.Spatial2DView(
            name="Network: SOC, link power, messages", origin="/network/map",
            visual_bounds=rrb.VisualBounds2D(x_range=[-1.1 * MAP_SCALE, 1.1 * MAP_SCALE],
                                             y_range=[-1.1 * MAP_SCALE, 1.1 * MAP_SCALE]),
        )  # fmt: skip

    overview = [
        _ts("SOC: network min, mean, max", "$origin/**", origin="/network/soc"),
        _ts("ΔE_ref: network min, mean, max (kWh)", "$origin/**", origin="/network/de_ref"),
        _ts("u_bus: network min, mean, max, ±1 % (V)", "$origin/**", origin="/network/u_bus")
        if has_u else _ts("P_B: network min, mean, max (kW)", "$origin/**", origin="/network/p_b"),
        network_map(),
    ]  # fmt: skip
    energy = [
        _per_ger(res, "soc", "SOC", "1", tuple(n for n in names if n in with_events)),
        _per_ger(res, "de_ref", "ΔE_ref", "kWh"),
        *[beside_log(_ts(f"{n}: E_B, E_ref, ME_ref (kWh)",
                         [f"/ger/{n}/{q}" for q in ("e_b", "e_ref", "me_ref")],
                         origin=f"/ger/{n}"), n) for n in focus],
    ]  # fmt: skip
    if small:
        energy.append(_ts("m_a of each GER (1)", [f"/ger/{n}/m_a" for n in names], origin="/ger",
                          legend=False))
    ports = [f"/ger/{n}/r/**" for n in (names if small else focus)]
    powers = [
        _per_ger(res, "p_b", "P_B, > 0 discharging,", "kW"),
        _ts("R-port powers into the GER (kW)" if small else
            f"R-port powers of {', '.join(focus)} (kW)", ports, origin="/ger", legend=False),
        _per_ger(res, "mp_c", "MP_c, > 0 sent,", "kW"),
        _ts("dP of each GER (kW)", [f"/ger/{n}/dp" for n in names], origin="/ger",
                legend=False) if small
        else _ts(f"dP of {', '.join(focus)} (kW)", [f"/ger/{n}/dp" for n in focus], origin="/ger"),
    ]  # fmt: skip
    tabs: list[rrb.Container] = [
        rrb.Grid(*overview, name="Overview", grid_columns=2),
        rrb.Grid(*energy, name="Energy", grid_columns=2),
        rrb.Grid(*powers, name="Powers", grid_columns=2),
    ]
    if has_u:
        worst = names[worst_u_bus_ger(res) or 0]
        tabs.append(rrb.Vertical(
            _ts("u_bus: network min, mean, max, ±1 % (V)", "$origin/**", origin="/network/u_bus"),
            beside_log(_ts(
                f"u_bus of {worst} (furthest from rated) with its min and max per sample (V)",
                [f"/ger/{worst}/u_bus", f"/ger/{worst}/u_bus_min", f"/ger/{worst}/u_bus_max"],
                origin=f"/ger/{worst}"), worst),
            *_capture_view(res),
            name="Voltages",
        ))  # fmt: skip
    tabs.append(rrb.Horizontal(
        rrb.TextLogView(name="Messages (sent at)", origin="/network/messages",
                        columns=rrb.TextLogColumns(text_log_columns=["body"])),
        rrb.Vertical(
            _ts("One-way delay of each delivered message, per link (ms)", "$origin/**",
                origin="/network/delay", legend=False) if small else
            _ts("One-way delay of each delivered message, all links (ms)", "/network/delay_all"),
            _ts("Messages lost or dropped so far, all links and per link" if small else
                "Messages lost or dropped so far, all links", "$origin/**" if small else
                "/network/lost/all", origin="/network/lost" if small else "/"),
        ),
        column_shares=[3, 2], name="Messages",
    ))  # fmt: skip
    tabs.append(rrb.Horizontal(
        rrb.Vertical(network_map(), rrb.TextDocumentView(name="Key", origin="/network/key"),
                     row_shares=[5, 1]),
        _ts("Link powers, into the first GER (kW)", "$origin/**", origin="/network/edge",
            legend=False)
        if small else _ts("P_B: network min, mean, max (kW)", "$origin/**", origin="/network/p_b"),
        column_shares=[3, 2], name="Network",
    ))  # fmt: skip
    if res.event_log:
        tabs.append(_events_tab(res))
    titles = [t.name for t in tabs]
    if active is not None and active not in titles:
        raise ValueError(f"active = {active!r} must be one of {titles}")
    end_s = max(res.sim_ms / 1000.0, float(res.t_ms[-1]) / 1000.0 + 180.0 if res.t_ms.size else 0)
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=titles.index(active) if active else 0),
        rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed",
                      playback_speed=max(1.0, end_s / PLAY_S)),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )  # fmt: skip


def _event_log_view(name: str, origin: str) -> rrb.TextLogView:
    """A TextLog view of ``origin``: level and text (and the time)."""
    columns = rrb.TextLogColumns(text_log_columns=["loglevel", "body"])
    return rrb.TextLogView(name=name, origin=origin, columns=columns)


def _events_tab(res: SimulationResult) -> rrb.Container:
    """The Events tab: the network's event log; beside it, up to :data:`PER_GER_MAX` GERs,
    each GER's and link's fault or protection episodes as 0/1 steps, the SOC of the GERs
    with events with the events marked, and each GER's own log (a tab each); above, the
    number of episodes open."""
    log = _event_log_view("Events: GER or link, what happened", "/network/events")
    gers, episode_gers, links = event_gers(res)
    if len(res.names) > PER_GER_MAX:
        if not episode_gers and not links:
            return rrb.Horizontal(log, name="Events")
        return rrb.Horizontal(log, _ts("Fault or protection episodes open, all GERs and links",
                                       "/network/faults_open", legend=False),
                              column_shares=[3, 2], name="Events")  # fmt: skip
    known = [n for n in gers if n in res.names]
    right: list[rrb.View | rrb.Container] = []
    if episode_gers or links:
        right.append(_ts("Fault or protection open (1) or not (0), per GER and link",
                         [f"/ger/{n}/fault_active" for n in episode_gers]
                         + [f"/network/fault_active/{e}" for e in links],
                         legend=len(episode_gers) + len(links) <= 6))  # fmt: skip
    if known and soc_of(res) is not None:
        right.append(_ts("SOC of the GERs with events (1), events marked",
                         [f"/ger/{n}/{q}" for n in known for q in ("soc", "soc_events/**")],
                         origin="/ger", legend=len(known) <= 2))  # fmt: skip
    if gers:
        right.append(rrb.Tabs(*[_event_log_view(n, f"/ger/{n}/events") for n in gers]))
    if not right:
        return rrb.Horizontal(log, name="Events")
    return rrb.Horizontal(log, rrb.Vertical(*right), column_shares=[2, 3], name="Events")


def _capture_view(res: SimulationResult) -> list[rrb.TimeSeriesView]:
    """u_bus over the GERs every ms in the first capture window (none: no window)."""
    assert res.u_bus is not None
    tt = res.u_bus["trace_t_ms"]
    if tt.size == 0:
        return []
    gaps = np.flatnonzero(np.diff(tt) != 1)
    a, b = float(tt[0]) / 1000.0, float(tt[gaps[0] if gaps.size else -1]) / 1000.0
    span = rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=a),
                         end=rrb.TimeRangeBoundary.absolute(seconds=b))  # fmt: skip
    return [rrb.TimeSeriesView(
        name=f"u_bus: network min, mean, max every ms, capture window {a:g}-{b:g} s (V)",
        origin="/network/u_bus", contents="$origin/**", axis_x=rrb.TimeAxis(view_range=span))]  # fmt: skip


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


_SCALAR_META = {b"rerun:kind": b"data", b"rerun:archetype": b"rerun.archetypes.Scalars",
                b"rerun:component": b"Scalars:scalars",
                b"rerun:component_type": b"rerun.components.Scalar"}  # fmt: skip


def _many_series(rec: rr.RecordingStream, t_s: np.ndarray, series: dict[str, np.ndarray]) -> None:
    """Many scalar series on the same times in one call: one Arrow column per entity (the
    same chunks as :func:`_series` makes one ``send_columns`` call each, without its cost
    per call, which dominates for thousands of short series)."""
    import pyarrow as pa

    if not series:
        return
    t_ns = np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)
    fields = [pa.field(TIMELINE, pa.duration("ns"))]
    arrays: list[pa.Array] = [pa.array(t_ns, type=pa.duration("ns"))]
    for path, values in series.items():
        entity = path if path.startswith("/") else f"/{path}"
        fields.append(pa.field(f"{entity}:Scalars:scalars", pa.float64(),
                               metadata={**_SCALAR_META, b"rerun:entity_path": entity.encode()}))  # fmt: skip
        arrays.append(pa.array(np.asarray(values, dtype=np.float64)))
    rr.send_record_batch(pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields)),
                         recording=rec, index=TIMELINE)  # fmt: skip


def _style(rec: rr.RecordingStream, path: str, name: str, colour: tuple[int, int, int],
           width: float = 1.5) -> None:  # fmt: skip
    rr.log(path, rr.SeriesLines(names=name, colors=[colour], widths=width), static=True,
           recording=rec)  # fmt: skip


def _aggregates(rec: rr.RecordingStream, base: str, t_s: np.ndarray, x: np.ndarray,
                dense: bool = False) -> None:  # fmt: skip
    """``<base>/min``, ``/mean``, ``/max`` of ``x`` (K, n) over the GERs at each time."""
    for a, v in (("min", x.min(axis=1)), ("mean", x.mean(axis=1)), ("max", x.max(axis=1))):
        (dense_series if dense else _series)(rec, f"{base}/{a}", t_s, v)
        _style(rec, f"{base}/{a}", a, _AGG_COLOURS[a], 2.0 if a == "mean" else 1.5)


# ------------------------------------------------------------------ the run's events
#
# ``res.event_log``: faults, the model's responses, protection (curtailment), trips and
# invariant violations, each a dict (``SimulationResult.event_log``).

#: Event kinds logged at level WARN (the others at INFO).
WARN_KINDS = frozenset({"fault", "trip", "invariant"})
#: Event kinds whose episodes (``t_ms`` to ``end_ms``) a ``fault_active`` series marks.
EPISODE_KINDS = frozenset({"fault", "protection"})
#: Each kind's marker on the SOC lines: colour and shape.
_SHAPE = rr.components.MarkerShape
EVENT_MARKERS = {"fault": ((255, 60, 60), _SHAPE.Down), "response": ((90, 230, 120), _SHAPE.Up),
                 "protection": ((255, 170, 60), _SHAPE.Diamond),
                 "trip": ((255, 60, 220), _SHAPE.Cross),
                 "invariant": ((255, 235, 40), _SHAPE.Asterisk)}  # fmt: skip


def _events(res: SimulationResult) -> list[dict[str, Any]]:
    """The run's events by start time (stable: the log's order among equal times)."""
    return sorted(res.event_log, key=lambda e: int(e["t_ms"]))


def event_gers(res: SimulationResult) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """The GERs with events (in the network's order, then any other name as met), those
    with fault or protection episodes, and the links with episodes of their own (no GER)."""
    order = {n: i for i, n in enumerate(res.names)}
    gers: dict[str, bool] = {}
    links: dict[str, None] = {}
    for e in _events(res):
        episode = e["kind"] in EPISODE_KINDS
        if e.get("ger") is not None:
            gers[e["ger"]] = gers.get(e["ger"], False) or episode
        elif e.get("edge") is not None and episode:
            links[e["edge"]] = None
    named = sorted(gers, key=lambda n: order.get(n, len(order)))
    return (tuple(named), tuple(n for n in named if gers[n]), tuple(links))


def _event_line(e: dict[str, Any]) -> str:
    """An event's text, with its end where it has one (``(until 12.345 s)``)."""
    end = e.get("end_ms")
    if end is None or int(end) == int(e["t_ms"]):
        return str(e["text"])
    return f"{e['text']} (until {int(end) / 1000:.3f} s)"


def _event_who(e: dict[str, Any]) -> str:
    """Whom an event concerns, for the network's log: the GER, the link or the network."""
    ger, edge = e.get("ger"), e.get("edge")
    if ger is not None:
        return f"{ger}, link {edge}" if edge is not None else str(ger)
    return f"link {edge}" if edge is not None else "network"


def episodes_open(events: list[dict[str, Any]], run_end_ms: int) -> tuple[np.ndarray, np.ndarray]:
    """How many of ``events``' episodes are open, as a step function: (times ms, count)
    at 0, at each start and end, and at ``run_end_ms``.  An episode is open from ``t_ms``
    to ``end_ms`` (at least 1 ms; ``end_ms`` None: to the run's end and beyond)."""
    starts = np.sort(np.array([int(e["t_ms"]) for e in events], dtype=np.int64))
    ends = np.sort(np.array([max(int(e["end_ms"]), int(e["t_ms"]) + 1) for e in events
                             if e.get("end_ms") is not None], dtype=np.int64))  # fmt: skip
    times = np.unique(np.concatenate([[0], starts, ends, [run_end_ms]]))
    count = np.searchsorted(starts, times, "right") - np.searchsorted(ends, times, "right")
    keep = np.concatenate([[True], np.diff(count) != 0])
    keep[-1] = True
    return times[keep], count[keep].astype(np.float64)


#: The ``fault_active`` steps' colours, in turn (GERs, then links).
_STEP_COLOURS = ((255, 110, 90), (90, 150, 255), (90, 230, 120), (230, 110, 255),
                 (255, 210, 60), (60, 210, 255), (235, 235, 235))  # fmt: skip


def _step_style(rec: rr.RecordingStream, path: str, name: str, k: int = -1) -> None:
    """A step series' style: drawn as steps (the value holds until the next), colour ``k``
    of :data:`_STEP_COLOURS` in turn."""
    rr.log(path, rr.SeriesLines(names=name, interpolation_mode="StepAfter", widths=2.0,
                                colors=[_STEP_COLOURS[k % len(_STEP_COLOURS)]]),
           static=True, recording=rec)  # fmt: skip


def _ms(t_ms: np.ndarray) -> rr.TimeColumn:
    """A ``sim_time`` column of ``t_ms`` (int ms)."""
    return rr.TimeColumn(TIMELINE,
                         duration=np.asarray(t_ms, dtype=np.int64).astype("timedelta64[ms]"))


def _log_events(rec: rr.RecordingStream, res: SimulationResult, soc: np.ndarray | None) -> None:
    """``network/events`` and ``ger/<name>/events`` (TextLogs), ``ger/<name>/fault_active``,
    ``network/fault_active/<a>-<b>``, ``network/faults_open`` (steps) and
    ``ger/<name>/soc_events/<kind>`` (markers on the SOC line); nothing without events."""
    events = _events(res)
    if not events:
        return

    def text_log(path: str, evs: list[dict[str, Any]], lines: list[str]) -> None:
        rr.send_columns(path, indexes=[_ms(np.array([int(e["t_ms"]) for e in evs]))],
                        columns=rr.TextLog.columns(
                            text=lines, level=["WARN" if e["kind"] in WARN_KINDS else "INFO"
                                               for e in evs]), recording=rec)  # fmt: skip

    text_log("network/events", events, [f"{_event_who(e)}: {_event_line(e)}" for e in events])
    run_end = max([res.sim_ms] + [int(e["t_ms"]) for e in events]
                  + [int(e["end_ms"]) for e in events if e.get("end_ms") is not None])  # fmt: skip
    episodes = [e for e in events if e["kind"] in EPISODE_KINDS]
    if episodes:
        t, n = episodes_open(episodes, run_end)
        dense_series(rec, "network/faults_open", t, n)
        _step_style(rec, "network/faults_open", "episodes open")
    index = {n: i for i, n in enumerate(res.names)}
    t_end_ms = res.t_ms.astype(np.float64) + 180_000.0
    gers, episode_gers, links = event_gers(res)
    by_ger: dict[str, list[dict[str, Any]]] = {}
    on_link: dict[str, list[dict[str, Any]]] = {}
    for e in events:
        if e.get("ger") is not None:
            by_ger.setdefault(e["ger"], []).append(e)
        elif e.get("edge") is not None and e["kind"] in EPISODE_KINDS:
            on_link.setdefault(e["edge"], []).append(e)
    for name in gers:
        mine = by_ger[name]
        text_log(f"ger/{name}/events", mine, [_event_line(e) for e in mine])
        open_ = [e for e in mine if e["kind"] in EPISODE_KINDS]
        if open_:
            t, n = episodes_open(open_, run_end)
            dense_series(rec, f"ger/{name}/fault_active", t, np.minimum(n, 1.0))
            _step_style(rec, f"ger/{name}/fault_active", name, episode_gers.index(name))
        if soc is None or name not in index or not res.t_ms.size:
            continue
        for kind, (colour, shape) in EVENT_MARKERS.items():
            t = np.array([int(e["t_ms"]) for e in mine if e["kind"] == kind], dtype=np.int64)
            if not t.size:
                continue
            path = f"ger/{name}/soc_events/{kind}"
            dense_series(rec, path, t, np.interp(t, t_end_ms, soc[:, index[name]]))
            rr.log(path, rr.SeriesPoints(names=f"{name} {kind}", colors=[colour], markers=shape,
                                         marker_sizes=6.0), static=True, recording=rec)  # fmt: skip
    for k, edge in enumerate(links, start=len(episode_gers)):
        t, n = episodes_open(on_link[edge], run_end)
        dense_series(rec, f"network/fault_active/{edge}", t, np.minimum(n, 1.0))
        _step_style(rec, f"network/fault_active/{edge}", f"link {edge}", k)


#: The message log's lines go to the recording this many at a time: the Python strings
#: of a 10,000-GER day's 18 million messages would take several GB at once.
TEXT_CHUNK = 1 << 16
_WHY = {"lost": "lost", "down": "dropped: link down", "in_flight": "in flight at the end"}


def message_lines(log: dict[str, np.ndarray], names: Sequence[str], at: np.ndarray) -> list[str]:
    """The message log's rows ``at`` as the recording's lines: send time, kind, sender
    and receiver, and the one-way delay or what became of the message."""
    sent = (log["sent_ms"][at] / 1000).tolist()
    kind = log["kind"][at].tolist()
    src, dst = log["src"][at].tolist(), log["dst"][at].tolist()
    delay = log["delay_ms"][at].tolist()
    status = log["status"][at].tolist() if log.get("status") is not None else ["lost"] * len(sent)
    return [f"{t:.3f} s  {k} {names[a]} -> {names[b]}: "
            + (f"delay {d} ms" if d >= 0 else _WHY.get(w, "lost"))
            for t, k, a, b, d, w in zip(sent, kind, src, dst, delay, status, strict=True)]  # fmt: skip


def write_recording(
    res: SimulationResult,
    path: str | Path,
    *,
    application_id: str = "ger-abm",
    recording_id: str = "ger-abm-run",
    messages: bool = True,
    positions: np.ndarray | None = None,
    active: str | None = None,
) -> Path:
    """Write a run's recording to an ``.rrd`` file.

    Args:
        res: the run.
        path: the file to write.
        application_id, recording_id: the recording's identity (fixed: reproducible files).
        messages: include the message log.
        positions: (n, 2) the GERs' places in the network picture (any unit); default
            the scenario's (``res.positions``), else :func:`node_positions`.
        active: the tab the viewer shows first (:func:`blueprint`; default Overview).

    Returns:
        The file written.
    """
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(out)
    log_run(rec, res, messages=messages, positions=positions, active=active)
    rec.flush()
    rec.disconnect()
    return out


def per_ger_series(res: SimulationResult) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Every per-interval series of a run by entity path: (stamped at each interval's end,
    at its start); the GERs', their R-ports' and the links' (u_bus apart)."""
    soc = soc_of(res)
    at_end: dict[str, np.ndarray] = {}
    at_start: dict[str, np.ndarray] = {}
    for i, name in enumerate(res.names):
        base = f"ger/{name}"
        if soc is not None:
            at_end[f"{base}/soc"] = soc[:, i]
        at_end[f"{base}/e_b"] = res.e_b_kwh[:, i]
        if res.me_ref_kwh is not None:
            at_start[f"{base}/me_ref"] = res.me_ref_kwh[:, i]
        if res.e_ref_kwh is not None:
            at_start[f"{base}/e_ref"] = res.e_ref_kwh[:, i]
        at_end[f"{base}/p_b"] = res.p_b_kw[:, i]
        at_end[f"{base}/mp_c"] = res.mp_c_kw[:, i]
        at_start[f"{base}/p_c"] = res.p_c_kw[:, i]
        at_end[f"{base}/de_ref"] = res.delta_e_ref_kwh[:, i]
        at_start[f"{base}/m_a"] = res.m_a[:, i]
        at_end[f"{base}/dp"] = res.dp_kw[:, i]
        if res.ext_kw is not None and np.any(res.ext_kw[:, i] != 0):
            at_end[f"{base}/r/grid/p"] = res.ext_kw[:, i]
    for k, (a, b) in enumerate(res.edges):
        na, nb = res.names[a], res.names[b]
        at_end[f"ger/{na}/r/{nb}/p"] = res.edge_kw[:, k]
        at_end[f"ger/{nb}/r/{na}/p"] = -res.edge_kw[:, k]
        at_end[f"network/edge/{na}-{nb}/p"] = res.edge_kw[:, k]
    return at_end, at_start


def log_run(rec: rr.RecordingStream, res: SimulationResult, *, messages: bool = True,
            positions: np.ndarray | None = None, active: str | None = None) -> None:  # fmt: skip
    """Log a run into ``rec`` (a file or a viewer): the blueprint, every series, the
    network's aggregates, the network picture, the event log and the message log."""
    rr.send_blueprint(blueprint(res, active=active), recording=rec)
    # Series are stamped at the end of their interval, references at its start.
    t0 = res.t_ms / 1000.0
    t_end = t0 + 180.0
    soc = soc_of(res)
    at_end, at_start = per_ger_series(res)
    if res.u_bus is not None and res.u_bus["t_ms"].size:
        for i, name in enumerate(res.names):
            _u_bus_series(rec, f"ger/{name}", res.u_bus, i)
    for i in focus_gers(res):
        base = f"ger/{res.names[i]}"
        _style(rec, f"{base}/e_b", "E_B", (235, 235, 235), 2.0)
        _style(rec, f"{base}/e_ref", "E_ref", (90, 150, 255), 4.0)
        _style(rec, f"{base}/me_ref", "ME_ref", (255, 170, 60))
    worst = worst_u_bus_ger(res)
    if worst is not None:
        base = f"ger/{res.names[worst]}"
        _style(rec, f"{base}/u_bus", "u_bus", (235, 235, 235), 1.5)
        _style(rec, f"{base}/u_bus_min", "min per sample", _AGG_COLOURS["min"], 1.0)
        _style(rec, f"{base}/u_bus_max", "max per sample", _AGG_COLOURS["max"], 1.0)
    if res.t_ms.size:
        _many_series(rec, t_end, at_end)
        _many_series(rec, t0, at_start)
    if res.t_ms.size:
        if soc is not None:
            _aggregates(rec, "network/soc", t_end, soc)
        _aggregates(rec, "network/de_ref", t_end, np.asarray(res.delta_e_ref_kwh))
        _aggregates(rec, "network/p_b", t_end, np.asarray(res.p_b_kw))
        _aggregates(rec, "network/mp_c", t_end, np.asarray(res.mp_c_kw))
    if res.u_bus is not None and res.u_bus["t_ms"].size:
        _u_bus_aggregates(rec, res.u_bus, res.sim_ms)
    if positions is None:
        positions = getattr(res, "positions", None)  # the scenario's map, where it has one
    if positions is None:
        xy = node_positions(len(res.names), res.edges)
    else:
        xy = fit_positions(positions)
    rr.log("network/graph",
           rr.GraphNodes(list(res.names), labels=list(res.names),
                         positions=xy * np.array([MAP_SCALE, -MAP_SCALE])),
           rr.GraphEdges([(res.names[a], res.names[b]) for a, b in res.edges],
                         graph_type="undirected"), static=True, recording=rec)  # fmt: skip
    _network_picture(rec, res, xy * MAP_SCALE, soc, t_end)
    _log_events(rec, res, soc)
    log = res.message_log
    if messages and log is not None and log["kind"].size:
        order = np.argsort(log["sent_ms"], kind="stable")
        for lo in range(0, order.size, TEXT_CHUNK):  # (the lines of a chunk at a time)
            at = order[lo:lo + TEXT_CHUNK]
            rr.send_columns(
                "network/messages",
                indexes=[rr.TimeColumn(TIMELINE, duration=log["sent_ms"][at] / 1000.0)],
                columns=rr.TextLog.columns(text=message_lines(log, res.names, at)),
                recording=rec,
            )
        _delay_series(rec, res.names, res.edges, log)
        _loss_series(rec, res.names, res.edges, log, res.sim_ms / 1000.0)
        if not _messages_in_flight(rec, log, xy * MAP_SCALE, res.sim_ms):
            rr.log("network/key", rr.TextDocument(_KEY + _NO_FLIGHT), static=True, recording=rec)


_KEY = (
    "Nodes: the GERs, coloured by SOC (dark violet 0 .. yellow 1).  Links: width and colour "
    "by |power| on the link in the 3-min interval (thin grey: none; thick orange: the run's "
    "largest); arrows: the direction the power flows.  Dots on a link: messages in flight "
    "from sender to receiver (yellow pc, blue offer, green accept, violet plan); red: lost "
    f"or dropped (shown {LOST_SHOW_MS} ms on its link).  Scrub the timeline to an FCS "
    "exchange (every 3 min) to see them."
)
_NO_FLIGHT = "  (This recording leaves the messages in flight out: too many to draw.)"


def fit_positions(positions: np.ndarray) -> np.ndarray:
    """Given positions (n, 2) centred and scaled so the largest coordinate is 1."""
    xy = np.asarray(positions, dtype=float).reshape(-1, 2)
    xy = xy - (xy.max(axis=0) + xy.min(axis=0)) / 2
    span = float(np.abs(xy).max()) if xy.size else 0.0
    return xy / span if span > 0 else xy


def _network_picture(rec: rr.RecordingStream, res: SimulationResult, xy: np.ndarray,
                     soc: np.ndarray | None, t_end: np.ndarray) -> None:  # fmt: skip
    """``network/map``: the GERs at fixed places coloured by SOC, the links by the power on
    them, arrows along the flow, every 3-min interval."""
    n, m, k = len(res.names), len(res.edges), res.t_ms.size
    small = n <= PER_GER_MAX
    xy = xy * np.array([1.0, -1.0])  # the picture's y grows downwards
    rr.log("network/key", rr.TextDocument(_KEY), static=True, recording=rec)
    node_r = -10.0 if small else -max(2.0, 10.0 - n / 40)
    rr.log("network/map/nodes", rr.Points2D(xy, radii=node_r, draw_order=30.0), static=True,
           recording=rec)  # fmt: skip
    # The names in white on points too small to see (a label takes its point's colour).
    rr.log("network/map/names", rr.Points2D(xy, radii=0.01, colors=[(250, 250, 250)],
                                            labels=list(res.names), show_labels=small,
                                            draw_order=31.0), static=True, recording=rec)  # fmt: skip
    if k == 0:
        return
    t = rr.TimeColumn(TIMELINE, duration=t_end)
    if soc is not None:
        rr.send_columns("network/map/nodes", indexes=[t],
                        columns=rr.Points2D.columns(colors=_colormap(soc).reshape(-1, 3)).partition(
                            np.full(k, n)), recording=rec)  # fmt: skip
    if m == 0:
        return
    a = np.array([e[0] for e in res.edges])
    b = np.array([e[1] for e in res.edges])
    rr.log("network/map/links", rr.LineStrips2D(np.stack([xy[a], xy[b]], axis=1)), static=True,
           recording=rec)  # fmt: skip
    p = np.asarray(res.edge_kw, dtype=float)
    top = float(np.abs(p).max()) or 1.0
    share = np.abs(p) / top
    grey, hot = np.array([110.0, 110.0, 110.0]), np.array([255.0, 140.0, 30.0])
    colours = np.round(grey + share[..., None] * (hot - grey)).astype(np.uint8)
    widths = -(0.75 + 4.0 * share)
    rr.send_columns("network/map/links", indexes=[t],
                    columns=rr.LineStrips2D.columns(colors=colours.reshape(-1, 3),
                                                    radii=widths.ravel()).partition(np.full(k, m)),
                    recording=rec)  # fmt: skip
    # Arrows at each link's middle along the flow: power into a (> 0) flows from b to a.
    d = xy[a] - xy[b]
    sign = np.where(p >= 0, 1.0, -1.0)[..., None]  # (k, m, 1)
    vec = sign * d[None] * 0.18
    mid = (xy[a] + xy[b])[None] / 2 - vec / 2
    keep = share > 0.02
    lengths = keep.sum(axis=1)
    labels = [f"{abs(v):.0f} kW" for v in p[keep]] if small else None
    rr.send_columns("network/map/flow", indexes=[t],
                    columns=rr.Arrows2D.columns(origins=mid[keep], vectors=vec[keep],
                                                colors=colours[keep], radii=-2.0 * np.ones(int(lengths.sum())),
                                                labels=labels).partition(lengths),
                    recording=rec)  # fmt: skip


def _messages_in_flight(rec: rr.RecordingStream, log: dict[str, np.ndarray], xy: np.ndarray,
                        end_ms: int) -> bool:  # fmt: skip
    """``network/map/messages``: at every send and delivery (and every
    :data:`FLIGHT_STEP_MS` between), the messages on their way,
    each drawn on its link at the share of its delay gone by; a lost or dropped one in red at
    the link's middle for :data:`LOST_SHOW_MS`.  False (nothing logged) if they would take
    more than :data:`MAX_FLIGHT_POINTS` positions."""
    if log["sent_ms"].size > MAX_FLIGHT_POINTS:  # (each message is drawn at one time at
        return False  # least: too many, before the arrays of their times are built)
    xy = xy * np.array([1.0, -1.0])
    sent = np.asarray(log["sent_ms"], dtype=np.int64)
    delay = np.asarray(log["delay_ms"], dtype=np.int64)
    status = log.get("status")
    ok = delay >= 0
    still = (status == "in_flight") if status is not None else np.zeros(sent.size, bool)
    stop = np.where(ok, sent + delay, np.where(still, max(end_ms, 1), sent + LOST_SHOW_MS))
    stop = np.maximum(stop, sent + 1)  # a 0-ms delivery shows for one ms
    # Every send and delivery, and every FLIGHT_STEP_MS while a message is on its way.
    first = -(-sent // FLIGHT_STEP_MS) * FLIGHT_STEP_MS
    steps = np.maximum(0, -(-(stop - first) // FLIGHT_STEP_MS))
    # A message is drawn at its send and at each of its steps (at least): too many already?
    if int(np.maximum(steps, 1).sum()) > MAX_FLIGHT_POINTS:
        return False
    offs = np.arange(int(steps.sum())) - np.repeat(np.cumsum(steps) - steps, steps)
    grid = np.repeat(first, steps) + offs * FLIGHT_STEP_MS
    times = np.unique(np.concatenate([sent, stop, grid]))
    s_i = np.searchsorted(times, sent)
    e_i = np.searchsorted(times, stop)  # the message is drawn at times[s_i:e_i]
    span = e_i - s_i
    total = int(span.sum())
    if total > MAX_FLIGHT_POINTS:
        return False
    msg = np.repeat(np.arange(sent.size), span)
    first = np.repeat(np.cumsum(span) - span, span)
    tix = np.repeat(s_i, span) + (np.arange(total) - first)
    order = np.argsort(tix, kind="stable")
    msg, tix = msg[order], tix[order]
    counts = np.bincount(tix, minlength=times.size)
    now = times[tix]
    frac = np.where(ok[msg], (now - sent[msg]) / np.maximum(delay[msg], 1), 0.5)
    frac = np.where(still[msg], 0.5, np.clip(frac, 0.0, 1.0))
    src, dst = np.asarray(log["src"])[msg], np.asarray(log["dst"])[msg]
    pos = xy[src] + frac[:, None] * (xy[dst] - xy[src])
    kinds = np.asarray(log["kind"])[msg]
    colours = np.array([_KIND_COLOURS.get(str(x), (235, 235, 235)) for x in np.unique(kinds)],
                       dtype=np.uint8)  # fmt: skip
    colour = colours[np.searchsorted(np.unique(kinds), kinds)] if total else colours[:0]
    lost = ~ok[msg] & ~still[msg]
    colour[lost] = _LOST_COLOUR
    radii = np.where(lost, -7.0, -5.0)
    rr.send_columns("network/map/messages",
                    indexes=[rr.TimeColumn(TIMELINE, duration=times.astype("timedelta64[ms]"))],
                    columns=rr.Points2D.columns(positions=pos, colors=colour, radii=radii,
                                                draw_order=np.full(total, 40.0)).partition(counts),
                    recording=rec)  # fmt: skip
    return True


def _u_bus_aggregates(rec: rr.RecordingStream, u: dict[str, np.ndarray], end_ms: int) -> None:
    """``network/u_bus/min|mean|max`` over the GERs (each sample's extremes, every ms in
    the capture windows) and the rated value's ±1 % band."""
    t_ms = np.concatenate([u["t_ms"], u["trace_t_ms"]])
    trace = u["trace_v"] if u["trace_v"].size else np.zeros((0, u["end_v"].shape[1]))
    parts = {"min": (u["min_v"].min(axis=1), trace.min(axis=1) if trace.size else []),
             "mean": (u["end_v"].mean(axis=1), trace.mean(axis=1) if trace.size else []),
             "max": (u["max_v"].max(axis=1), trace.max(axis=1) if trace.size else [])}  # fmt: skip
    order = np.argsort(t_ms, kind="stable")
    keep = np.concatenate([[True], np.diff(t_ms[order]) > 0])
    for a, (per_sample, per_ms) in parts.items():
        v = np.concatenate([per_sample, per_ms])[order]
        dense_series(rec, f"network/u_bus/{a}", t_ms[order][keep], v[keep])
        _style(rec, f"network/u_bus/{a}", a, _AGG_COLOURS[a], 2.0 if a == "mean" else 1.5)
    rated = float(u["u_rated_v"])
    ends = np.array([0, max(int(end_ms), int(t_ms.max()))])
    for name, f in (("band_lo", -0.01), ("band_hi", 0.01)):
        dense_series(rec, f"network/u_bus/{name}", ends, np.full(2, rated * (1 + f)))
        _style(rec, f"network/u_bus/{name}", f"{100 * f:+.0f} % of rated", (150, 150, 150), 1.0)


def _delay_series(rec: rr.RecordingStream, names: tuple[str, ...],
                  edges: tuple[tuple[int, int], ...], log: dict[str, np.ndarray]) -> None:  # fmt: skip
    """``network/delay/<a>-<b>``: each delivered message's one-way delay (ms), stamped at
    its arrival; the link named by its GERs as its edge ``(a, b)`` is."""
    ok = log["delay_ms"] >= 0
    arrive = log["sent_ms"] + log["delay_ms"]
    per_edge = by_edge(log["src"], log["dst"], np.flatnonzero(ok), edges, len(names))
    for (a, b), mine in zip(edges, per_edge, strict=True):  # (delivered, in the log's order)
        if not mine.size:
            continue
        order = np.argsort(arrive[mine], kind="stable")
        _series(rec, f"network/delay/{names[a]}-{names[b]}", arrive[mine][order] / 1000.0,
                log["delay_ms"][mine][order].astype(float))  # fmt: skip
        rr.log(f"network/delay/{names[a]}-{names[b]}",
               rr.SeriesPoints(names=f"{names[a]}-{names[b]}", marker_sizes=1.5), static=True,
               recording=rec)  # fmt: skip
    if ok.any():
        order = np.argsort(arrive[ok], kind="stable")
        _series(rec, "network/delay_all", arrive[ok][order] / 1000.0,
                log["delay_ms"][ok][order].astype(float))  # fmt: skip
        rr.log("network/delay_all", rr.SeriesPoints(names="delay", marker_sizes=2.0),
               static=True, recording=rec)  # fmt: skip


def _loss_series(rec: rr.RecordingStream, names: tuple[str, ...],
                 edges: tuple[tuple[int, int], ...], log: dict[str, np.ndarray],
                 end_s: float) -> None:  # fmt: skip
    """``network/lost/<a>-<b>``: the messages lost or dropped on the link so far, a step at
    each one's send time, from 0 at the start to the end (links that lost any);
    ``network/lost/all`` over all links (always, 0 if none was lost)."""
    bad = log["delay_ms"] < 0
    status = log.get("status")
    if status is not None:
        bad &= status != "in_flight"
    lost = np.flatnonzero(bad)
    per_edge = by_edge(log["src"], log["dst"], lost, edges, len(names))
    for path, mine in [(f"network/lost/{names[a]}-{names[b]}", at)
                       for (a, b), at in zip(edges, per_edge, strict=True)] + [
                       ("network/lost/all", lost)]:  # fmt: skip
        if not mine.size and path != "network/lost/all":
            continue
        t = np.sort(log["sent_ms"][mine], kind="stable") / 1000.0
        n = np.arange(t.size + 2, dtype=float)
        n[-1] = t.size
        _series(rec, path, np.concatenate([[0.0], t, [max(end_s, t[-1] if t.size else 0.0)]]), n)
    _style(rec, "network/lost/all", "all links", (235, 235, 235), 2.0)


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
