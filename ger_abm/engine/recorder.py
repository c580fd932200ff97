"""What a run records, per 3-min interval: columns with reporters (as Mesa's DataCollector).

Each :class:`Column` names a quantity, says whether it is per GER, per edge or per interval,
its unit, whether it is taken when the interval begins (the tracking instant) or when it
ends, and a reporter that reads it from the model.  A new result column is one more entry
of :data:`COLUMNS`: the result's ``arrays()``, ``arrays.npz`` and the metadata that names
the CSV's columns follow from it.

Reporters see the model and, at an interval's end, the means over the interval
(``p_b``, ``dp``, ``edge``, ``ext``), taken once by the model.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from mypy_extensions import mypyc_attr

from ger_abm.control import delta_e_ref
from ger_abm.engine.network import Message


@dataclass(frozen=True)
class Column:
    """One recorded quantity.

    Attributes:
        name: the array's name (``<quantity>_<unit>``).
        per: ``"ger"`` (n values a row), ``"edge"`` (m values: into the edge's first GER)
            or ``"interval"`` (one value).
        unit: SI-ish unit (``kWh``, ``kW``, ``1``, ``ms``).
        at: ``"start"`` (taken at the interval's start, after the dispatch), ``"tracking"``
            (each agent's value at its tracking tick of the interval's index, row k its
            tick k: the interval's start with synchronised clocks) or ``"end"`` (at its end
            or, for means, over it).
        what: one line for people.
        report: ``(model, means) -> value``.
    """

    name: str
    per: str
    unit: str
    at: str
    what: str
    report: Callable[[Any, dict[str, np.ndarray]], Any]


COLUMNS: tuple[Column, ...] = (
    Column("t_ms", "interval", "ms", "start", "start of the interval",
           lambda m, _: m.kernel.now_ms),
    Column("e_b_kwh", "ger", "kWh", "end", "buffer energy at the interval's end",
           lambda m, _: m.fleet.e_b),
    Column("p_b_kw", "ger", "kW", "end", "mean buffer power, > 0 discharging",
           lambda _, mean: mean["p_b"]),
    Column("dp_kw", "ger", "kW", "end", "mean real-time variation dP",
           lambda _, mean: mean["dp"]),
    Column("delta_e_ref_in_kwh", "ger", "kWh", "tracking", "(16) dE_ref = ME_ref - E_B, the FLC's input",
           lambda m, _: m.tracking_in["delta_e_ref"]),
    Column("delta_e_ref_kwh", "ger", "kWh", "end", "(16) dE_ref at the interval's end",
           lambda m, _: delta_e_ref(m.plans.points_now(m.kernel.now_ms), m.fleet.e_b)),
    Column("m_a", "ger", "1", "tracking", "(17) emergency factor, the FLC's second input",
           lambda m, _: m.tracking_in["m_a"]),
    Column("np_c_kw", "ger", "kW", "tracking", "the FLC's output NP_c, > 0 to send",
           lambda m, _: m.tracking_in["np_c"]),
    Column("p_c_kw", "ger", "kW", "tracking", "(18) P_c, NP_c clipped to the buffer's rating",
           lambda m, _: m.tracking_in["p_c"]),
    Column("mp_c_kw", "ger", "kW", "end", "(22) compensation carried out, sent - received",
           lambda m, _: m.ports.balance()),
    Column("edge_kw", "edge", "kW", "end", "mean power on the edge",
           lambda _, mean: mean["edge"]),
    Column("edge_sched_kw", "edge", "kW", "start", "the MMPC schedule on the edge",
           lambda m, _: m.fleet.port_sched),
    Column("me_ref_kwh", "ger", "kWh", "tracking", "(11) ME_ref, the shifted reference",
           lambda m, _: m.tracking_in["me_ref"]),
    Column("e_ref_kwh", "ger", "kWh", "start", "the plan's unshifted E_ref",
           lambda m, _: m.plans.points_now(m.kernel.now_ms, m.plans.e_points)),
    Column("ext_kw", "ger", "kW", "end", "mean power of the GER's grid port (0 without one)",
           lambda _, mean: mean["ext"]),
)  # fmt: skip


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class Recorder:
    """Collects one row per interval from the columns' reporters.

    Args:
        columns: what to record (default :data:`COLUMNS`).
    """

    def __init__(self, columns: tuple[Column, ...] = COLUMNS) -> None:
        self.columns = columns
        self.rows: list[dict[str, np.ndarray]] = []
        self._open: dict[str, np.ndarray] | None = None

    def begin(self, model: Any) -> None:
        """The interval starts now: take the ``start`` columns."""
        self._open = {c.name: np.array(c.report(model, {}), copy=True)
                      for c in self.columns if c.at == "start"}  # fmt: skip

    def end(self, model: Any, means: dict[str, np.ndarray]) -> None:
        """The interval ends now: take the ``end`` and ``tracking`` columns, keep the row."""
        if self._open is None:
            return
        row = self._open
        row.update({c.name: np.array(c.report(model, means), copy=True)
                    for c in self.columns if c.at != "start"})  # fmt: skip
        self.rows.append(row)
        self._open = None

    @property
    def is_open(self) -> bool:
        return self._open is not None

    def stacked(self) -> dict[str, np.ndarray]:
        """Every column as an array, one row per interval, in :attr:`columns` order."""
        if not self.rows:
            raise RuntimeError("the run recorded no interval")
        return {c.name: np.array([r[c.name] for r in self.rows]) for c in self.columns}


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class MessageLog:
    """Every message sent: kind, sender, receiver, send time, delay (-1: not delivered)
    and status (``delivered``, ``lost``, ``down``, ``offline``: its receiver was offline
    when it arrived, or ``in_flight``: not delivered yet, at the run's end still on the
    way).

    Make it a :class:`~ger_abm.engine.network.MessageNetwork`'s ``log`` (or register
    :meth:`observe` as one of its observers): a message's row is written when it is sent
    and, if it was in flight, completed when it is delivered.

    The rows are kept in typed arrays (``array.array``: 8 bytes an integer, 2 a kind or
    status code), about 36 bytes a message: a day of 10,000 GERs sends some 18 million,
    which Python lists of int and str objects held at about 300 bytes each.
    """

    FIELDS: ClassVar[tuple[str, ...]] = ("kind", "src", "dst", "sent_ms", "delay_ms", "status")

    def __init__(self) -> None:
        self._kind = array("h")
        self._src = array("q")
        self._dst = array("q")
        self._sent = array("q")
        self._delay = array("q")
        self._status = array("h")
        self._codes: dict[str, dict[str, int]] = {"kind": {}, "status": {}}
        # (id of the message, its delay) -> its row while in flight (a list of rows, oldest
        # first, when it is in flight more than once: the same message sent twice with the
        # same delay, the rows alike in every field).
        self._in_flight: dict[tuple[int, int | None], int | list[int]] = {}

    def _code(self, field: str, text: str) -> int:
        codes = self._codes[field]
        code = codes.get(text)
        if code is None:
            code = codes[text] = len(codes)
        return code

    def observe(self, msg: Message, delay: int | None, status: str = "delivered") -> None:
        if status == "in_flight":
            key = (id(msg), delay)
            rows = self._in_flight.get(key)
            if rows is None:
                self._in_flight[key] = len(self._src)
            elif isinstance(rows, int):
                self._in_flight[key] = [rows, len(self._src)]
            else:
                rows.append(len(self._src))
            delay = None
        elif status == "delivered" or status == "offline":  # an in-flight message arrives
            key = (id(msg), delay)
            rows = self._in_flight.get(key)
            if rows is not None:
                if isinstance(rows, int):
                    row = rows
                    del self._in_flight[key]
                else:
                    row = rows.pop(0)
                    if len(rows) == 1:
                        self._in_flight[key] = rows[0]
                assert delay is not None
                self.arrived(row, delay, status)
                return
        self.sent(msg, status, -1 if delay is None else delay)

    def sent(self, msg: Message, status: str, delay: int = -1) -> int:
        """A message's row, written as it is sent (``status``: ``in_flight``, ``lost`` or
        ``down``; the delay -1 until it arrives, or ``delay`` where :meth:`observe` is told
        of an arrival it did not see sent); returns the row, for :meth:`arrived`.
        :meth:`observe`'s rows, without its search for the row at delivery: the network
        (its ``log``) keeps the row with the message in flight."""
        return self.sent_row(msg.kind, msg.src, msg.dst, msg.sent_ms, status, delay)

    def sent_row(self, kind: str, src: int, dst: int, sent_ms: int, status: str,
                 delay: int = -1) -> int:  # fmt: skip
        """:meth:`sent` of a message given by its fields (a round sent in bulk has no
        :class:`Message` objects)."""
        row = len(self._src)
        codes = self._codes["kind"]
        code = codes.get(kind)
        self._kind.append(self._code("kind", kind) if code is None else code)
        self._src.append(src)
        self._dst.append(dst)
        self._sent.append(sent_ms)
        self._delay.append(delay)
        codes = self._codes["status"]
        code = codes.get(status)
        self._status.append(self._code("status", status) if code is None else code)
        return row

    def arrived(self, row: int, delay: int, status: str) -> None:
        """Row ``row`` (of :meth:`sent`, in flight) arrives after ``delay`` ms: ``delivered``,
        or ``offline`` (its receiver was offline, and it was dropped)."""
        if status == "delivered":
            self._delay[row] = delay
        self._status[row] = self._code("status", status)

    def __len__(self) -> int:
        return len(self._src)

    def nbytes(self) -> int:
        """Bytes the rows take (the typed arrays' buffers)."""
        cols = (self._kind, self._src, self._dst, self._sent, self._delay, self._status)
        return sum(c.itemsize * len(c) for c in cols)

    def arrays(self) -> dict[str, np.ndarray]:
        def ints(col: array) -> np.ndarray:
            return np.array(col, dtype=np.int64)

        def texts(field: str, col: array) -> np.ndarray:
            table = np.array(list(self._codes[field]), dtype=str)
            return table[np.array(col, dtype=np.intp)] if len(col) else np.array([], dtype=str)

        return {"kind": texts("kind", self._kind), "src": ints(self._src),
                "dst": ints(self._dst), "sent_ms": ints(self._sent),
                "delay_ms": ints(self._delay), "status": texts("status", self._status)}  # fmt: skip


QUANTILES = (0.5, 0.95, 0.99)
_CHUNK = 1 << 16


def by_link(src: np.ndarray, dst: np.ndarray, n: int) -> dict[int, np.ndarray]:
    """The messages of each link: ``{min(a, b) * n + max(a, b): positions}``, the positions
    into ``src`` / ``dst`` of the link's messages in their order there, for the links that
    carry any.  One stable sort on the link's key: work ~ messages, not links x messages
    (a mask per link is 15,000 passes over 18 million messages at 10,000 GERs)."""
    lo = np.minimum(src, dst).astype(np.int64)
    key = lo * n + np.maximum(src, dst)
    del lo
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    del key
    # np.unique(sorted_key, return_index=True) of a sorted key, without its second sort:
    # the distinct keys and where each begins.
    first = np.ones(sorted_key.size, dtype=bool)
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    keys = sorted_key[starts]
    del first, sorted_key
    bounds = np.append(starts, order.size)
    return {int(k): order[bounds[i]:bounds[i + 1]] for i, k in enumerate(keys)}


def by_edge(src: np.ndarray, dst: np.ndarray, at: np.ndarray,
            edges: Sequence[tuple[int, int]], n: int) -> list[np.ndarray]:  # fmt: skip
    """For each edge ``(a, b)`` of ``edges``, the positions ``at`` (into ``src`` / ``dst``)
    of its messages, in their order there (empty where it carries none): :func:`by_link`
    of those messages, looked up per edge."""
    group = by_link(src[at], dst[at], n)
    none = at[:0]
    out = []
    for a, b in edges:
        mine = group.get(min(a, b) * n + max(a, b))
        out.append(none if mine is None else at[mine])
    return out


def message_report(
    log: dict[str, np.ndarray],
    names: tuple[str, ...],
    late: dict[str, int] | None = None,
    edges: Sequence[tuple[int, int]] | None = None,
) -> dict[str, Any]:
    """What a timing study reads of the messages: per kind, sent, delivered, lost, dropped
    on a down link, in flight (not delivered by the run's end) and late (arrived after the
    exchange they belong to had moved on); and
    the one-way delay's quantiles (p50, p95, p99, max, ms) over all messages and per link
    (``"<a>-<b>"`` by GER names, as the edge ``(a, b)`` of ``edges`` names them, in their
    order, as ``edge_kw`` and the timeseries do; without ``edges``, the lower index
    first)."""
    kind_of = log["kind"]
    kinds_seen: set[str] = set()
    for k in range(0, kind_of.size, _CHUNK):  # (a chunk at a time: few str objects at once)
        kinds_seen.update(kind_of[k:k + _CHUNK].tolist())
    kinds = sorted(kinds_seen)
    status = log["status"]
    # Each status's mask once, not once per kind.
    masks = {s: status == s for s in ("delivered", "lost", "down", "offline", "in_flight")}
    per_kind: dict[str, dict[str, int]] = {}
    for kind in kinds:
        mine = kind_of == kind
        per_kind[kind] = {"sent": int(mine.sum()),
                          "delivered": int((mine & masks["delivered"]).sum()),
                          "lost": int((mine & masks["lost"]).sum()),
                          "dropped_down": int((mine & masks["down"]).sum()),
                          "dropped_offline": int((mine & masks["offline"]).sum()),
                          "in_flight": int((mine & masks["in_flight"]).sum()),
                          "late": int((late or {}).get(kind, 0))}  # fmt: skip
    ok = masks.pop("delivered")
    del masks
    delays = np.asarray(log["delay_ms"])[ok]
    # (the delivered only) grouped by link once
    n = len(names)
    group = by_link(np.asarray(log["src"])[ok], np.asarray(log["dst"])[ok], n)
    named = [(k // n, k % n) for k in group] if edges is None else [
        (a, b) for a, b in edges if min(a, b) * n + max(a, b) in group]  # fmt: skip
    links: dict[str, dict[str, float]] = {}
    for a, b in named:
        links[f"{names[a]}-{names[b]}"] = _quantiles(delays[group[min(a, b) * n + max(a, b)]])
    return {"per_kind": per_kind, "delay_ms": _quantiles(delays), "delay_ms_per_link": links}


def _quantiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {}
    q = np.quantile(x, QUANTILES)
    return {"p50": float(q[0]), "p95": float(q[1]), "p99": float(q[2]), "max": float(x.max()),
            "count": int(x.size)}  # fmt: skip
