"""Invariants checked while a network runs, always on, at O(n + m) per 3-min interval.

* **ledger**: every GER's energy ledger (``in = stored + bus + losses + curtailed``) and the
  network's close within :data:`LEDGER_TOL_KWH` at the end of every interval;
* **buffer_bounds**: every buffer within ``[E_min, E_max]``.  Where the physics would push
  one out (or past its rating P_BN) the B-layer's protection limits its power and the rest
  is curtailed (:class:`~ger_abm.engine.fleet.Fleet`); each such episode is logged as a
  ``protection`` event (its GER, when it began and ended, the bound, the energy curtailed);
* **edge_rating**: every edge's power ``|scheduled + compensation|`` within its capacity
  (its rating P_RN, or a fault's lower limit), and every grid port within a fault's
  limit, checked whenever set-points are put in force and at every interval's end;
* **u_bus_band** (device model on): every GER's bus voltage within ``trip_band_pct`` of
  its rating; each excursion is logged as a ``trip`` event;
* **finite**: no NaN or inf in the state, the recorded means, the FLC's outputs, the
  variation's samples or a plan; one stops the run at once with an
  :class:`InvariantError` naming the GER, the quantity and the time.

A violation of the first three is never silent: it is counted, logged as an ``invariant``
event and kept in the summary with the worst value.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.engine.fleet import Ledger
from ger_abm.errors import GerAbmError

#: The ledgers must close to this, kWh.
LEDGER_TOL_KWH = 1e-6
#: Slack on the bounds and ratings (rounding), relative to their size.
REL_TOL = 1e-9
#: Curtailment below this within an interval is rounding, not protection, kWh.
PROTECTION_MIN_KWH = 1e-9

Log = Callable[..., dict[str, Any]]


class InvariantError(GerAbmError, RuntimeError):
    """A non-finite value: the run stops at once.

    Attributes:
        ger: the GER's name (or None: the network).
        quantity: what is not finite.
        t_ms: when it was found, ms.
    """

    def __init__(self, message: str, ger: str | None = None, quantity: str = "",
                 t_ms: int = 0) -> None:  # fmt: skip
        super().__init__(message)
        self.ger, self.quantity, self.t_ms = ger, quantity, t_ms
        self.args = (message, ger, quantity, t_ms)  # SimPy re-raises type(e)(*e.args)
        self.message = message

    def __str__(self) -> str:
        return self.message


class Invariants:
    """The checks of one run and what they found.

    Args:
        names: the GERs' names.
        edge_names: the edges' names (``"<a>-<b>"``).
        e_min, e_max: (n,) kWh, the buffers' bounds.
        log: the event log's ``log(kind, text, ger=..., edge=..., t_ms=...)``.
        band_pct: the u_bus protection band, % of rated, or None (energy level).
    """

    def __init__(self, names: tuple[str, ...], edge_names: tuple[str, ...], e_min: FloatArray,
                 e_max: FloatArray, log: Log, band_pct: float | None = None) -> None:  # fmt: skip
        self.names, self.edge_names = names, edge_names
        self.e_min, self.e_max = e_min, e_max
        self.log = log
        self.band_pct = band_pct
        n = len(names)
        self.checks: dict[str, dict[str, Any]] = {
            "ledger": {"checked": 0, "violations": 0, "worst_kwh": 0.0,
                       "limit_kwh": LEDGER_TOL_KWH},
            "buffer_bounds": {"checked": 0, "violations": 0, "worst_outside_kwh": 0.0,
                              "protections": 0, "curtailed_kwh": 0.0},
            "edge_rating": {"checked": 0, "violations": 0, "worst_ratio": 0.0},
            "finite": {"checked": 0, "violations": 0},
        }  # fmt: skip
        if band_pct is not None:
            self.checks["u_bus_band"] = {"checked": 0, "trips": 0, "worst_pct": 0.0,
                                         "band_pct": band_pct}  # fmt: skip
        self._curtailed = np.zeros(n)
        self._protect: dict[int, dict[str, Any]] = {}  # GER -> its open protection event
        self._trip: dict[int, dict[str, Any]] = {}
        self._u_seen = 0

    # ------------------------------------------------------------------ finite

    def finite(self, what: str, values: FloatArray, t_ms: int, rows: np.ndarray | None = None,
               per: str = "ger", ger: int | None = None) -> None:  # fmt: skip
        """Stop the run at once if ``values`` hold a NaN or inf; their last axis is per GER
        (``per = "ger"``, the GERs ``rows``, default all) or per edge (``"edge"``); or all
        of them are GER ``ger``'s."""
        c = self.checks["finite"]
        c["checked"] += 1
        v = np.asarray(values, dtype=float)
        bad = ~np.isfinite(v)
        if not bad.any():
            return
        c["violations"] += 1
        pos = tuple(int(x) for x in np.argwhere(bad)[0])
        who: str | None = None
        if ger is not None:
            who = self.names[ger]
        elif v.ndim:
            col = pos[-1] if rows is None else int(rows[pos[-1]])
            table = self.names if per == "ger" else self.edge_names
            who = table[col] if 0 <= col < len(table) else str(col)
        where = f" of {who}" if who is not None else ""
        raise InvariantError(f"{what}{where} at t = {t_ms} ms is {v[pos]}: the run stops",
                             who, what, t_ms)  # fmt: skip

    def finite_parts(self, what: str, parts: tuple[FloatArray, ...], t_ms: int,
                     ger: int | None = None) -> None:  # fmt: skip
        """:meth:`finite` of ``parts`` taken together (one check), all of them GER
        ``ger``'s: joined only when one holds a NaN or inf (for the message)."""
        if all(np.isfinite(p).all() for p in parts):
            self.checks["finite"]["checked"] += 1
            return
        self.finite(what, np.concatenate([np.ravel(p) for p in parts]), t_ms, ger=ger)

    # ------------------------------------------------------------------ edges

    def edges(self, flow: FloatArray, cap: FloatArray, t_ms: int,
              grid: FloatArray | None = None, grid_cap: FloatArray | None = None) -> None:
        """Every edge within its capacity, and every grid port within its fault's limit
        (``grid``, ``grid_cap``: (n,) kW, inf where none); a violation is counted and
        logged."""
        if grid is not None and grid_cap is not None:
            over = np.flatnonzero(np.abs(grid) > grid_cap * (1 + REL_TOL) + 1e-9)
            for i in map(int, over):
                self.checks["edge_rating"]["violations"] += 1
                self.log("invariant", f"grid port of {self.names[i]} carries {grid[i]:.6g} kW, "
                         f"above its limit {grid_cap[i]:.6g} kW", ger=i, t_ms=t_ms)  # fmt: skip
        c = self.checks["edge_rating"]
        c["checked"] += 1
        mag = np.abs(flow)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(cap > 0, mag / np.where(cap > 0, cap, 1.0),
                             np.where(mag > 0, np.inf, 0.0))  # fmt: skip
        worst = float(ratio.max(initial=0.0))
        c["worst_ratio"] = max(c["worst_ratio"], worst)
        over = np.flatnonzero(mag > cap * (1 + REL_TOL) + 1e-9)
        for k in over:
            c["violations"] += 1
            self.log("invariant", f"edge {self.edge_names[k]} carries {mag[k]:.6g} kW, above "
                     f"its capacity {cap[k]:.6g} kW", edge=int(k), t_ms=t_ms)  # fmt: skip

    # ------------------------------------------------------------------ an interval

    def interval(self, t_ms: int, t0_ms: int, e_b: FloatArray, ledger: Ledger,
                 bus_stored: FloatArray, p_bn: FloatArray) -> None:  # fmt: skip
        """The checks at the end of the interval ``[t0_ms, t_ms)``."""
        c = self.checks["ledger"]
        c["checked"] += 1
        residual = ledger.residual(e_b) - bus_stored
        net = float(np.sum(residual))
        worst = max(float(np.max(np.abs(residual), initial=0.0)), abs(net))
        c["worst_kwh"] = max(c["worst_kwh"], worst)
        if worst > LEDGER_TOL_KWH:
            c["violations"] += 1
            i = int(np.argmax(np.abs(residual)))
            self.log("invariant", f"energy ledger residual {worst:.3g} kWh (worst GER "
                     f"{self.names[i]}: {residual[i]:.3g} kWh) exceeds {LEDGER_TOL_KWH:g}",
                     ger=i, t_ms=t_ms)  # fmt: skip
        b = self.checks["buffer_bounds"]
        b["checked"] += 1
        tol = REL_TOL * np.maximum(np.abs(self.e_max), 1.0)
        outside = np.maximum(self.e_min - e_b, e_b - self.e_max)
        b["worst_outside_kwh"] = max(b["worst_outside_kwh"], float(outside.max(initial=0.0)))
        for i in map(int, np.flatnonzero(outside > tol)):
            b["violations"] += 1
            self.log("invariant", f"{self.names[i]}: E_B = {e_b[i]:.9g} kWh outside "
                     f"[{self.e_min[i]:g}, {self.e_max[i]:g}]", ger=int(i), t_ms=t_ms)  # fmt: skip
        self._protection(t_ms, t0_ms, e_b, ledger.curtailed, p_bn)

    def _protection(self, t_ms: int, t0_ms: int, e_b: FloatArray, curtailed: FloatArray,
                    p_bn: FloatArray) -> None:  # fmt: skip
        """Curtailment in the interval is the B-layer's protection: an episode per GER."""
        d = curtailed - self._curtailed
        self._curtailed = curtailed.copy()
        active = np.abs(d) > PROTECTION_MIN_KWH
        b = self.checks["buffer_bounds"]
        for i in map(int, np.flatnonzero(active)):
            ev = self._protect.get(i)
            if ev is None:
                tol = 1e-6 * max(abs(float(self.e_max[i])), 1.0)
                if e_b[i] <= self.e_min[i] + tol:
                    why = "at E_min: load shed"
                elif e_b[i] >= self.e_max[i] - tol:
                    why = "at E_max: surplus spilled"
                else:
                    why = f"at its rating P_BN = {p_bn[i]:g} kW"
                ev = self.log("protection", f"{self.names[i]}: B-layer protection {why}",
                              ger=int(i), t_ms=t0_ms)  # fmt: skip
                ev["curtailed_kwh"] = 0.0
                self._protect[int(i)] = ev
                b["protections"] += 1
            ev["curtailed_kwh"] += float(d[i])
            b["curtailed_kwh"] += abs(float(d[i]))
        for i in [j for j in self._protect if not active[j]]:
            self._protect.pop(i)["end_ms"] = t0_ms

    def u_bus(self, t_ms: int, lo: list[FloatArray], hi: list[FloatArray],
              t_s: list[int], u_rated: float) -> None:  # fmt: skip
        """The bus voltages of the samples recorded since the last call within the band;
        each GER's excursion is a ``trip`` event (device model on)."""
        if self.band_pct is None:
            return
        c = self.checks["u_bus_band"]
        new = slice(self._u_seen, len(lo))
        self._u_seen = len(lo)
        if new.start == new.stop:
            return
        lo_a, hi_a = np.array(lo[new]), np.array(hi[new])
        dev = np.maximum(u_rated - lo_a, hi_a - u_rated) / u_rated * 100.0  # (S, n) %
        c["checked"] += int(dev.shape[0])
        c["worst_pct"] = max(c["worst_pct"], float(dev.max(initial=0.0)))
        out = dev > self.band_pct
        times = t_s[new]
        for i in range(dev.shape[1]):
            rows = np.flatnonzero(out[:, i])
            ev = self._trip.get(i)
            if rows.size and ev is None:
                ev = self.log("trip", f"{self.names[i]}: u_bus {dev[rows[0], i]:.2f} % off "
                              f"its rating, outside the {self.band_pct:g} % band", ger=i,
                              t_ms=int(times[rows[0]]))  # fmt: skip
                self._trip[i] = ev
                c["trips"] += 1
            if ev is not None and not out[-1, i]:
                ev["end_ms"] = int(times[-1])
                self._trip.pop(i)

    def report(self, network_residual_kwh: float) -> dict[str, dict[str, Any]]:
        """Each check: how often it ran, its violations and its worst value (the ledger's
        with the run's exact network residual at the end)."""
        out = {k: dict(v) for k, v in self.checks.items()}
        led = out["ledger"]
        led["worst_kwh"] = max(led["worst_kwh"], abs(network_residual_kwh))
        led["final_network_residual_kwh"] = network_residual_kwh
        return out


__all__ = ["LEDGER_TOL_KWH", "InvariantError", "Invariants"]
