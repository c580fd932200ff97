"""Faults in network runs: what a ``[[fault]]`` table asks for, and what the model does.

Each fault has a window ``[start_ms, end_ms)`` (``end_ms`` None: to the run's end) and one
target.  The kinds, and the model's response:

* ``ger_offline`` (a GER): it stops sending, receiving and deciding (no MMPC, no FLC, no FCS
  round; a message to it is dropped on arrival, status ``offline``).  Its R-port converters
  hold their last set-points (schedule and compensation) for ``hold_ms``, then go to 0 kW:
  its edges and its grid port carry nothing, and it runs as an island on its buffer (the
  B-layer keeps its bus by its local loop; what the buffer cannot take is curtailed and
  counted).  Its neighbours time out of their exchanges with it (a missing ``P_c`` counts
  as zero) and carry on.  At the window's end it rejoins: it re-plans at once from its
  measured energy (a slave with the latest plans it holds), and again at its next 15-min
  tick, so its plan is on its own clock's slots again.
* ``converter`` (a GER's R-, F- or B-layer converter): the R-port's or buffer's capacity
  drops to the fallback route's, ``fallback_kw`` (0: none).  An R-layer converter's port is
  carried by the F-layer and a healthy R-layer converter (Fig. 4: C4 down, A2 through C1 and
  C5); an F-layer fault sends the forwarding through the R-layer converters and the bus
  (Fig. 4: C1 down, through C4 and C5); either limits that port.  A B-layer fault limits the
  buffer's power to ``fallback_kw``; the bus balance it cannot take is curtailed.  The GER's
  own MMPC and FLC know their converter's rating; the port's set-points are trimmed to it at
  both ends.  With the device model on, the R-port set-points and the B-layer's saturation
  follow the same limits.
* ``link_flap`` (a link): down and up in turn from the window's start (down first), each
  down time exponential with mean ``mean_down_ms``, each up time with mean ``mean_up_ms``,
  drawn from the fault's own stream; messages on the link during an outage are dropped
  (status ``down``), as with a link's ``down`` windows.
* ``loss_burst`` (a link): its loss probability is ``loss`` in the window (one draw per
  message, as always: the link's stream is not shifted).
* ``solver`` (a GER's MMPC): ``mode = "fail"``: every solve in the window fails at once;
  ``mode = "timeout"``: every solve runs into its time budget ``budget_ms`` and is abandoned
  then.  Either way the GER keeps its plan in force, shifted (its slots run on), or with
  none yet the nominal plan, and the failure is logged (``mmpc_failures`` with ``fault``).
* ``bad_measurement`` (a GER's E_B sensor): ``mode = "bias"``: it reads ``E_B + bias_kwh``;
  ``mode = "frozen"``: it reads the value of the window's start.  What the FLC (16) and the
  MMPC's initial energy see, clipped to ``[E_min, E_max]``; the physics is untouched.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.engine.kernel import Priority
from ger_abm.errors import Problems

log = logging.getLogger("ger_abm")


class _Ger(Protocol):
    """What the checks read of a GER (:class:`~ger_abm.engine.spec.GerSpec`)."""

    @property
    def name(self) -> str: ...
    @property
    def grid(self) -> object | None: ...


class _Edge(Protocol):
    """What the checks read of an edge (:class:`~ger_abm.engine.spec.EdgeSpec`)."""

    @property
    def a(self) -> int: ...
    @property
    def b(self) -> int: ...


class FaultHost(Protocol):
    """All the faults see of the model (:class:`~ger_abm.engine.model.GridModel`): its
    sizes, clock, state arrays, ports and links, its agents (their own converter limits),
    and four calls."""

    n_agents: int
    edge_list: tuple[tuple[int, int], ...]
    scenario: Any
    kernel: Any
    fleet: Any
    ports: Any
    net: Any
    ger_agents: list[Any]

    def advance_to_now(self) -> None:
        """Integrate up to now (before any set-point changes)."""

    def apply_slots(self) -> None:
        """Put the plans' slots in force (within the ports' limits)."""

    def stop_deciding(self, i: int) -> None:
        """GER i goes offline: forget what it was about to solve."""

    def rejoin(self, i: int) -> str:
        """GER i is back: it re-plans now; says what came of it."""

FAULT_KINDS = ("ger_offline", "converter", "link_flap", "loss_burst", "solver", "bad_measurement")
#: The target each kind needs: a GER or a link (edge).
TARGET = {"ger_offline": "ger", "converter": "ger", "solver": "ger", "bad_measurement": "ger",
          "link_flap": "edge", "loss_burst": "edge"}  # fmt: skip
LAYERS = ("R", "F", "B")
MODES = {"solver": ("fail", "timeout"), "bad_measurement": ("bias", "frozen")}
#: The longest hold, flap mean and solver budget, ms (a day).
MAX_FAULT_MS = 86_400_000
#: The shortest mean up or down time of a flapping link, ms (a second).
MIN_FLAP_MS = 1_000.0
#: At most this many faults in a scenario (each is a few events).
MAX_FAULTS = 10_000


@dataclass(frozen=True)
class FaultSpec:
    """One fault (see the module's text for what each kind does).

    Attributes:
        kind: one of :data:`FAULT_KINDS`.
        start_ms: the window's start, ms.
        end_ms: its end, ms, or None (to the run's end).
        ger: the GER (agent index) of ``ger_offline``, ``converter``, ``solver`` and
            ``bad_measurement``; -1 otherwise.
        edge: the edge (index) of ``link_flap`` and ``loss_burst``; -1 otherwise.
        layer: ``converter``: ``"R"``, ``"F"`` or ``"B"``.
        port: ``converter`` R or F: the edge index of the failed converter's port, or -1
            for the GER's grid port.
        fallback_kw: ``converter``: the fallback route's capacity, kW (0: none).
        hold_ms: ``ger_offline``: how long the converters hold their set-points, ms.
        mean_up_ms, mean_down_ms: ``link_flap``: mean up and down times, ms.
        loss: ``loss_burst``: the loss probability in the window.
        mode: ``solver``: ``"fail"`` or ``"timeout"``; ``bad_measurement``: ``"bias"`` or
            ``"frozen"``.
        budget_ms: ``solver`` timeout: the time a solve runs before it is abandoned, ms.
        bias_kwh: ``bad_measurement`` bias, kWh.
    """

    kind: str
    start_ms: int
    end_ms: int | None = None
    ger: int = -1
    edge: int = -1
    layer: str = "R"
    port: int = -1
    fallback_kw: float = 0.0
    hold_ms: int = 1_000
    mean_up_ms: float = 600_000.0
    mean_down_ms: float = 60_000.0
    loss: float = 1.0
    mode: str = ""
    budget_ms: int = 60_000
    bias_kwh: float = 0.0

    def active_at(self, t_ms: int) -> bool:
        """Whether the window holds ``t_ms``."""
        return self.start_ms <= t_ms and (self.end_ms is None or t_ms < self.end_ms)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number_in(v: object, lo: float, hi: float) -> bool:
    ok = isinstance(v, int | float) and not isinstance(v, bool)
    return ok and math.isfinite(float(v)) and lo <= float(v) <= hi  # type: ignore[arg-type]


def validate_faults(p: Problems, faults: tuple[FaultSpec, ...], gers: Sequence[_Ger],
                    edges: Sequence[_Edge]) -> None:  # fmt: skip
    """Record every problem of ``faults`` as ``faults[k].<field>``."""
    n, m = len(gers), len(edges)
    if len(faults) > MAX_FAULTS:
        p.add("faults", f"<{len(faults)} faults>", f"must hold at most {MAX_FAULTS}")
        return
    for k, f in enumerate(faults):
        w = f"faults[{k}]"
        if not isinstance(f, FaultSpec):
            p.add(w, f, "must be a FaultSpec")
            continue
        if f.kind not in FAULT_KINDS:
            p.add(f"{w}.kind", f.kind, f"must be one of {', '.join(FAULT_KINDS)}")
            continue
        if not _is_int(f.start_ms) or f.start_ms < 0:
            p.add(f"{w}.start_ms", f.start_ms, "must be an int of ms >= 0")
        elif f.end_ms is not None and (not _is_int(f.end_ms) or f.end_ms <= f.start_ms):
            p.add(f"{w}.end_ms", f.end_ms, f"must be an int of ms > start_ms = {f.start_ms}")
        if TARGET[f.kind] == "ger":
            if not (_is_int(f.ger) and 0 <= f.ger < n):
                p.add(f"{w}.ger", f.ger, f"must be a GER index in [0, {n})")
                continue
        elif not (_is_int(f.edge) and 0 <= f.edge < m):
            p.add(f"{w}.edge", f.edge, f"must be an edge index in [0, {m})")
            continue
        if f.kind == "ger_offline" and not (_is_int(f.hold_ms) and 0 <= f.hold_ms <= MAX_FAULT_MS):
            p.add(f"{w}.hold_ms", f.hold_ms, f"must be an int of ms in [0, {MAX_FAULT_MS}]")
        if f.kind == "converter":
            if f.layer not in LAYERS:
                p.add(f"{w}.layer", f.layer, "must be 'R', 'F' or 'B'")
            elif f.layer != "B":
                g = gers[f.ger]
                if f.port == -1:
                    if g.grid is None:
                        p.add(f"{w}.port", "grid", f"but {g.name} has no grid port")
                elif not (_is_int(f.port) and 0 <= f.port < m
                          and f.ger in (edges[f.port].a, edges[f.port].b)):  # fmt: skip
                    p.add(f"{w}.port", f.port, f"must be an edge of {g.name}, or -1 (grid)")
            if not _number_in(f.fallback_kw, 0.0, 1e6):
                p.add(f"{w}.fallback_kw", f.fallback_kw, "must be a number of kW in [0, 1e6]")
        if f.kind == "link_flap":
            for attr in ("mean_up_ms", "mean_down_ms"):
                if not _number_in(getattr(f, attr), MIN_FLAP_MS, MAX_FAULT_MS):
                    p.add(f"{w}.{attr}", getattr(f, attr),
                          f"must be a number of ms in [{MIN_FLAP_MS:g}, {MAX_FAULT_MS}]")  # fmt: skip
        if f.kind == "loss_burst" and not _number_in(f.loss, 0.0, 1.0):
            p.add(f"{w}.loss", f.loss, "must be a probability in [0, 1]")
        if f.kind in MODES and f.mode not in MODES[f.kind]:
            p.add(f"{w}.mode", f.mode, f"must be one of {', '.join(map(repr, MODES[f.kind]))}")
        if f.kind == "solver" and f.mode == "timeout" and not (
            _is_int(f.budget_ms) and 1 <= f.budget_ms <= MAX_FAULT_MS
        ):
            p.add(f"{w}.budget_ms", f.budget_ms, f"must be an int of ms in [1, {MAX_FAULT_MS}]")
        if f.kind == "bad_measurement" and f.mode == "bias" and not _number_in(
            f.bias_kwh, -1e6, 1e6
        ):
            p.add(f"{w}.bias_kwh", f.bias_kwh, "must be a number of kWh in [-1e6, 1e6]")


def flap_windows(f: FaultSpec, rng: np.random.Generator, until_ms: int) -> tuple[tuple[int, int], ...]:
    """A ``link_flap``'s outages, ``(from_ms, to_ms)``: down first at its start, then up and
    down in turn (exponential times, whole ms, at least 1 ms each) until its end (or
    ``until_ms``)."""
    end = until_ms if f.end_ms is None else min(f.end_ms, until_ms)
    out: list[tuple[int, int]] = []
    t = f.start_ms
    while t < end:
        down = max(round(rng.exponential(f.mean_down_ms)), 1)
        out.append((t, min(t + down, end)))
        t += down + max(round(rng.exponential(f.mean_up_ms)), 1)
    return tuple(out)


def describe(f: FaultSpec, names: tuple[str, ...], edges: tuple[tuple[int, int], ...]) -> str:
    """One line naming a fault, its target and its parameters."""
    if TARGET[f.kind] == "edge":
        a, b = edges[f.edge]
        what = f"link {names[a]}-{names[b]}"
    else:
        what = names[f.ger]
    if f.kind == "ger_offline":
        return f"{what} offline (set-points held {f.hold_ms} ms)"
    if f.kind == "converter":
        if f.layer == "B":
            return f"{what}: B-layer converter failed (buffer limited to {f.fallback_kw:g} kW)"
        port = "grid" if f.port == -1 else names[sum(edges[f.port]) - f.ger]
        return (f"{what}: {f.layer}-layer converter of port {port} failed (fallback "
                f"{f.fallback_kw:g} kW)")  # fmt: skip
    if f.kind == "link_flap":
        return (f"{what} flapping (mean up {f.mean_up_ms / 1000:g} s, down "
                f"{f.mean_down_ms / 1000:g} s)")  # fmt: skip
    if f.kind == "loss_burst":
        return f"{what}: loss {f.loss:g}"
    if f.kind == "solver":
        extra = f" (budget {f.budget_ms} ms)" if f.mode == "timeout" else ""
        return f"{what}: MMPC solver {'times out' if f.mode == 'timeout' else 'fails'}{extra}"
    if f.mode == "frozen":
        return f"{what}: E_B measurement frozen"
    return f"{what}: E_B measurement biased by {f.bias_kwh:+g} kWh"


class FaultRuntime:
    """The faults of one run: schedules their windows on the model's kernel, keeps what is
    in force (GERs offline, limits, solver and measurement faults) and logs what happened.

    The model asks it: :meth:`measured` (what the sensors read), :meth:`solver_fault`
    (whether a solve fails now), ``offline`` (who is offline); it sets the ports' limits
    and the buffers' ratings (:meth:`_apply_limits`) and takes GERs off and back on.

    Args:
        model: the model, as :class:`FaultHost` (the
            :class:`~ger_abm.engine.model.GridModel`).
        specs: the scenario's faults.
        seed: the run's stream for faults: one child per fault (a fault's draws do not
            move another's).
    """

    def __init__(self, model: FaultHost, specs: tuple[FaultSpec, ...],
                 seed: np.random.SeedSequence) -> None:  # fmt: skip
        self.model = model
        self.specs = specs
        n = model.n_agents
        self.names = tuple(g.name for g in model.scenario.gers)
        self.edges = model.edge_list
        #: Which GERs are offline now (shared with the message network).
        self.offline = np.zeros(n, dtype=bool)
        self._held = np.zeros(n, dtype=bool)  # offline and still holding their set-points
        self._holding: set[int] = set()  # the ger_offline faults whose hold runs
        self._frozen_at: dict[int, float] = {}  # a frozen sensor fault -> its reading
        #: Which GERs re-plan at their next 15-min tick (after a rejoin).
        self.replan_next = np.zeros(n, dtype=bool)
        self.active: set[int] = set()
        self.events: list[dict[str, Any]] = []
        self._open: dict[int, dict[str, Any]] = {}  # fault -> its "fault" event
        self.stats: list[dict[str, Any]] = [{} for _ in specs]
        self._bias = np.zeros(n)
        self._frozen = np.full(n, np.nan)
        self._measuring = 0
        self._p_bn = model.fleet.p_bn.copy()
        self._curtailed_at: dict[int, float] = {}
        self.windows: dict[int, tuple[tuple[int, int], ...]] = {}
        rngs = [np.random.default_rng(s) for s in seed.spawn(len(specs))]
        for k, f in enumerate(specs):  # the links' outages and loss windows, ahead
            if f.kind == "link_flap":
                link = model.net.link(*self.edges[f.edge])
                wins = flap_windows(f, rngs[k], model.scenario.duration_ms)
                self.windows[k] = wins
                link.spec = dataclasses.replace(link.spec, down=(*link.spec.down, *wins))
            elif f.kind == "loss_burst":
                link = model.net.link(*self.edges[f.edge])
                link.loss_windows.append((f.start_ms, f.end_ms, f.loss))

    # ------------------------------------------------------------------ schedule

    def schedule(self) -> None:
        """Put every fault's start and end on the kernel (``Priority.FAULT``: after the
        measurement, before the decisions of the same instant)."""
        kernel = self.model.kernel
        for k, f in enumerate(self.specs):
            kernel.call_at(f.start_ms, Priority.FAULT, functools.partial(self._start, k))
            if f.end_ms is not None:
                kernel.call_at(f.end_ms, Priority.FAULT, functools.partial(self._end, k))

    def log(self, kind: str, text: str, *, ger: int | None = None, edge: int | None = None,
            fault: int | None = None, end_ms: int | None = None,
            t_ms: int | None = None) -> dict[str, Any]:  # fmt: skip
        """Append an event to the run's log (and the Python log); returns it."""
        now = self.model.kernel.now_ms if t_ms is None else t_ms
        if ger is not None:  # the event names its GER: the text need not
            text = _unnamed(text, self.names[ger])
        ev: dict[str, Any] = {
            "t_ms": int(now), "end_ms": end_ms, "kind": kind,
            "ger": None if ger is None else self.names[ger],
            "edge": None if edge is None else self._edge_name(edge),
            "fault": fault, "text": text,
        }  # fmt: skip
        self.events.append(ev)
        level = logging.WARNING if kind in ("fault", "trip", "invariant") else logging.INFO
        who = f"{ev['ger']}: " if ger is not None else ""
        log.log(level, "t = %d ms: %s%s", now, who, text)
        return ev

    def _edge_name(self, k: int) -> str:
        a, b = self.edges[k]
        return f"{self.names[a]}-{self.names[b]}"

    def _target(self, f: FaultSpec) -> dict[str, int | None]:
        if TARGET[f.kind] == "edge":
            return {"edge": f.edge}
        return {"ger": f.ger}

    # ------------------------------------------------------------------ windows

    def _start(self, k: int) -> None:
        f, model = self.specs[k], self.model
        model.advance_to_now()
        self.active.add(k)
        text = describe(f, self.names, self.edges)
        if f.ger >= 0:
            text = _unnamed(text, self.names[f.ger])
        self._open[k] = self.log("fault", f"fault {k} begins: {text}", fault=k, **self._target(f))
        self._open[k]["end_ms"] = f.end_ms
        st = self.stats[k]
        if f.kind in ("ger_offline", "converter"):
            self._curtailed_at[k] = float(model.fleet.ledger.curtailed[f.ger])
        if f.kind == "ger_offline":
            i = f.ger
            already = bool(self.offline[i])
            self.offline[i] = True
            model.stop_deciding(i)
            st.update(suppressed_sends=0, solves_skipped=0, tracking_ticks_skipped=0)
            if already:  # offline already: this fault extends it, its ports stay as they are
                return
            if f.hold_ms > 0:
                self._holding.add(k)
                model.kernel.call_at(model.kernel.now_ms + f.hold_ms, Priority.FAULT,
                                     functools.partial(self._open_ports, k))  # fmt: skip
            self._held[i] = f.hold_ms > 0
            self._apply_limits()
            if f.hold_ms == 0:
                self._log_open(k)
        elif f.kind == "converter":
            self._apply_limits()
            if f.layer == "B":
                how = f"buffer power limited to {f.fallback_kw:g} kW; the rest is curtailed"
            elif f.fallback_kw > 0:
                route = ("through the F-layer and a healthy R-layer converter" if f.layer == "R"
                         else "through the R-layer converters and the bus")  # fmt: skip
                how = f"port rerouted {route}: at most {f.fallback_kw:g} kW"
            else:
                how = "no healthy route: the port carries 0 kW"
            self.log("response", f"{self.names[f.ger]}: {how}", ger=f.ger, fault=k)
            st["response"] = how
        elif f.kind == "solver":
            st.setdefault("failed_solves", 0)
        elif f.kind == "bad_measurement":
            self._measuring += 1
            if f.mode == "frozen":
                self._frozen_at[k] = float(model.fleet.e_b[f.ger])
            self._sensors()
            st.setdefault("ticks_misread", 0)
            st.setdefault("worst_error_kwh", 0.0)

    def _open_ports(self, k: int) -> None:
        """A ``ger_offline``'s hold has run out: its R-ports go to 0 kW."""
        f = self.specs[k]
        if k not in self._holding:  # its GER rejoined first
            return
        self._holding.discard(k)
        self.model.advance_to_now()
        self._held[f.ger] = False
        self._apply_limits()
        self._log_open(k)

    def _log_open(self, k: int) -> None:
        f = self.specs[k]
        held = f"held its set-points for {f.hold_ms} ms, then " if f.hold_ms else ""
        text = (f"{self.names[f.ger]} {held}opened its R-ports (0 kW): an island on its "
                "buffer")  # fmt: skip
        self.log("response", text, ger=f.ger, fault=k)

    def _end(self, k: int) -> None:
        f, model = self.specs[k], self.model
        if k not in self.active:
            return
        model.advance_to_now()
        self.active.discard(k)
        st = self.stats[k]
        if f.kind in ("ger_offline", "converter"):
            st["curtailed_in_window_kwh"] = float(model.fleet.ledger.curtailed[f.ger]
                                        - self._curtailed_at.pop(k))  # fmt: skip
        if f.kind == "ger_offline":
            i = f.ger  # (a hold still running times out as set: another fault keeps it off)
            if not any(self.specs[j].kind == "ger_offline" and self.specs[j].ger == i
                       for j in self.active):  # fmt: skip
                self.offline[i] = False
                self._held[i] = False
                self._holding -= {j for j in self._holding if self.specs[j].ger == i}
                self._apply_limits()
                # It re-plans at its next 15-min tick; at once, too, unless that tick is
                # now (after the faults, at the MMPC's priority): the rejoin's own solve
                # waits for the instant's ticks (Priority.FOLLOW) and is not made twice.
                self.replan_next[i] = True
                model.kernel.call_at(model.kernel.now_ms, Priority.FOLLOW,
                                     functools.partial(model.rejoin, i))  # fmt: skip
                st["rejoined_ms"] = model.kernel.now_ms
                self.log("response", f"{self.names[i]} rejoined: it re-plans from its "
                         "measured energy", ger=i, fault=k)  # fmt: skip
        elif f.kind == "converter":
            self._apply_limits()
            self.log("response", f"{self.names[f.ger]}: converter repaired, ratings restored",
                     ger=f.ger, fault=k)  # fmt: skip
        elif f.kind == "bad_measurement":
            self._measuring -= 1
            self._frozen_at.pop(k, None)
            self._sensors()

    def _sensors(self) -> None:
        """Every GER's sensor error from the measurement faults in force: the biases add
        up; a frozen sensor reads what it read when its (latest) freeze began."""
        self._bias[:] = 0.0
        self._frozen[:] = np.nan
        for k in sorted(self.active, key=lambda j: (self.specs[j].start_ms, j)):
            f = self.specs[k]
            if f.kind != "bad_measurement":
                continue
            if f.mode == "frozen":
                self._frozen[f.ger] = self._frozen_at[k]
            else:
                self._bias[f.ger] += f.bias_kwh

    # ------------------------------------------------------------------ limits

    def _apply_limits(self) -> None:
        """Every port's and buffer's limit from the faults in force, put in force now."""
        model = self.model
        ports = model.ports
        cap = ports.p_rn.copy()
        ext_cap = np.full(model.n_agents, np.inf)
        frozen = np.zeros(ports.m, dtype=bool)
        ext_frozen = np.zeros(model.n_agents, dtype=bool)
        p_bn = self._p_bn.copy()
        own: list[dict[int, float]] = [{} for _ in range(model.n_agents)]
        for k in sorted(self.active):
            f = self.specs[k]
            if f.kind != "converter":
                continue
            if f.layer == "B":
                p_bn[f.ger] = min(p_bn[f.ger], f.fallback_kw)
            elif f.port == -1:
                ext_cap[f.ger] = min(ext_cap[f.ger], f.fallback_kw)
                own[f.ger][-1] = min(own[f.ger].get(-1, np.inf), f.fallback_kw)
            else:
                cap[f.port] = min(cap[f.port], f.fallback_kw)
                own[f.ger][f.port] = min(own[f.ger].get(f.port, np.inf), f.fallback_kw)
        for i in np.flatnonzero(self.offline):
            for kind, e, _sign in ports.of_ger[i]:
                if self._held[i]:
                    if kind == "edge":
                        frozen[e] = True
                    else:
                        ext_frozen[i] = True
                elif kind == "edge":
                    cap[e] = 0.0
                else:
                    ext_cap[i] = 0.0
        ports.set_limits(cap, ext_cap, frozen, ext_frozen)
        model.fleet.set_p_bn(p_bn)
        for j, agent in enumerate(model.ger_agents):
            agent.port_limits = own[j]
            agent.p_bn_limit = None if p_bn[j] == self._p_bn[j] else float(p_bn[j])
        model.apply_slots()

    # ------------------------------------------------------------------ what is asked

    def measured(self, e_b: FloatArray, rows: np.ndarray | None = None) -> FloatArray:
        """kWh, what the E_B sensors of ``rows`` (default all) read now."""
        e = e_b if rows is None else e_b[rows]
        if not self._measuring:
            return e
        fleet = self.model.fleet
        sel = slice(None) if rows is None else rows
        frozen = self._frozen[sel]
        read = np.where(np.isnan(frozen), e + self._bias[sel], frozen)
        return np.asarray(np.clip(read, fleet.e_min[sel], fleet.e_max[sel]))

    def note_misread(self, rows: np.ndarray, true_e: FloatArray, read: FloatArray) -> None:
        """Count the tracking ticks at which a faulty sensor misread."""
        for k in self.active:
            f = self.specs[k]
            if f.kind != "bad_measurement":
                continue
            at = np.flatnonzero(rows == f.ger)
            if at.size:
                st = self.stats[k]
                st["ticks_misread"] += int(at.size)
                err = float(np.max(np.abs(read[at] - true_e[at])))
                st["worst_error_kwh"] = max(st["worst_error_kwh"], err)

    def solver_fault(self, i: int) -> int | None:
        """The solver fault of GER i in force now (its index; the first), if any."""
        for k in sorted(self.active):
            f = self.specs[k]
            if f.kind == "solver" and f.ger == i:
                return k
        return None

    def count(self, i: int, key: str) -> None:
        """Add one to ``key`` of the ``ger_offline`` fault of GER i in force."""
        for k in self.active:
            f = self.specs[k]
            if f.kind == "ger_offline" and f.ger == i:
                self.stats[k][key] = self.stats[k].get(key, 0) + 1
                return

    # ------------------------------------------------------------------ the report

    def report(self, log: dict[str, np.ndarray], until_ms: int,
               failures: list[dict[str, Any]]) -> list[dict[str, Any]]:  # fmt: skip
        """Every fault with its window, target, the response taken and its figures:
        ``curtailed_in_window_kwh`` (a GER's: all its curtailment in the window, whatever
        the cause; < 0 load shed), messages on a link in the window (``messages_sent``,
        ``lost``, ``dropped_down``), a flap's ``outages`` and ``down_s``, an offline GER's
        ``messages_dropped_on_arrival``, ``solves_skipped``, ``tracking_ticks_skipped``,
        ``rejoined_ms``, a solver fault's ``failed_solves``, a sensor's ``ticks_misread``
        and ``worst_error_kwh``."""
        out = []
        for k, f in enumerate(self.specs):
            end = f.end_ms if f.end_ms is not None else until_ms
            st = dict(self.stats[k])
            started = f.start_ms < until_ms
            row: dict[str, Any] = {
                "fault": k, "kind": f.kind, **({"ger": self.names[f.ger]} if f.ger >= 0 else {}),
                **({"edge": self._edge_name(f.edge)} if TARGET[f.kind] == "edge" else {}),
                "start_ms": f.start_ms, "end_ms": f.end_ms, "began": started,
                "what": describe(f, self.names, self.edges),
            }  # fmt: skip
            if k in self.active and f.kind in ("ger_offline", "converter"):  # open at the end
                st["curtailed_in_window_kwh"] = float(self.model.fleet.ledger.curtailed[f.ger]
                                            - self._curtailed_at.get(k, 0.0))  # fmt: skip
            if f.kind in ("link_flap", "loss_burst") and started:
                a, b = self.edges[f.edge]
                on = ((log["src"] == a) & (log["dst"] == b)) | ((log["src"] == b) & (log["dst"] == a))
                inside = on & (log["sent_ms"] >= f.start_ms) & (log["sent_ms"] < end)
                st["messages_sent"] = int(inside.sum())
                st["lost"] = int((inside & (log["status"] == "lost")).sum())
                st["dropped_down"] = int((inside & (log["status"] == "down")).sum())
            if f.kind == "link_flap" and started:
                wins = self.windows.get(k, ())
                st["outages"] = len(wins)
                st["down_s"] = sum(b - a for a, b in wins) / 1000
            if f.kind == "ger_offline" and started:
                st["messages_dropped_on_arrival"] = int(
                    ((log["dst"] == f.ger) & (log["status"] == "offline")).sum())
            if f.kind == "solver":
                st["failed_solves"] = sum(1 for x in failures if x.get("fault") == k)
            row["response"] = _response(f, st, started)
            row.update(st)
            out.append(row)
        return out


def _unnamed(text: str, name: str) -> str:
    """``text`` without its leading GER name (``"DER3: ..."``, ``"DER3 held ..."``)."""
    for head in (f"{name}: ", f"{name} "):
        if text.startswith(head):
            return text[len(head):]
    return text


def _response(f: FaultSpec, st: dict[str, Any], started: bool) -> str:
    """One line: what the model did about the fault."""
    if not started:
        return "none: the run ended before the fault's window"
    if f.kind == "ger_offline":
        back = (f"rejoined at {st['rejoined_ms']} ms and re-planned" if "rejoined_ms" in st
                else "still offline at the run's end")  # fmt: skip
        return (f"stopped deciding and communicating; set-points held {f.hold_ms} ms, then "
                f"R-ports at 0 kW (island on its buffer); {back}")  # fmt: skip
    if f.kind == "converter":
        return str(st.get("response", ""))
    if f.kind == "link_flap":
        return (f"link down {st.get('outages', 0)} times ({st.get('down_s', 0):g} s in all); "
                f"{st.get('dropped_down', 0)} messages dropped; exchanges time out")  # fmt: skip
    if f.kind == "loss_burst":
        return (f"{st.get('lost', 0)} of {st.get('messages_sent', 0)} messages lost; "
                "missing values count as zero")  # fmt: skip
    if f.kind == "solver":
        return (f"{st.get('failed_solves', 0)} MMPC solves failed; the plan in force was kept "
                "(shifted), or the nominal plan without one")  # fmt: skip
    return (f"the FLC and the MMPC read a wrong E_B at {st.get('ticks_misread', 0)} tracking "
            f"ticks (worst error {st.get('worst_error_kwh', 0.0):.3g} kWh); the physics is "
            "untouched")  # fmt: skip


__all__ = ["FAULT_KINDS", "FaultRuntime", "FaultSpec", "describe", "flap_windows",
           "validate_faults"]
