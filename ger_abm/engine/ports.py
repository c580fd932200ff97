"""Port set-points in one object: who controls each port, its rating, the plan's schedule
and the compensation the FCS agreed.

A port's power is physical and the same at both ends; the end that controls it (the master
end of an edge, else its first GER; a GER for its own grid port) sets it.  The schedule of
each edge and grid port comes, slot by slot, from the plan of the GER controlling it, held
within the port's rating P_RN; compensation is added on top and never takes
``|scheduled + compensation|`` past P_RN.  The fleet integrates what is in force
(``fleet.port_sched + fleet.port_comp`` on the edges, ``fleet.ext`` on the grid ports).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from mypy_extensions import mypyc_attr

from ger_abm.control._checks import FloatArray
from ger_abm.control.compensation import edge_compensation_balance
from ger_abm.engine.fleet import Fleet

#: ("edge", edge index, +1 if the GER is the edge's first end else -1) or ("grid", -1, 1.0)
Port = tuple[str, int, float]


@mypyc_attr(allow_interpreted_subclasses=True)  # (subclassed where compiled: _native)
class Ports:
    """The network's ports and their set-points.

    Args:
        fleet: the state arrays whose ``port_sched``, ``port_comp`` and ``ext`` this sets.
        edges: (a, b) per edge, agent indices.
        masters: which agents are masters.
        has_grid: which agents have a grid port.
        p_rn_kw: (m,) the edges' ratings.
        horizon: slots per plan.
        before_change: called before any set-point changes (integrate up to now).

    Attributes:
        controller: (m,) the agent controlling each edge.
        of_ger: each agent's R-ports, its edges in ascending neighbour order, then its grid
            port.
        transfer_kw: (2, m) kW, the compensation agreed in this exchange period and carried
            out on each edge (a, b): row 0 from b into a, row 1 from a into b (nothing of
            size n x n: :attr:`transfers` builds that matrix for small networks and tests).
    """

    def __init__(
        self,
        fleet: Fleet,
        edges: Sequence[tuple[int, int]],
        masters: Sequence[bool],
        has_grid: Sequence[bool],
        p_rn_kw: FloatArray,
        horizon: int,
        before_change: Callable[[], None],
    ) -> None:
        self.fleet = fleet
        self.edges = tuple(edges)
        n, m = len(masters), len(self.edges)
        self.n, self.m = n, m
        self.p_rn = np.asarray(p_rn_kw, dtype=float)
        self.controller = np.array([b if masters[b] else a for (a, b) in self.edges], dtype=int)
        self.index: dict[tuple[int, int], int] = {}
        for k, (a, b) in enumerate(self.edges):
            self.index[(a, b)] = k
            self.index[(b, a)] = k
        neighbours: list[list[int]] = [[] for _ in range(n)]
        for a, b in self.edges:
            neighbours[a].append(b)
            neighbours[b].append(a)
        self.of_ger: list[list[Port]] = []
        for i in range(n):
            ports: list[Port] = []
            for j in sorted(neighbours[i]):
                k = self.index[(i, j)]
                ports.append(("edge", k, 1.0 if self.edges[k][0] == i else -1.0))
            if has_grid[i]:
                ports.append(("grid", -1, 1.0))
            self.of_ger.append(ports)
        # per GER, for schedule: its grid port's row (-1: none) and the rows, edges and
        # signs of the ports it controls
        self._controls: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        for i, ports in enumerate(self.of_ger):
            own = [(row, k, sign) for row, (kind, k, sign) in enumerate(ports)
                   if kind == "edge" and self.controller[k] == i]  # fmt: skip
            grid = [row for row, (kind, _, _) in enumerate(ports) if kind == "grid"]
            self._controls.append((grid[0] if grid else -1,
                                   np.array([r for r, _, _ in own], dtype=np.intp),
                                   np.array([k for _, k, _ in own], dtype=np.intp),
                                   np.array([sg for _, _, sg in own], dtype=float)[:, None]))
        self.plan_sched = np.zeros((m, horizon))  # kW into each edge's first GER, per slot
        self.plan_ext = np.zeros((n, horizon))  # kW into each GER from its grid port
        self.edge_array = np.array(self.edges, dtype=np.intp).reshape(m, 2)
        self.transfer_kw = np.zeros((2, m))
        self._before_change = before_change
        #: (m,) kW, each edge's capacity now: its rating, or less under a fault
        #: (:meth:`set_limits`); (n,) each grid port's (inf: its plan's own).
        self.cap = self.p_rn.copy()
        self.ext_cap = np.full(n, np.inf)
        #: Edges and grid ports whose set-points are held as they are (a GER offline),
        #: within their capacity still (the other end's fault may lower it).
        self.frozen = np.zeros(m, dtype=bool)
        self.ext_frozen = np.zeros(n, dtype=bool)
        self.limited = False  # any limit or hold in force

    def set_limits(self, cap: FloatArray, ext_cap: FloatArray, frozen: np.ndarray,
                   ext_frozen: np.ndarray) -> None:  # fmt: skip
        """Faults' limits: each edge's capacity (<= its rating), each grid port's, and the
        ports whose set-points hold (:meth:`apply_slots` puts them in force)."""
        self.cap = np.minimum(np.asarray(cap, dtype=float), self.p_rn)
        self.ext_cap = np.asarray(ext_cap, dtype=float).copy()
        self.frozen = np.asarray(frozen, dtype=bool).copy()
        self.ext_frozen = np.asarray(ext_frozen, dtype=bool).copy()
        self.limited = bool(np.any(self.cap < self.p_rn) or np.isfinite(self.ext_cap).any()
                            or self.frozen.any() or self.ext_frozen.any())  # fmt: skip

    @property
    def transfers(self) -> FloatArray:
        """(n, n) kW, ``[i, j]`` the compensation from j into i in this period, built from
        :attr:`transfer_kw` when asked (tests, small networks; the run never builds it)."""
        out = np.zeros((self.n, self.n))
        a, b = self.edge_array[:, 0], self.edge_array[:, 1]
        out[a, b] = self.transfer_kw[0]
        out[b, a] = self.transfer_kw[1]
        return out

    def balance(self) -> FloatArray:
        """(n,) kW, (22) ``MP_c``: compensation sent minus received in this period."""
        return edge_compensation_balance(self.edge_array, self.transfer_kw, self.n)

    def other_end(self, k: int, i: int) -> int:
        """The GER at the other end of edge k from GER i."""
        a, b = self.edges[k]
        return b if a == i else a

    # ------------------------------------------------------------------ the plan's part

    def schedule(self, i: int, p_r: FloatArray) -> None:
        """GER i's plan ``p_r`` (its ports x T, kW into i): the schedules of the ports it
        controls, within their ratings (np.clip's bits by its ufuncs, for rn > 0, >=
        MIN_RATING), all of them at once (the same operations on every element as one
        port at a time)."""
        grid, rows, ks, signs = self._controls[i]
        if grid >= 0:
            self.plan_ext[i] = p_r[grid]
        if ks.size:
            rn = self.p_rn[ks][:, None]
            self.plan_sched[ks] = np.minimum(np.maximum(signs * p_r[rows], -rn), rn)

    def apply_slots(self, slot: np.ndarray) -> None:
        """Put in force slot ``slot[i]`` of each GER's schedule (an edge follows its
        controller's).  Compensation agreed under the previous schedule is trimmed where
        the new one leaves it less headroom, so ``|scheduled + compensation| <= P_RN``
        still holds (a plan may take effect during an exchange period)."""
        ext = self.plan_ext[np.arange(self.n), slot]
        sched = self.plan_sched[np.arange(self.m), slot[self.controller]]
        limit = self.p_rn
        if self.limited:  # faults: capacities below the ratings, set-points held
            limit = self.cap
            ext = np.clip(np.where(self.ext_frozen, self.fleet.ext, ext), -self.ext_cap,
                          self.ext_cap)  # fmt: skip
            held = np.where(self.frozen, self.fleet.port_sched, sched)
            sched = np.clip(held, -limit, limit)  # a held set-point, too, within capacity
        self.fleet.ext = ext
        self.fleet.port_sched = sched
        comp = self.fleet.port_comp
        for k in np.flatnonzero(np.abs(sched + comp) > limit):  # only where it is past
            trimmed = np.copysign(limit[k], sched[k] + comp[k]) - sched[k]
            factor = trimmed / comp[k]  # in [0, 1): the same direction, less of it
            self.transfer_kw[:, k] *= factor
            comp[k] = trimmed

    # ------------------------------------------------------------------ compensation

    def start_exchange_period(self, agents: np.ndarray) -> None:
        """A new 3-min period of ``agents``: the compensation on the ports they control
        ends (it held until the controller's next period)."""
        if agents.size == self.n and not self.limited:  # everyone: all of it
            self.fleet.port_comp[:] = 0.0
            self.transfer_kw[:] = 0.0
            return
        mine = np.isin(self.controller, agents) & ~self.frozen
        self.fleet.port_comp[mine] = 0.0
        self.transfer_kw[:, mine] = 0.0

    def headroom_kw(self, giver: int, receiver: int) -> float:
        """How much more the port between ``giver`` and ``receiver`` may carry from the giver
        into the receiver now, before ``|scheduled + compensation|`` reaches its P_RN."""
        k = self.index[(giver, receiver)]
        if self.frozen[k]:
            return 0.0
        flow = float(self.fleet.port_sched[k] + self.fleet.port_comp[k])  # into the first GER
        into_first = self.edges[k][0] == receiver
        return max(self.cap[k] - flow if into_first else self.cap[k] + flow, 0.0)

    def headroom_matrix(self, port_comp: np.ndarray) -> FloatArray:
        """(n, n) kW: ``[i, j]`` the headroom from j into i (as :meth:`headroom_kw`) with
        the schedules in force and compensation ``port_comp`` (m,); 0 off the edges (for
        comparing with the centralised FCS in tests: the run never builds it)."""
        out = np.zeros((self.n, self.n))
        flow = self.fleet.port_sched + port_comp
        for k, (a, b) in enumerate(self.edges):
            out[a, b] = max(self.cap[k] - float(flow[k]), 0.0)
            out[b, a] = max(self.cap[k] + float(flow[k]), 0.0)
        return out

    def agreed(self, by: int, giver: int, receiver: int, kw: float) -> None:
        """Agent ``by`` knows that ``kw`` flows from ``giver`` to ``receiver`` (the receiver
        when it accepts, the giver when it hears the acceptance): carried out now if ``by``
        controls the port, never past its rating (the agreed value is already trimmed to
        the headroom; this holds the limit whatever a protocol agreed)."""
        k = self.index[(giver, receiver)]
        if by not in (giver, receiver) or self.controller[k] != by or self.frozen[k]:
            return
        self._before_change()
        kw = min(kw, self.headroom_kw(giver, receiver))
        into_first = self.edges[k][0] == receiver
        self.fleet.port_comp[k] += kw if into_first else -kw
        self.transfer_kw[0 if into_first else 1, k] += kw
