"""The agent-based model: Mesa agents on the network graph, driven by SimPy processes.

Each GER is a Mesa agent (:class:`GerAgent`) fixed to its node of the graph
(``mesa.discrete_space.Network``, which supplies its neighbours).  An agent owns its
decisions: it builds and solves its MMPC problem (2)-(15), holds its plan, its tracking
policy and its sharing protocol, which sees the model only through a narrow
:class:`~ger_abm.engine.protocol.Host`.  The state shared across agents is vectorised:

* :class:`~ger_abm.engine.fleet.Fleet`: buffers, the powers in force, the exact
  energy-level integrator and the ledger;
* :class:`~ger_abm.engine.plans.Plans`: every plan in force, carried out slot by slot;
* :class:`~ger_abm.engine.ports.Ports`: who controls each port, its rating, schedule and
  compensation;
* :class:`~ger_abm.engine.recorder.Recorder`: what is recorded, per interval.

Four processes bind them to the clock (:mod:`~ger_abm.engine.kernel`):

* **variation** (``Priority.MEASURE``, every 3 min): closes the interval that ends, draws
  the next block of real-time variation samples (one per ``sample_ms``) for all GERs;
* **MMPC** (``Priority.MMPC``, every 15 min): every ``mmpc_period_ms`` masters plan, then
  slaves follow; in between, the next slot of every plan is carried out;
* **tracking** (``Priority.TRACKING``, every 3 min): (16)-(18) for all agents in one numpy
  call per policy, then each agent's sharing protocol starts its FCS message rounds;
* **messages** (``Priority.MESSAGE``): deliveries over the links (:mod:`.network`).

The converter integration is the fleet's exact energy-level integrator (or the device
model, :mod:`.devices`), advanced whenever an event reads or changes the powers.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import math
import os
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import mesa
import networkx as nx
import numpy as np
from mesa.discrete_space import FixedAgent, Network

from ger_abm._gc import QuietCollector, young_pass
from ger_abm.control import (
    FuzzyTracker,
    MmpcProblem,
    MmpcResult,
    delta_e_ref,
    edge_compensation_balance,
    nominal_plan,
    shifted_plan,
    solve_mmpc,
    u_layer_power,
)
from ger_abm.control._checks import FloatArray
from ger_abm.control.source import ProblemKey, ProblemSource, problem_key
from ger_abm.engine.devices import DeviceLevelFleet
from ger_abm.engine.faults import FaultRuntime
from ger_abm.engine.fleet import Fleet
from ger_abm.engine.invariants import Invariants
from ger_abm.engine.kernel import (
    MMPC_PERIOD_MS,
    MS_PER_H,
    TRACKING_PERIOD_MS,
    Kernel,
    Priority,
)
from ger_abm.engine.network import AHEAD_MORE, Link, Message, MessageNetwork
from ger_abm.engine.plans import Plans
from ger_abm.engine.ports import Port, Ports
from ger_abm.engine.protocol import (
    FlcTracking,
    NoSharing,
    SharingProtocol,
    TrackingInputs,
    TrackingPolicy,
)
from ger_abm.engine.recorder import COLUMNS, Column, MessageLog, Recorder, message_report
from ger_abm.engine.rounds import PcBundle, PcRound
from ger_abm.engine.solve_pool import SolvePool
from ger_abm.engine.spec import MIN_RATING, GerSpec, NetworkScenario
from ger_abm.engine.timing import Clock, Delay, Ticker
from ger_abm.errors import ConfigError
from ger_abm.variation import DpStream

log = logging.getLogger("ger_abm")
#: the fewest GERs for which a model starts its solve worker by default (``solve_workers``)
AUTO_WORKER_GERS = 100


class GerAgent(FixedAgent):
    """One GER: a Mesa agent fixed to its node of the network graph.

    Attributes:
        index: position in the fleet's arrays.
        spec: its scenario entry.
        role: ``"master"`` or ``"slave"``.
        ports: its R-ports (:data:`~ger_abm.engine.ports.Port`), edges then grid port.
        tracking: the policy that turns its state into ``P_c``.
        protocol: its sharing protocol (FCS rounds over messages).
        plan: the plan in force (the latest that succeeded, or the nominal one).
    """

    def __init__(
        self,
        model: GridModel,
        index: int,
        spec: GerSpec,
        ports: list[Port],
        tracking: TrackingPolicy,
        protocol: SharingProtocol,
    ) -> None:
        super().__init__(model)
        self.index = index
        self.spec = spec
        self.role = spec.role
        self.ports = ports
        self.tracking = tracking
        self.protocol = protocol
        self.plan: MmpcResult | None = None
        self.solver_cache: Any = None  # its exact MMPC's solvers, set up at its first solve
        #: Its own converters' limits under a fault, kW: port (edge index, -1 the grid
        #: port) -> capacity, and its buffer's rating (None: as specified).
        self.port_limits: dict[int, float] = {}
        self.p_bn_limit: float | None = None
        self.cell = model.grid[index]
        self._edges = model.scenario.edges
        self._ports_cache: tuple[np.ndarray | None, list[np.ndarray], np.ndarray,
                                 np.ndarray] | None = None  # fmt: skip
        self._problem_memo: tuple[ProblemKey, MmpcProblem] | None = None
        self._source: ProblemSource | None = None
        protocol.bind(AgentHost(model, index))

    def _port_table(self) -> tuple[np.ndarray | None, list[np.ndarray], np.ndarray, np.ndarray]:
        """What :meth:`port_data` reads of its ports, gathered once (the scenario's edges and
        grid port do not change during a run): the dispatch profiles signed into the GER,
        stacked (Ns, L) kW when they share one length L (else None), and each one
        (L_i,) kW; alpha (Ns,) and the ratings (Ns,) kW as specified."""
        if self._ports_cache is None:
            profiles, alphas, rns = [], [], []
            for kind, k, sign in self.ports:
                if kind == "edge":
                    e = self._edges[k]
                    profiles.append(sign * np.asarray(e.p_ref_kw, dtype=float))
                    alphas.append(e.alpha_a if e.a == self.index else e.alpha_b)
                    rns.append(e.p_rn_kw)
                else:
                    grid = self.spec.grid
                    assert grid is not None
                    profiles.append(np.asarray(grid.p_ref_kw, dtype=float))
                    alphas.append(grid.alpha)
                    rns.append(grid.p_rn_kw)
            same = len({p.size for p in profiles}) == 1
            stacked = np.array(profiles) if same else None
            alpha, rn = np.array(alphas), np.array(rns)
            for a in (stacked, alpha, rn):
                if a is not None:
                    a.setflags(write=False)
            self._ports_cache = (stacked, profiles, alpha, rn)
        return self._ports_cache

    @property
    def source(self) -> ProblemSource:
        """What its MMPC problems are built from, but a tick's data (built once: the
        scenario's edges, grid port and its own spec do not change during a run)."""
        if self._source is None:
            stacked, profiles, alpha, rn = self._port_table()
            g = self.spec
            self._source = ProblemSource(
                role=g.role, port_keys=tuple(k for _, k, _ in self.ports),
                edge_ports=tuple(kind == "edge" for kind, _, _ in self.ports),
                stacked=stacked, profiles=() if stacked is not None else tuple(profiles),
                alpha=alpha, p_rn=rn,
                p_u_var=np.asarray(g.p_u_var_kw, dtype=float), e_min=g.e_min_kwh,
                e_max=g.e_max_kwh, p_bn=g.p_bn_kw, eta_ch=g.eta_ch, eta_dis=g.eta_dis,
                dt_h=0.25, min_rating=MIN_RATING,
            )  # fmt: skip
        return self._source

    def port_data(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Its ports' dispatch P_ref over ``slots`` (Ns, len(slots)) kW into the GER, alpha
        (Ns,) and ratings (Ns,) kW (a converter's fault limits its port's).  The P_ref is a
        new array; alpha and the ratings without a fault are shared and read-only."""
        return self.source.port_data(slots, self.port_limits)

    def problem_key(self, slots: np.ndarray, e_now_kwh: float,
                    from_masters: dict[int, np.ndarray]) -> ProblemKey:  # fmt: skip
        """What tells its problems apart (:func:`~ger_abm.control.source.problem_key`): the
        slots, the energy's bits, the given ports' bits and its converters' fault limits."""
        return problem_key(slots, e_now_kwh, from_masters, self.port_limits, self.p_bn_limit)

    def mmpc_problem(
        self, slots: np.ndarray, e_now_kwh: float, from_masters: dict[int, np.ndarray]
    ) -> MmpcProblem:
        """Its problem (2)-(10) over ``slots``; ``from_masters`` maps an edge to the power
        its master's plan puts into this GER (a slave's given ports; the others carry their
        reference within the port's rating): :meth:`ProblemSource.problem
        <ger_abm.control.source.ProblemSource.problem>` of its :attr:`source`.

        The last problem built is kept with its :meth:`problem_key`: asked again with the
        same, it is returned again."""
        key = self.problem_key(slots, e_now_kwh, from_masters)
        memo = self._problem_memo
        if memo is not None and memo[0] == key:
            return memo[1]
        problem = self.source.problem(slots, e_now_kwh, from_masters, self.port_limits,
                                      self.p_bn_limit)  # fmt: skip
        self._problem_memo = (key, problem)
        return problem

    def solve(
        self, problem: MmpcProblem, method: str, options: dict[str, object], seed: int,
        periods_since: int,
    ) -> MmpcResult:  # fmt: skip
        """Solve its problem; the GA starts from its plan in force shifted by the 15-min
        periods since (the horizon rolls); the exact solve needs no start and re-solves its
        own solvers with the new data (:class:`ger_abm.control.exact.SolverCache`)."""
        warm = None
        prev = self.plan
        if method == "ga" and prev is not None and prev.p_b.size == problem.horizon:
            warm = shifted_plan(prev, periods_since)
        if method == "exact":
            options = dict(options)
            if options.pop("reuse_solvers", True):
                if self.solver_cache is None:
                    from ger_abm.control.exact import SolverCache

                    self.solver_cache = SolverCache()
                options["cache"] = self.solver_cache
        return solve_mmpc(problem, method, seed=seed, warm_start=warm, **options)  # type: ignore[arg-type]

    def p_r_from(self, slot: int) -> np.ndarray:
        """Its plan's port powers from ``slot`` on, last slot held, (ports, T) kW."""
        assert self.plan is not None
        t = self.plan.p_r.shape[1]
        return np.asarray(self.plan.p_r[:, np.minimum(slot + np.arange(t), t - 1)])


#: What an agent's own protocol object may not replace for its round (a) to go in bulk.
_OVERRIDES = frozenset({"start", "on_message", "pcs_in", "_open", "_arm", "send"})

_DEADLINE = int(Priority.DEADLINE)  # (a plain int: the kernel's key without a conversion)


class AgentHost:
    """One agent's view of the model, all a :class:`SharingProtocol` sees (its ``Host``)."""

    def __init__(self, model: GridModel, index: int) -> None:
        self._model = model
        self.index = index
        self.n_agents = model.n_agents
        # (the model's clock and network never change: one attribute less per message)
        self._kernel, self._net = model.kernel, model.net

    def now_ms(self) -> int:
        return self._kernel.now_ms

    def neighbours(self) -> list[int]:
        return self._model.neighbours[self.index]

    def send(self, msg: Message) -> None:
        if self._model.offline[self.index]:  # offline (a fault): it sends nothing
            self._model.faults.count(self.index, "suppressed_sends")
            return
        self._net.send(msg)

    def call_at(self, time_ms: int, callback: Callable[[], None]) -> None:
        self._kernel.call_at(time_ms, _DEADLINE, callback)

    def headroom_kw(self, giver: int, receiver: int) -> float:
        return self._model.ports.headroom_kw(giver, receiver)

    def agreed(self, giver: int, receiver: int, kw: float) -> None:
        if not self._model.offline[self.index]:
            self._model.ports.agreed(self.index, giver, receiver, kw)


def _plan_for(t0: int, start: float, data: np.ndarray) -> np.ndarray:
    """A master's plan (its first slot from ``start``) on the slots of a slave's tick at
    ``t0``: shifted by the slots between them, last slot held."""
    shift = max(round((t0 - start) / MMPC_PERIOD_MS), 0)
    return data[np.minimum(shift + np.arange(data.size), data.size - 1)]


def _cyc(profile: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """A cyclic per-slot profile over ``slots``."""
    return np.asarray(profile, dtype=float)[slots % np.size(profile)]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What a run produced, per 3-min interval (rows) and agent (columns).

    Attributes:
        t_ms: (K,) ms, start of each interval.
        e_b_kwh: (K, n) buffer energy at the end of the interval.
        p_b_kw: (K, n) mean buffer power over the interval (> 0 discharging).
        dp_kw: (K, n) mean real-time variation dP.
        delta_e_ref_in_kwh: (K, n) dE_ref at the interval's start (the FLC's input, Fig. 13d).
        delta_e_ref_kwh: (K, n) dE_ref at the interval's end (Fig. 13c/e).
        m_a: (K, n) the FLC's second input.
        np_c_kw, p_c_kw: (K, n) the FLC's output and its clip (18).
        mp_c_kw: (K, n) compensation carried out (sent - received) (22).
        edge_kw: (K, m) mean power on each edge, into its first GER.
        edge_sched_kw: (K, m) the MMPC part of it at the interval's start.
        me_ref_kwh: (K, n) ME_ref at the interval's start.
        e_ref_kwh: (K, n) the plan's unshifted E_ref at the interval's start.
        ext_kw: (K, n) mean power of each GER's grid port (0 without one).
        message_log: every message: ``kind``, ``src``, ``dst``, ``sent_ms``, ``delay_ms``
            (-1: lost or dropped).
        u_bus: with the device model on: ``t_ms`` (S,) the end of each variation sample,
            ``min_v`` / ``max_v`` / ``end_v`` (S, n) the bus voltage's extremes over the
            sample and its value at the sample's end, ``u_rated_v``, and the
            1 ms capture windows, ``trace_t_ms`` (N,), ``trace_v`` and ``trace_p_b_kw``
            (N, n); None at the energy level.
        ledger: per-GER energy terms, kWh (``u_in``, ``port_in``, ``ext_in``, ``stored``,
            ``losses``, ``curtailed``, ``residual``).
        energy_residual_kwh: the network's ledger residual (0 up to rounding).
        events: events scheduled by the kernel.
        messages: message counters.
        wall_s: wall time of the run, s.
        sim_ms: simulated time, ms (the stop time of a partial run).
        success: the run reached its end and every MMPC solve succeeded (but those a
            solver fault made fail).
        message: what happened.
        partial: the run was stopped early (``should_stop``); the results hold the
            intervals completed by then.
        mmpc_failures: every MMPC solve that did not succeed: ``ger`` (name), ``t_ms``,
            ``message`` (the solver's word) and ``kept`` (the plan carried out instead).
        columns: every recorded column by name (the named attributes above and any a
            user's :class:`~ger_abm.engine.recorder.Column` adds).
        plans: the MMPC coordination: plan messages ``sent``; plans a slave solved with
            ``on_time``; plans that arrived ``late`` (after the slave had solved that
            period); ports solved without this period's plan, ``missing_used_previous``
            (the latest plan received for an earlier period, shifted) or
            ``missing_used_own_ref``; and
            ``not_this_period``, each such use (slave, master, time, what was used).
        network: what a timing study reads (:meth:`GridModel._network_report`).
        timings_s: wall time spent per part of the model, s.
        positions: (n, 2) the GERs' places on the scenario's map (``[[ger]] position``),
            or None where it gives none.
        event_log: what happened during the run, in time order: each event a dict of
            ``t_ms`` (int, ms since the start), ``end_ms`` (int, or None: instantaneous or
            still open at the end), ``kind`` (``fault`` windows, the model's ``response``
            to each, ``protection`` episodes (curtailment at a buffer's bound or rating),
            ``trip`` (u_bus out of its band) or ``invariant`` violations), ``ger`` (a
            GER's name or None), ``edge`` (``"<a>-<b>"`` by GER names, or None), ``fault``
            (the fault's index in the scenario, or None) and ``text`` (one line); a
            protection event also holds its ``curtailed_kwh``.
        faults: every fault of the scenario with its window, target, the response taken
            and its figures (:meth:`~ger_abm.engine.faults.FaultRuntime.report`).
        invariants: each invariant checked while running: how often, its violations and
            its worst value (:mod:`~ger_abm.engine.invariants`).
    """

    t_ms: np.ndarray
    e_b_kwh: FloatArray
    p_b_kw: FloatArray
    dp_kw: FloatArray
    delta_e_ref_in_kwh: FloatArray
    delta_e_ref_kwh: FloatArray
    m_a: FloatArray
    np_c_kw: FloatArray
    p_c_kw: FloatArray
    mp_c_kw: FloatArray
    edge_kw: FloatArray
    edge_sched_kw: FloatArray
    ledger: dict[str, FloatArray]
    energy_residual_kwh: float
    events: int
    messages: dict[str, Any]
    wall_s: float
    sim_ms: int
    success: bool
    message: str
    timings_s: dict[str, float]
    names: tuple[str, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    me_ref_kwh: FloatArray | None = None
    e_ref_kwh: FloatArray | None = None
    ext_kw: FloatArray | None = None
    e_min_kwh: FloatArray | None = None
    e_max_kwh: FloatArray | None = None
    message_log: dict[str, np.ndarray] | None = None
    u_bus: dict[str, np.ndarray] | None = None
    partial: bool = False
    mmpc_failures: tuple[dict[str, Any], ...] = ()
    columns: dict[str, np.ndarray] | None = None
    plans: dict[str, Any] | None = None
    positions: FloatArray | None = None
    network: dict[str, Any] | None = None
    event_log: tuple[dict[str, Any], ...] = ()
    faults: tuple[dict[str, Any], ...] = ()
    invariants: dict[str, Any] | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-interval arrays by name, every recorded column (for saving and
        comparing); :data:`~ger_abm.engine.recorder.COLUMNS` describes them."""
        if self.columns is not None:
            return dict(self.columns)
        return {k: getattr(self, k) for k in _NAMED_COLUMNS}


#: The columns that are also attributes of :class:`SimulationResult`.
_NAMED_COLUMNS = ("t_ms", "e_b_kwh", "p_b_kw", "dp_kw", "delta_e_ref_in_kwh", "delta_e_ref_kwh",
                  "m_a", "np_c_kw", "p_c_kw", "mp_c_kw", "edge_kw", "edge_sched_kw",
                  "me_ref_kwh", "e_ref_kwh", "ext_kw")  # fmt: skip


class GridModel(mesa.Model):
    """A GER network as a Mesa model, run on the SimPy kernel.

    Args:
        scenario: the validated scenario.
        seed: the run's seed (default: the scenario's); every stream derives from it.
        tracking: extra tracking policies by name, for ``GerSpec.tracking``.
        protocol: a factory ``(agent_index) -> SharingProtocol`` (default: the paper's FCS).
        columns: what to record per interval (default
            :data:`~ger_abm.engine.recorder.COLUMNS`; add a :class:`Column` for more).
        solve_workers: 1: a second process solves the MMPC problems by their closed forms
            ahead of the agents (:mod:`ger_abm.engine.solve_pool`; the results are the same
            bits as without it); 0: none; None (default): one where the exact method runs
            its closed forms, the network has at least :data:`AUTO_WORKER_GERS` GERs and
            this process may use two CPUs.
    """

    def __init__(
        self,
        scenario: NetworkScenario,
        seed: int | None = None,
        tracking: dict[str, TrackingPolicy] | None = None,
        protocol: Callable[[int], SharingProtocol] | None = None,
        columns: tuple[Column, ...] = COLUMNS,
        solve_workers: int | None = None,
    ) -> None:
        if solve_workers not in (None, 0, 1) or isinstance(solve_workers, bool):
            raise ConfigError([f"solve_workers = {solve_workers!r} must be 0, 1 or None "
                               "(one where it pays)"], "GridModel")  # fmt: skip
        policies: dict[str, TrackingPolicy] = {"none": NoSharing()}
        policies.update(tracking or {})
        scenario.validate(known_tracking=("flc", *policies))
        self.scenario = scenario
        self.seed_used = scenario.seed if seed is None else int(seed)
        root = np.random.SeedSequence(self.seed_used)
        s_mesa, s_var, s_links, s_mmpc, s_compute = root.spawn(5)
        (s_faults,) = root.spawn(1)  # after the others: a run without faults is unchanged
        super().__init__(rng=int(s_mesa.generate_state(1)[0]))
        gers, edges = scenario.gers, scenario.edges
        n, m = len(gers), len(edges)
        self.n_agents = n
        self.edge_list = tuple((e.a, e.b) for e in edges)
        self.graph = nx.Graph()
        self.graph.add_nodes_from(range(n))
        self.graph.add_edges_from(self.edge_list)
        self.grid = Network(self.graph, random=self.random)
        self.kernel = Kernel()
        self.net = MessageNetwork(
            self.kernel,
            self.edge_list,
            [e.link for e in edges],
            [np.random.default_rng(s) for s in s_links.spawn(m)],
        )
        self.var_rngs = [np.random.default_rng(s) for s in s_var.spawn(n)]
        # An MMPC seed stream per agent (the GA's): its seeds do not depend on the order in
        # which the agents solve (clock offsets reorder them) or on the other agents.
        self.mmpc_seeds = s_mmpc.spawn(n)
        # A compute-time stream per agent and kind (MMPC 2i, FLC 2i + 1): the draws of one
        # do not move another's, and a GER added at the end leaves the others' alone.
        kids = s_compute.spawn(2 * n)
        self.mmpc_compute_rngs = [np.random.default_rng(s) for s in kids[0::2]]
        self.flc_compute_rngs = [np.random.default_rng(s) for s in kids[1::2]]
        arr = lambda f: np.array([getattr(g, f) for g in gers], dtype=float)  # noqa: E731
        fleet_kwargs: dict[str, Any] = {}
        fleet_cls: type[Fleet] = Fleet
        if scenario.device is not None:
            fleet_cls, fleet_kwargs = DeviceLevelFleet, {"params": scenario.device}
        self.fleet = fleet_cls(
            e_b=arr("e_init_kwh"),
            e_min=arr("e_min_kwh"),
            e_max=arr("e_max_kwh"),
            p_bn=arr("p_bn_kw"),
            eta_ch=arr("eta_ch"),
            eta_dis=arr("eta_dis"),
            edges=np.array(self.edge_list, dtype=np.intp).reshape(m, 2),
            sample_ms=scenario.sample_ms,
            **fleet_kwargs,
        )
        self.ports = Ports(
            self.fleet,
            self.edge_list,
            masters=[g.role == "master" for g in gers],
            has_grid=[g.grid is not None for g in gers],
            p_rn_kw=np.array([e.p_rn_kw for e in edges], dtype=float),
            horizon=scenario.horizon,
            before_change=self.advance_to_now,
        )
        self.clocks = [Clock(g.clock_offset_ms, g.clock_drift_ppm) for g in gers]
        self.plans = Plans(self.fleet.e_b, scenario.horizon, np.array([c.rate for c in self.clocks]))
        flc_groups: dict[tuple[float, float], FlcTracking] = {}
        factory = protocol or (lambda i: SharingProtocol(scenario.timings))
        self.ger_agents: list[GerAgent] = []
        # The space supplies the neighbours (before the agents, whose protocols need them).
        self.neighbours: list[list[int]] = [
            sorted(int(c.coordinate) for c in self.grid[i].neighborhood) for i in range(n)
        ]
        for i, g in enumerate(gers):
            if g.tracking == "flc":
                key = (g.e_bd_kwh, g.p_cn_kw)
                if key not in flc_groups:
                    flc_groups[key] = FlcTracking(FuzzyTracker(g.e_bd_kwh, g.p_cn_kw))
                pol: TrackingPolicy = flc_groups[key]
            else:
                pol = policies[g.tracking]
            agent = GerAgent(self, i, g, self.ports.of_ger[i], pol, factory(i))
            self.ger_agents.append(agent)
        self.timings = {"mmpc": 0.0, "tracking": 0.0, "variation": 0.0, "messages": 0.0}
        for i in range(n):
            self.net.handlers[i] = self._handler(self.ger_agents[i].protocol)
        self._handlers = dict(self.net.handlers)  # (a round in bulk bypasses them: as made)
        self.net.priorities["plan"] = Priority.PLAN
        # Until a GER's first plan is in force, the ports it controls carry their
        # references (the medium-time dispatch).
        first_slots = np.arange(scenario.horizon)
        for a in self.ger_agents:
            self.ports.schedule(a.index, a.port_data(first_slots)[0])
        self.ports.apply_slots(self.plans.slot)
        self.p_b_plan = np.zeros(n)
        self.var_state = np.zeros(n)
        self.recorder = Recorder(columns)
        self.messages = MessageLog()
        self.net.log = self.messages
        #: Round (a) of the FCS in bulk where it gives the message path's results bit for
        #: bit (:mod:`ger_abm.engine.rounds`); False: every message on its own (the
        #: differential tests compare the two).
        self.bulk_rounds = True
        # round (a)'s deliveries scheduled and not made yet, in the order scheduled
        self._bundles: dict[PcBundle, None] = {}
        self._plain_protos: list[SharingProtocol] = []  # the agents' protocols, checked
        self._links_plain = False  # no link with a capacity (at the run's start)
        # What the interval being recorded holds of each agent's tracking, (16)-(18): row k
        # its tick k (the latest tick <= k it has reached by the interval's end).  The ticks
        # not recorded yet wait in _tracking_ticks as (agents, their ticks, values).
        self.tracking_in = {k: np.zeros(n) for k in ("delta_e_ref", "m_a", "np_c", "p_c",
                                                     "me_ref")}  # fmt: skip
        self._tracking_ticks: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = []
        # Compensation per edge (ports.transfer_kw: [from b into a, from a into b]): as
        # recorded at each row's boundary, and as kept when each controller's period ended
        # (_keep_compensation).
        self._row_comp: dict[int, np.ndarray] = {}
        self._kept_comp: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.edge_acc = np.zeros(m)
        self.ext_acc = np.zeros(n)
        self.edge_acc_ms = 0
        self.mmpc_calls = 0
        self.mmpc_failures: list[dict[str, Any]] = []
        # The slaves' side of the MMPC coordination (plans received, waiting, solved):
        # slave -> master -> period -> (when the plan's first slot began, its data).
        self._received: list[dict[int, dict[int, tuple[float, np.ndarray | None]]]] = [
            {} for _ in range(n)
        ]
        # slave -> (period, its MMPC instant, its energy then)
        self._waiting: dict[int, tuple[int, int, float]] = {}
        self._solved_period: dict[int, int] = {}
        self._follow: set[int] = set()
        self.plan_stats = {"sent": 0, "on_time": 0, "late": 0, "missing_used_previous": 0,
                           "missing_used_own_ref": 0}  # fmt: skip
        self.plan_log: list[dict[str, Any]] = []
        self._mmpc_tick = np.zeros(n, dtype=np.int64)  # each agent's latest 15-min tick
        self._tick_ms = np.full(n, -1, dtype=np.int64)  # and when it came
        self._plan_tick = np.zeros(n, dtype=np.int64)  # the tick its plan in force solved
        self._u_cycle: np.ndarray | None = None  # the U-layers' forecast over one cycle
        self._masters = [  # each agent's neighbouring masters
            [j for j in self.neighbours[i] if gers[j].role == "master"] for i in range(n)
        ]
        # each agent's ports to a master, in port order: (edge, master)
        self._master_ports = [
            [(e, m) for kind, e, _ in a.ports if kind == "edge"
             for m in (self.ports.other_end(e, a.index),) if gers[m].role == "master"]
            for a in self.ger_agents
        ]  # fmt: skip
        self.mmpc_superseded = 0  # solves that finished after a later one was in force
        self._flc_started = np.full(n, -1, dtype=np.int64)  # latest exchange begun
        self.flc_skipped = 0  # delayed exchange starts overtaken by a later one
        self.faults = FaultRuntime(self, scenario.faults, s_faults)
        #: (n,) which GERs are offline now (faults); the network drops what reaches them.
        self.offline = self.faults.offline
        self.net.offline = self.offline
        names = tuple(g.name for g in gers)
        band = scenario.device.trip_band_pct if scenario.device is not None else None
        self.invariants = Invariants(
            names, tuple(f"{names[a]}-{names[b]}" for a, b in self.edge_list),
            self.fleet.e_min, self.fleet.e_max, self.faults.log, band,
        )
        self._interval_t0 = 0
        self.solve_pool = self._solve_pool(solve_workers)
        # slave -> master -> (period, start, data) of the plan it sent last (for the pool)
        self._plans_sent: list[dict[int, tuple[int, float, np.ndarray]]] = [{} for _ in range(n)]

    def _handler(self, protocol: SharingProtocol) -> Callable[[Message], None]:
        """An agent's deliveries: plans to the MMPC coordination, the rest to its protocol;
        their wall time counts under ``timings["messages"]``."""
        on_message, on_plan, timings = protocol.on_message, self._on_plan, self.timings
        clock = time.perf_counter

        def handle(msg: Message) -> None:
            t0 = clock()
            if msg.kind == "plan":
                on_plan(msg)
            else:
                on_message(msg)
            timings["messages"] += clock() - t0

        return handle

    @property
    def transfers(self) -> np.ndarray:
        """(n, n) kW, ``[i, j]`` compensation from j to i carried out this period (built when
        asked, for tests and small networks; the run keeps it per edge,
        ``ports.transfer_kw``)."""
        return self.ports.transfers

    @property
    def adjacency(self) -> FloatArray:
        """(n, n) the graph's adjacency matrix, built when asked (for comparing with the
        centralised FCS; the run never builds it)."""
        return np.asarray(nx.to_numpy_array(self.graph, nodelist=range(self.n_agents), dtype=float))

    def ports_of(self, i: int) -> list[Port]:
        """The R-ports of GER i: ("edge", k, sign into i) per incident edge, then its grid port."""
        return self.ports.of_ger[i]

    def headroom_matrix(self, port_comp: np.ndarray) -> FloatArray:
        """See :meth:`~ger_abm.engine.ports.Ports.headroom_matrix`."""
        return self.ports.headroom_matrix(port_comp)

    # ------------------------------------------------------------------ processes

    def _variation(self) -> Generator[Any, Any, None]:
        sc = self.scenario
        n_s = TRACKING_PERIOD_MS // sc.sample_ms
        sig = np.array([g.sigma_kw for g in sc.gers])
        tau = np.array([g.tau_s for g in sc.gers]) * 1000.0
        a = np.where(tau > 0, np.exp(-sc.sample_ms / np.maximum(tau, 1e-300)), 0.0)
        gain = sig * np.sqrt(1.0 - a**2)
        sources = [(i, g.dp_source) for i, g in enumerate(sc.gers) if g.dp_source is not None]
        stream = DpStream(self.var_rngs, n_s, sc.duration_ms // TRACKING_PERIOD_MS, sig, gain, a)
        handed = False  # the solve worker computes the blocks ahead (the same values)
        first = True
        while True:
            t0 = time.perf_counter()
            now = self.kernel.now_ms
            self.advance_to_now()
            if not first:
                self._close_period()
            pool = self.solve_pool
            if not handed and pool is not None and stream.can_hand_over and pool.ready:
                handed = pool.dp_start(stream)
                if handed:
                    self._hand_links_over(pool)
            got = pool.dp_block(stream.index) if handed and pool is not None else None
            if got is None:  # (also where the worker is gone: the stream draws past its blocks)
                block = stream.next()
            else:
                block = got
                stream.took(block)
            assert stream.state is not None
            self.var_state = stream.state
            for i, source in sources:  # profiles from files (io.profiles): their dP
                seq: Any = self.var_rngs[i].bit_generator.seed_seq
                block[:, i] += source(seq, now // sc.sample_ms, n_s)
            first = False
            self.invariants.finite("dP (the real-time variation)", block, now)
            self.fleet.new_block(now, block)
            if now % MMPC_PERIOD_MS == 0:
                self.fleet.p_u_plan = self._u_layer_forecast(now)
            self.timings["variation"] += time.perf_counter() - t0
            yield self.kernel.timeout(TRACKING_PERIOD_MS, Priority.MEASURE)

    def _hand_links_over(self, pool: SolvePool) -> None:
        """Let the solve worker draw the links' per-message draws ahead (their jitters and
        loss draws, :mod:`ger_abm.fates`: the same values), each link's as it asks for
        them (:meth:`Link.hand_over`); a link with a Gilbert-Elliott chain draws its own."""
        unique = list({id(link): link for link in (self.net.link(a, b) for a, b in self.edge_list)
                       }.values())  # fmt: skip
        shared = collections.Counter(id(link.rng) for link in unique)
        links: list[Link] = []
        draws = []
        for link in unique:  # (a generator two links share stays theirs: its order is the run's)
            if shared[id(link.rng)] == 1:
                rng = link.hand_over(len(links), pool.fates_want, pool.fates_wait)
                if rng is not None:
                    links.append(link)
                    draws.append((rng, link.spec.jitter, link.spec.jitter_ms))
        if links and not pool.fates_start(draws, AHEAD_MORE,
                                          lambda i, state, jits, us: links[i].more(state, jits,
                                                                                   us)):  # fmt: skip
            for link in links:
                link.draw_own()

    def _tracking_step(self, agents: np.ndarray, ks: np.ndarray) -> None:
        t0 = time.perf_counter()
        self.run_tracking(agents, ks)
        self.timings["tracking"] += time.perf_counter() - t0

    def _intervals(self) -> Generator[Any, Any, None]:
        """Every 3 min of true time: an interval's record opens (after the dispatch)."""
        delay = 0
        while True:
            yield self.kernel.timeout(delay, Priority.INTERVAL)
            self.recorder.begin(self)
            delay = TRACKING_PERIOD_MS

    # ------------------------------------------------------------------ MMPC

    def _u_layer_forecast(self, now: int) -> FloatArray:
        """(n,) kW, every U-layer's forecast power (5) in the 15-min slot that starts now:
        the scenario's profiles in true time (the environment, not a decision).  The
        profiles are cyclic, so one cycle of every GER's is computed once."""
        slot = now // MMPC_PERIOD_MS
        if self._u_cycle is None:
            sizes = [np.size(a.spec.p_u_var_kw) for a in self.ger_agents]
            sizes += [np.size(e.p_ref_kw) for e in self.scenario.edges]
            sizes += [np.size(g.grid.p_ref_kw) for g in self.scenario.gers if g.grid is not None]
            cycle = math.lcm(*sizes)
            slots = np.arange(cycle) if cycle <= 10_000 else np.array([slot])
            table = np.zeros((self.n_agents, slots.size))
            for a in self.ger_agents:
                table[a.index] = u_layer_power(_cyc(a.spec.p_u_var_kw, slots), a.port_data(slots)[0])
            if cycle > 10_000:  # an unusual mix of profile lengths: one slot at a time
                return np.asarray(table[:, 0])
            self._u_cycle = table
        return np.asarray(self._u_cycle[:, slot % self._u_cycle.shape[1]])

    def _solve_pool(self, workers: int | None) -> SolvePool | None:
        """The solve worker where ``workers`` asks for one or (None) it pays: started when
        the run starts (its imports take a second, beside the first tick), stopped at its
        end (a model never run starts no process)."""
        sc = self.scenario
        closed = sc.mmpc_method == "exact" and sc.mmpc_options.get("closed_form", True)
        if workers is None:
            try:
                cpus = len(os.sched_getaffinity(0))
            except AttributeError:  # not Linux
                cpus = os.cpu_count() or 1
            workers = int(bool(closed) and self.n_agents >= AUTO_WORKER_GERS and cpus >= 2
                          and os.name == "posix")  # fmt: skip
        if workers and not closed:
            log.warning("solve_workers = 1: the solve worker runs the exact method's closed "
                        "forms only (mmpc_method = %r, closed_form = %r): no worker",
                        sc.mmpc_method, sc.mmpc_options.get("closed_form", True))  # fmt: skip
        if not workers or not closed:
            return None
        pool = SolvePool(float(sc.mmpc_options.get("gap_rel", 1e-4)),  # type: ignore[arg-type]
                         float(sc.mmpc_options.get("gap_abs", 1e-3)))  # type: ignore[arg-type]  # fmt: skip
        return pool

    def _speculate(self, agents: list[int], t0: int, e_read: np.ndarray,
                   ks: dict[int, int]) -> None:  # fmt: skip
        """Hand the problems ``agents`` will pose at their tick (``ks``) to the solve
        worker: a master's and a master-less slave's are known now (the slaves' in the
        index order they solve in).  Each goes as its :meth:`GerAgent.problem_key` (the
        worker holds the agent's :attr:`GerAgent.source` and builds the problem itself:
        the engine builds only the problems it solves); the worker solves them in this
        order, and the engine, while it waits, from the list's back (:mod:`.solve_pool`)."""
        pool = self.solve_pool
        assert pool is not None
        horizon = np.arange(self.scenario.horizon)
        agents_of = self.ger_agents
        items = []
        for i in agents:
            a = agents_of[i]
            k = ks[i]
            items.append((i, (k, t0), (a.source, a.problem_key(k + horizon, float(e_read[i]),
                                                                {}))))  # fmt: skip
        pool.submit(items)

    def _speculate_slaves(self, slaves: list[int]) -> None:
        """Hand the worker the problems of ``slaves`` (waiting, with masters) whose every
        master has sent its plan for the period they wait for: the problem each will pose
        if those plans arrive in time (if not, it poses another, and solves it itself)."""
        pool = self.solve_pool
        assert pool is not None
        items = []
        horizon = np.arange(self.scenario.horizon)
        for j in slaves:
            waiting = self._waiting.get(j)
            if waiting is None:
                continue
            k, t0, e_init = waiting
            given: dict[int, np.ndarray] = {}
            for e, m in self._master_ports[j]:
                held = self._received[j].get(m, {}).get(k)
                if held is None:
                    sent = self._plans_sent[j].get(m)
                    if sent is None or sent[0] != k:
                        break
                    held = sent[1:]
                start, data = held
                assert data is not None
                given[e] = _plan_for(t0, start, data)
            else:
                a = self.ger_agents[j]
                items.append((j, (k, t0), (a.source, a.problem_key(k + horizon, e_init, given))))
        pool.submit(items)

    def _mmpc_step(self, agents: np.ndarray, ks: np.ndarray) -> None:
        """The agents' 15-min ticks: every plan in force runs on to its next slot; every
        ``mmpc_period_ms`` masters solve and send their plans, slaves wait for them."""
        t0 = time.perf_counter()
        self.advance_to_now()
        self._mmpc_tick[agents] = ks
        self._tick_ms[agents] = self.kernel.now_ms
        self.plans.next_slot(agents[ks > 0])  # the first tick starts the first slot
        every = self.scenario.mmpc_period_ms // MMPC_PERIOD_MS
        solving = ks % every == 0
        if self.faults.specs:  # offline GERs do not decide; a rejoined one re-plans
            solving |= self.faults.replan_next[agents]
            self.faults.replan_next[agents] = False
            for i in agents[solving & self.offline[agents]]:
                self.faults.count(int(i), "solves_skipped")
            solving &= ~self.offline[agents]
        if solving.any():
            self.run_mmpc(agents[solving], ks[solving])
        self.apply_slots()
        self.timings["mmpc"] += time.perf_counter() - t0

    def run_mmpc(self, agents: np.ndarray | None = None, ks: np.ndarray | None = None) -> None:
        """The dispatch (2)-(15) of ``agents`` (default all) at their MMPC tick ``ks``:
        masters solve and, once their plan is in force (after its compute time), send each
        neighbouring slave a ``plan`` message with the power it puts into it per slot;
        slaves solve when they have the plans of all their masters for this period, or at
        the deadline ``timing.plan_deadline_ms`` (:meth:`_follow_step`).  A plan of a later
        period than the one a slave waits for (its master's next, which can arrive before a
        long deadline when this period's was lost) waits for that period: a period is
        solved with its own plan, an earlier one shifted, or the slave's own P_ref, never
        with a plan for slots that start later.

        A solve that does not succeed is not carried out: the agent keeps its plan in force
        (shifted to now, as its slots run on), or with none yet the nominal plan (ports at
        their references); the failure is logged and counted.
        """
        now = self.kernel.now_ms
        if agents is None:
            agents = np.arange(self.n_agents)
        if ks is None:
            ks = np.full(agents.size, now // MMPC_PERIOD_MS)
        self.advance_to_now()
        e_read = self.faults.measured(self.fleet.e_b)  # what the sensors read
        pool = self.solve_pool
        if pool is not None and pool.available:
            tick = {int(i): int(k) for i, k in zip(agents, ks, strict=True)}
            role = {i: self.ger_agents[i].role for i in tick}
            self._speculate([i for i in tick if role[i] == "master"]
                            + sorted(i for i in tick if role[i] == "slave" and not self._masters[i]),
                            now, e_read, tick)  # fmt: skip
        masters = [(int(i), int(k)) for i, k in zip(agents, ks, strict=True)
                   if self.ger_agents[i].role == "master"]  # fmt: skip
        if pool is not None:
            pool.expect([i for i, _ in masters])  # (what it solves while it waits, first)
        for i, k in masters:
            self._decide(self.ger_agents[i], k, now, float(e_read[i]), {})
        if pool is not None:
            pool.expect(())
        deadline = self.scenario.timing.plan_deadline_ms
        slaves = []
        for i, k in zip(agents, ks, strict=True):
            if self.ger_agents[i].role == "slave":
                self._waiting[int(i)] = (int(k), now, float(e_read[i]))
                self.kernel.call_at(now + deadline, Priority.FOLLOW,
                                    functools.partial(self._plan_deadline, int(i), int(k)))  # fmt: skip
                slaves.append(int(i))
        if pool is not None and pool.available:
            self._speculate_slaves([i for i in slaves if self._masters[i]])
        for i in slaves:
            self._check_plans(i)

    def _decide(self, agent: GerAgent, k: int, t0: int, e_init: float,
                given: dict[int, np.ndarray]) -> None:  # fmt: skip
        """Solve the agent's problem at its 15-min tick ``k`` (at ``t0``), from the energy
        ``e_init`` it measured then; the plan is in force after the compute time.

        Slots are counted on the agent's own clock: tick k plans slots k, k + 1, ... (a
        fast clock's tick k falls just before true time's slot k begins, a slow one's just
        after), and the GA's warm start rolls by the ticks since the plan in force."""
        sc = self.scenario
        slots = k + np.arange(sc.horizon)
        # The GA's seed, a child of the GER's own stream per solve (the exact solve has no
        # use for one: spawning costs ~20 us, 2 s of a 1,000-GER day).
        seed = (int(self.mmpc_seeds[agent.index].spawn(1)[0].generate_state(1)[0])
                if sc.mmpc_method == "ga" else 0)  # fmt: skip
        since = max(k - int(self._plan_tick[agent.index]), 0)
        fault = self.faults.solver_fault(agent.index) if self.faults.specs else None
        compute = sc.timing.mmpc_compute.draw(self.mmpc_compute_rngs[agent.index])
        problem: MmpcProblem | None = None  # built where the engine solves it itself
        if fault is None:
            pool = self.solve_pool
            got = None
            if pool is not None:
                got = pool.take(agent.index, (k, t0), agent.problem_key(slots, e_init, given))
            if isinstance(got, MmpcResult):  # the worker's: the same bits as the engine's
                res = got
                if not res.success:  # (what _conclude's nominal plan would be built from)
                    problem = agent.mmpc_problem(slots, e_init, given)
            else:
                problem = agent.mmpc_problem(slots, e_init, given)
                res = agent.solve(problem, sc.mmpc_method, sc.mmpc_options, seed, since)
            self.invariants.finite_parts("the MMPC plan (P_R, P_B)", (res.p_r, res.p_b),
                                         self.kernel.now_ms, ger=agent.index)  # fmt: skip
        else:  # the solver fails, or runs into its time budget and is abandoned
            problem = agent.mmpc_problem(slots, e_init, given)
            f = self.faults.specs[fault]
            why = (f"solver fault {fault}: no solution within its time budget of "
                   f"{f.budget_ms} ms" if f.mode == "timeout" else f"solver fault {fault}: failed")
            if f.mode == "timeout":
                compute = f.budget_ms
            res = dataclasses.replace(nominal_plan(problem, why), success=False, message=why)
        self.mmpc_calls += 1
        if compute == 0:
            self._conclude(agent, k, res, problem, e_init, t0, fault)
            return

        def later() -> None:
            if self.offline[agent.index]:  # it went offline meanwhile: nothing comes of it
                return
            self.advance_to_now()
            self._conclude(agent, k, res, problem, e_init, t0, fault)
            self.apply_slots()

        self.kernel.call_at(self.kernel.now_ms + compute, Priority.MMPC, later)

    def _conclude(self, agent: GerAgent, k: int, res: MmpcResult, problem: MmpcProblem | None,
                  e_init: float, t0: int, fault: int | None = None) -> None:  # fmt: skip
        """The solve's outcome takes effect: its plan, or the plan kept after a failure;
        a master sends its slaves the plan in force.  ``problem``: the problem solved from
        the energy ``e_init`` (None where the solve pool's result was taken, the worker's
        or solved ahead, and it succeeded)."""
        i, now = agent.index, self.kernel.now_ms
        if agent.plan is not None and t0 < self.plans.t0_ms[i]:
            # A slower solve of an earlier period (compute times with jitter): superseded.
            self.mmpc_superseded += 1
            return
        if res.success:
            self._put_in_force(agent, res, t0, e_init, k)
        elif agent.plan is not None:
            slot = int(self.plans.slot[i])
            self._log_failure(i, now, res.message,
                              f"the plan of t = {int(self.plans.t0_ms[i])} ms, shifted by "
                              f"{slot} slot{'' if slot == 1 else 's'}", fault)  # fmt: skip
        else:
            assert problem is not None
            self._log_failure(i, now, res.message, "the nominal plan (ports at P_ref)", fault)
            self._put_in_force(agent, nominal_plan(problem, f"after: {res.message}"), t0,
                               e_init, k)  # fmt: skip
        if agent.role == "master":
            self._send_plans(agent, k)

    def _send_plans(self, master: GerAgent, k: int) -> None:
        """A ``plan`` message to each neighbouring slave: the power the plan in force puts
        into it from the current slot on (last slot held), and when that slot began."""
        i = master.index
        slot = int(self.plans.slot[i])
        p_r = master.p_r_from(slot)
        start = float(self.plans.t0_ms[i] + slot * MMPC_PERIOD_MS)
        now = self.kernel.now_ms
        pool = self.solve_pool
        waiting = []
        for row, (kind, e, _sign) in enumerate(master.ports):
            if kind != "edge":
                continue
            j = self.ports.other_end(e, i)
            if self.ger_agents[j].role == "slave":
                self.plan_stats["sent"] += 1
                data = -p_r[row]
                self.net.send(Message("plan", i, j, now, k, start, data=data))
                if pool is not None:
                    self._plans_sent[j][i] = (k, start, data)
                    if j in self._waiting:
                        waiting.append(j)
        if waiting and pool is not None and pool.available:
            self._speculate_slaves(waiting)

    def _on_plan(self, msg: Message) -> None:
        """A master's plan reaches a slave."""
        i = msg.dst
        self._received[i].setdefault(msg.src, {})[msg.period] = (msg.value, msg.data)
        waiting = self._waiting.get(i)
        if waiting is not None and msg.period == waiting[0]:
            self._check_plans(i)
        elif msg.period <= self._solved_period.get(i, -1):
            self.plan_stats["late"] += 1

    def _check_plans(self, i: int) -> None:
        """The slave solves once it has every master's plan for the period it waits for."""
        k = self._waiting[i][0]
        got = self._received[i]
        if all(k in got.get(m, ()) for m in self._masters[i]):
            self._ready(i)

    def _plan_deadline(self, i: int, k: int) -> None:
        waiting = self._waiting.get(i)
        if waiting is not None and waiting[0] == k:
            self._ready(i)

    def _ready(self, i: int) -> None:
        """The slave solves at this instant, in one batch with the others ready now."""
        if not self._follow:
            self.kernel.call_at(self.kernel.now_ms, Priority.FOLLOW, self._follow_step)
        self._follow.add(i)

    def _follow_step(self) -> None:
        """The slaves ready now solve, in index order: each master's port carries the plan
        received for this period, else the latest received for an earlier period shifted
        to now, else the slave's own P_ref; which one is counted (and logged where not this
        period's).  Plans of later periods are kept for them; older ones are dropped."""
        t_wall = time.perf_counter()
        self.advance_to_now()
        now = self.kernel.now_ms
        batch, self._follow = sorted(self._follow), set()
        pool = self.solve_pool
        if pool is not None:
            pool.expect([i for i in batch if i in self._waiting])  # (as in run_mmpc)
        for i in batch:
            if i not in self._waiting:  # it went offline (a fault) since it was ready
                continue
            k, t0, e_init = self._waiting.pop(i)
            self._solved_period[i] = k
            agent = self.ger_agents[i]
            given: dict[int, np.ndarray] = {}
            for e, m in self._master_ports[i]:
                held = self._received[i].get(m, {})
                period = max((p for p in held if p <= k), default=None)
                if period is None:
                    self._plan_used(i, m, now, "own P_ref")
                    continue
                for p in [p for p in held if p < period]:
                    del held[p]
                start, data = held[period]
                assert data is not None
                given[e] = _plan_for(t0, start, data)
                self._plan_used(i, m, now, "plan" if period == k else "previous, shifted")
            self._decide(agent, k, t0, e_init, given)
        if pool is not None:
            pool.expect(())
        self.apply_slots()
        self.timings["mmpc"] += time.perf_counter() - t_wall

    def _plan_used(self, slave: int, master: int, now: int, used: str) -> None:
        self.plan_stats[{"plan": "on_time", "previous, shifted": "missing_used_previous",
                         "own P_ref": "missing_used_own_ref"}[used]] += 1  # fmt: skip
        if used != "plan":
            names = self.scenario.gers
            self.plan_log.append({"ger": names[slave].name, "master": names[master].name,
                                  "t_ms": now, "used": used})  # fmt: skip
            log.info("%s at t = %d ms: no plan of %s for this period; used %s",
                     names[slave].name, now, names[master].name, used)  # fmt: skip

    def _log_failure(self, i: int, now: int, message: str, kept: str,
                     fault: int | None = None) -> None:  # fmt: skip
        """A solve that did not succeed (``fault``: the solver fault that made it fail)."""
        name = self.scenario.gers[i].name
        entry: dict[str, Any] = {"ger": name, "t_ms": now, "message": message, "kept": kept}
        if fault is not None:
            entry["fault"] = fault
            self.faults.log("response", f"{name}: MMPC did not succeed ({message}); carrying "
                            f"out {kept}", ger=i, fault=fault)  # fmt: skip
        self.mmpc_failures.append(entry)
        log.warning("MMPC of %s at t = %d ms did not succeed (%s); carrying out %s",
                    name, now, message, kept)  # fmt: skip

    def _put_in_force(self, agent: GerAgent, res: MmpcResult, t0: int, e_init: float,
                      k: int | None = None) -> None:  # fmt: skip
        """Make ``res`` the agent's plan: solved at its 15-min tick ``k`` (default: the
        latest) for slots from ``t0`` and the energy ``e_init`` then, in force from now (in
        the slot its ticks have reached since): its slots, port schedules, references."""
        i = agent.index
        agent.plan = res
        self._plan_tick[i] = self._mmpc_tick[i] if k is None else k
        slot = 0 if k is None else int(self._mmpc_tick[i]) - k
        self.plans.adopt(i, res, t0, e_init, slot)
        self.ports.schedule(i, res.p_r)

    def apply_slots(self) -> None:
        """Carry out the slot of every plan in force now: port schedules, grid ports and
        the P_B that (18) clips against."""
        k = self.plans.slot
        rows = np.arange(self.n_agents)
        self.ports.apply_slots(k)
        self.p_b_plan = self.plans.p_b[rows, k]
        self._check_ports()

    def _check_ports(self) -> None:
        """Every edge within its capacity, and a grid port within a fault's limit, now."""
        fleet, ports = self.fleet, self.ports
        self.invariants.edges(fleet.port_sched + fleet.port_comp, ports.cap, self.kernel.now_ms,
                              fleet.ext if ports.limited else None, ports.ext_cap)  # fmt: skip

    # ------------------------------------------------------------------ tracking

    def run_tracking(self, agents: np.ndarray | None = None, ks: np.ndarray | None = None) -> None:
        """(16)-(18) for ``agents`` (default all) at their tracking tick ``ks``, one numpy
        call per policy, then each agent's FCS exchange ``ks`` starts."""
        now = self.kernel.now_ms
        if agents is None:
            agents = np.arange(self.n_agents)
        if ks is None:
            ks = np.full(agents.size, now // TRACKING_PERIOD_MS)
        self.advance_to_now()
        self._keep_compensation(agents, ks)
        self.ports.start_exchange_period(agents)
        # Only the agents that tick now: work proportional to them, not to the fleet.
        me_ref = self.plans.points_now(now, rows=agents)
        e_read = self.faults.measured(self.fleet.e_b, rows=agents)  # what the sensors read
        if self.faults._measuring:
            self.faults.note_misread(agents, self.fleet.e_b[agents], e_read)
        de = delta_e_ref(me_ref, e_read)  # (16)
        m_a = self.plans.m_a(now, rows=agents)  # (17)
        np_c, p_c = np.empty(agents.size), np.empty(agents.size)
        for at in self._policy_groups(agents):
            idx = agents[at]
            pol = self.ger_agents[int(idx[0])].tracking
            out_np, out_p = pol(TrackingInputs(idx, de[at], m_a[at], self.p_b_plan[idx],
                                               self.fleet.p_bn[idx]))  # fmt: skip
            np_c[at], p_c[at] = out_np, out_p
        self.invariants.finite("P_c (the FLC's output)", p_c, now, rows=agents)
        self.invariants.finite("NP_c (the FLC's output)", np_c, now, rows=agents)
        off = self.offline[agents]
        if off.any():  # offline GERs do not decide: they ask for and offer nothing
            np_c[off] = 0.0
            p_c[off] = 0.0
            for i in agents[off]:
                self.faults.count(int(i), "tracking_ticks_skipped")
        self._tracking_ticks.append((agents, ks, {"delta_e_ref": de, "m_a": m_a, "np_c": np_c,
                                                  "p_c": p_c, "me_ref": me_ref}))  # fmt: skip
        compute = self.scenario.timing.flc_compute
        # A compute time without jitter draws nothing: the same for every agent.
        fixed = type(compute) is Delay and (compute.jitter == "none" or compute.jitter_ms == 0)
        c_all = compute.draw(self.flc_compute_rngs[0]) if fixed and agents.size else None
        if c_all == 0 and self._bulk_round(agents, ks, off):
            self._start_round(agents, ks, p_c)
            return
        start, rngs = self._start_exchange, self.flc_compute_rngs
        for i, k, p, o in zip(agents.tolist(), ks.tolist(), p_c.tolist(), off.tolist(),
                              strict=True):  # fmt: skip
            if o:
                continue
            c = compute.draw(rngs[i]) if c_all is None else c_all
            if c == 0:
                start(int(i), int(k), p)
            else:  # the exchange starts once the FLC's result is there
                self.kernel.call_at(now + c, Priority.TRACKING,
                                    functools.partial(start, int(i), int(k), p))  # fmt: skip

    def _policy_groups(self, agents: np.ndarray) -> list[np.ndarray]:
        """The positions in ``agents`` of each tracking policy's agents, the policies in
        the order of their first agent (one group when all share one policy)."""
        pols = [self.ger_agents[i].tracking for i in agents.tolist()]
        if not pols:
            return []
        first = pols[0]
        if all(p is first for p in pols):
            return [np.arange(len(pols))]
        groups: dict[int, list[int]] = {}
        for pos, pol in enumerate(pols):
            groups.setdefault(id(pol), []).append(pos)
        return [np.array(members) for members in groups.values()]

    def _keep_compensation(self, agents: np.ndarray, ks: np.ndarray) -> None:
        """Before the ports that ``agents`` control end their period (tick ``ks``): the
        compensation they carried in period ``ks - 1`` goes to that interval's row.  The
        row took the compensation in force at its boundary; where a controller's period
        ends after it (a clock offset, an exchange still running at the boundary), the
        row is completed now, so that every row holds its own exchanges' compensation.
        With synchronised clocks the periods end at the boundaries: nothing changes."""
        ports = self.ports
        tick = np.full(self.n_agents, -1)
        tick[agents] = ks
        row_of = tick[ports.controller] - 1  # per edge: the row its period now ends
        ending = row_of >= 0
        if not ending.any():
            return
        m = len(self.edge_list)
        for row in np.unique(row_of[ending]):
            sel = ending & (row_of == row)
            vals, mask = self._kept_comp.setdefault(int(row), (np.zeros((2, m)), np.zeros(m, bool)))
            vals[:, sel] = ports.transfer_kw[:, sel]
            mask |= sel
            if row < len(self.recorder.rows):  # recorded at its boundary: complete it
                self._complete_row(int(row))

    def _complete_row(self, row: int) -> None:
        """Row ``row``'s compensation: each edge as kept at its period's end, where that
        came, the others as in force at the row's boundary."""
        base, kept = self._row_comp.get(row), self._kept_comp.get(row)
        if base is None or kept is None:
            return
        vals, mask = kept
        if np.array_equal(base[:, mask], vals[:, mask]):
            return  # as recorded (synchronised clocks: always): nothing to complete
        base[:, mask] = vals[:, mask]
        self.recorder.rows[row]["mp_c_kw"] = edge_compensation_balance(
            self.ports.edge_array, base, self.n_agents
        )

    def _bulk_round(self, agents: np.ndarray, ks: np.ndarray, off: np.ndarray) -> bool:
        """Whether round (a) of the exchanges starting now may go in bulk
        (:mod:`ger_abm.engine.rounds`): every agent starts the same exchange now, with the
        paper's protocol itself (not a subclass, nothing of it replaced on the object, no
        message kept from before), delivered by the handlers the model made, no faults, no
        link with a capacity, no observer, the model's own message log."""
        net = self.net
        if not self.bulk_rounds or agents.size != self.n_agents or off.any():
            return False
        if self.faults.specs or net.observers or not isinstance(net.log, MessageLog | None):
            return False
        if agents.size and (ks != ks[0]).any():
            return False
        if not self._links_plain or net.handlers != self._handlers:
            return False
        protos = [a.protocol for a in self.ger_agents]
        if protos != self._plain_protos:  # (checked once per protocol object)
            for p in protos:
                if type(p) is not SharingProtocol or (vars(p).keys() & _OVERRIDES
                                                      if hasattr(p, "__dict__") else False):
                    return False
            self._plain_protos = protos
        return not any(p._early for p in protos)

    def _start_round(self, agents: np.ndarray, ks: np.ndarray, p_c: np.ndarray) -> None:
        """:meth:`_start_exchange` of every agent, in index order, their round (a) sent in
        bulk (:class:`~ger_abm.engine.rounds.PcRound`)."""
        started = self._flc_started
        k = int(ks[0]) if ks.size else 0
        protos = self._plain_protos  # (every agent's, as _bulk_round checked them)
        now, clocks = self.kernel.now_ms, self.clocks
        cutoff = [min(now + min(p.timings.offer_deadline_ms, p.timings.accept_deadline_ms),
                      clocks[i].tick_ms(k + 1, TRACKING_PERIOD_MS))
                  for i, p in enumerate(protos)]  # fmt: skip
        rnd = PcRound(self.net, protos, cutoff, k, 0, self.timings, self._bundles)
        for i, p in zip(agents.tolist(), p_c.tolist(), strict=True):
            if k <= started[i]:  # (as _start_exchange)
                self.flc_skipped += 1
                continue
            started[i] = k
            proto = protos[i]
            proto._open(k, p, 0)
            rnd.send(i, proto.neighbours, p)
            proto._arm()
        rnd.flush()

    def _start_exchange(self, i: int, k: int, p_c: float) -> None:
        """Agent i's FCS exchange k begins, unless a later one already has (a compute time
        with jitter can overtake): then it is skipped and counted."""
        if k <= self._flc_started[i]:
            self.flc_skipped += 1
            return
        if self.offline[i]:  # it went offline during the FLC's compute time
            return
        self._flc_started[i] = k
        self.ger_agents[i].protocol.start(k, p_c)

    def _close_period(self) -> None:
        """Record the interval that ends now (before the MMPC may replace the plans)."""
        if not self.recorder.is_open:
            return
        row = len(self.recorder.rows)
        self._tracking_row(row)
        # The compensation in force now, per edge, which later period ends may complete.
        self._row_comp[row] = self.ports.transfer_kw.copy()
        self._row_comp.pop(row - 8, None)  # a period ends within one interval (or a few)
        self._kept_comp.pop(row - 8, None)
        p_b, dp = self.fleet.take_averages()
        span = max(self.edge_acc_ms, 1)
        means = {"p_b": p_b, "dp": dp, "edge": self.edge_acc / span, "ext": self.ext_acc / span}
        self._check_interval(means)
        self.recorder.end(self, means)
        if row in self._kept_comp:  # periods that ended before the boundary (fast clocks)
            self._complete_row(row)
        self.edge_acc = np.zeros(len(self.edge_list))
        self.ext_acc = np.zeros(self.n_agents)
        self.edge_acc_ms = 0

    def _check_interval(self, means: dict[str, np.ndarray]) -> None:
        """The invariants at an interval's end (:mod:`~ger_abm.engine.invariants`)."""
        now, inv, fleet = self.kernel.now_ms, self.invariants, self.fleet
        inv.finite("E_B", fleet.e_b, now)
        inv.finite("mean P_B", means["p_b"], now)
        inv.finite("mean grid-port power", means["ext"], now)
        inv.finite("mean edge power", means["edge"], now, per="edge")
        self._check_ports()
        inv.interval(now, self._interval_t0, fleet.e_b, fleet.ledger, fleet.bus_stored_kwh(),
                     fleet.p_bn)  # fmt: skip
        if isinstance(fleet, DeviceLevelFleet):
            inv.u_bus(now, fleet.u_lo_v, fleet.u_hi_v, fleet.u_t_ms, fleet.device.p.u_bus_v)
        self._interval_t0 = now

    def stop_deciding(self, i: int) -> None:
        """GER i goes offline (a fault): a plan it waits for no longer makes it solve."""
        self._waiting.pop(i, None)
        self._follow.discard(i)

    def rejoin(self, i: int) -> str:
        """GER i is back online: it re-plans now from its measured energy (a slave with
        the latest plans it holds), unless its 15-min tick was at this instant (it solved,
        or waits for its masters' plans, then); returns which."""
        if self.offline[i]:  # offline again at this instant
            return "offline again"
        now = self.kernel.now_ms
        if self._tick_ms[i] == now:
            return "re-planned at its tick"
        agent = self.ger_agents[i]
        k = int(self._mmpc_tick[i])
        e = float(self.faults.measured(self.fleet.e_b)[i])
        self.advance_to_now()
        if agent.role == "master":
            self._decide(agent, k, now, e, {})
            self.apply_slots()
            return "re-planned at once"
        self._waiting[i] = (k, now, e)
        self._ready(i)
        return "re-planned at once with the latest plans it holds"

    def _tracking_row(self, row: int) -> None:
        """The tracking columns of interval ``row``, by tick index, not true time: each
        agent's values of its tick ``row``.  A fast clock's next tick falls just before the
        interval ends and waits for the next row; a slow clock that has not reached tick
        ``row`` yet (days in, at hundreds of ppm) keeps its latest tick."""
        ti, keep = self.tracking_in, []
        for agents, ks, values in self._tracking_ticks:
            due = ks <= row
            if due.all():
                for key, v in values.items():
                    ti[key][agents] = v
            elif due.any():
                for key, v in values.items():
                    ti[key][agents[due]] = v[due]
                keep.append((agents[~due], ks[~due], {k: v[~due] for k, v in values.items()}))
            else:
                keep.append((agents, ks, values))
        self._tracking_ticks = keep

    # ------------------------------------------------------------------ integration

    def advance_to_now(self) -> None:
        """Integrate the fleet (and the edge-power record) up to now."""
        self._advance_to(self.kernel.now_ms)

    def _advance_to(self, t_ms: int) -> None:
        span = t_ms - self.fleet.t_last
        if span > 0:
            self.edge_acc += span * (self.fleet.port_sched + self.fleet.port_comp)
            self.ext_acc += span * self.fleet.ext
            self.edge_acc_ms += span
        self.fleet.advance(t_ms)

    # ------------------------------------------------------------------ run

    def run(
        self,
        until_ms: int | None = None,
        progress: Callable[[int, int], None] | None = None,
        progress_every_ms: int = MMPC_PERIOD_MS,
        should_stop: Callable[[], bool] | None = None,
    ) -> SimulationResult:
        """Run the scenario (or up to ``until_ms``) and collect the results.

        Args:
            until_ms: stop time, a multiple of 3 min (default: the scenario's duration).
            progress: called as ``progress(now_ms, until_ms)`` every ``progress_every_ms``
                of simulated time.
            should_stop: asked at every 3-min boundary; when it returns True the run stops
                there and the result, marked ``partial``, holds the intervals completed
                (e.g. a flag set by a signal handler).
        """
        until = self.scenario.duration_ms if until_ms is None else int(until_ms)
        if until <= 0 or until % TRACKING_PERIOD_MS:
            raise ValueError(
                f"until_ms = {until} must be a positive multiple of {TRACKING_PERIOD_MS}"
            )
        wall0 = time.perf_counter()
        self.faults.schedule()
        self.kernel.process(self._variation())
        self.kernel.process(
            Ticker(self.kernel, self.clocks, MMPC_PERIOD_MS, Priority.MMPC, self._mmpc_step)
            .process()
        )  # fmt: skip
        self.kernel.process(self._intervals())
        self.kernel.process(
            Ticker(self.kernel, self.clocks, TRACKING_PERIOD_MS, Priority.TRACKING,
                   self._tracking_step).process()
        )  # fmt: skip
        if progress is not None:

            def tick() -> Generator[Any, Any, None]:
                while True:
                    progress(self.kernel.now_ms, until)
                    yield self.kernel.timeout(progress_every_ms, Priority.RECORD)

            self.kernel.process(tick())
        end = 0
        self._links_plain = all(link.spec.bandwidth_kbps is None
                                for link in self.net.links.values())  # fmt: skip
        collector = QuietCollector()  # the model frozen, passes rare (ger_abm/_gc.py)
        try:
            collector.enter()
            if self.solve_pool is not None:
                self.solve_pool.start()  # (a no-op if started already)
            while end < until:  # in 3-min steps, so that a stop lands on an interval's end
                end = min(end + TRACKING_PERIOD_MS, until)
                self.kernel.run(end)
                young_pass()  # a cycle made in this interval is collected at its end
                if should_stop is not None and end < until and should_stop():
                    break
        finally:
            collector.restore()
            if self.solve_pool is not None:  # its process ends with the run
                self.solve_pool.close()
                self.timings["mmpc worker (cpu, beside the run)"] = self.solve_pool.stats[
                    "worker_cpu_s"]
        # Close the last interval at exactly `end` (the kernel stops before its events).
        self._advance_to(end)
        self._close_period()
        if progress is not None:
            progress(end, until)
        wall = time.perf_counter() - wall0
        return self._result(end, wall, partial=end < until)

    def _positions(self) -> FloatArray | None:
        """(n, 2) the GERs' map positions from the scenario, or None (not every GER has one)."""
        pos = [g.position for g in self.scenario.gers]
        if not pos or any(p is None for p in pos):
            return None
        return np.array(pos, dtype=float).reshape(-1, 2)

    def _network_report(self, stack: dict[str, np.ndarray],
                        log: dict[str, np.ndarray]) -> dict[str, Any]:  # fmt: skip
        """Messages per kind (sent, delivered, lost, dropped on a down link, late), one-way
        delay quantiles overall and per link, FCS exchanges complete before their
        deadlines, and compensation energy: asked for by the FLC's (18) against agreed by
        the FCS (22), each as power x 3 min, summed over GERs and intervals."""
        late: dict[str, int] = {"plan": self.plan_stats["late"]}
        exch = {"taking_part": 0, "complete": 0}
        for a in self.ger_agents:
            for kind, count in a.protocol.late.items():
                late[kind] = late.get(kind, 0) + count
            for key in exch:
                exch[key] += a.protocol.exchanges[key]
        names = tuple(g.name for g in self.scenario.gers)
        report = message_report(log, names, late, self.edge_list)
        share = exch["complete"] / exch["taking_part"] if exch["taking_part"] else None
        h = TRACKING_PERIOD_MS / MS_PER_H
        p_c, mp_c = stack["p_c_kw"], stack["mp_c_kw"]
        return {
            **report,
            "fcs_exchanges": {**exch, "share_complete": share, "starts_overtaken": self.flc_skipped},
            "mmpc_solves_superseded": self.mmpc_superseded,
            "compensation_kwh": {
                "asked_to_receive": float(np.maximum(-p_c, 0.0).sum() * h),
                "offered": float(np.maximum(p_c, 0.0).sum() * h),
                "agreed": float(np.maximum(mp_c, 0.0).sum() * h),
            },
        }

    def _result(self, until: int, wall: float, partial: bool = False) -> SimulationResult:
        for bundle in self._bundles:  # a stop between a receiver's round-(a) arrivals:
            bundle.book(before_ms=until)  # those before it were delivered
        stack = self.recorder.stacked()
        stack["t_ms"] = stack["t_ms"].astype(np.int64)
        intervals = len(self.recorder.rows)
        led = self.fleet.ledger
        stored = self.fleet.e_b - led.e_start
        bus = self.fleet.bus_stored_kwh()
        residual = led.residual(self.fleet.e_b) - bus
        ledger = {
            "u_in": led.u_in.copy(),
            "port_in": led.port_in.copy(),
            "ext_in": led.ext_in.copy(),
            "stored": stored,
            "bus_stored": bus,
            "losses": led.losses.copy(),
            "curtailed": led.curtailed.copy(),
            "residual": residual,
        }
        # The network: ports between GERs cancel; what is left must close too.
        net_residual = led.network_residual(self.fleet.e_b, bus)
        worst = max(abs(net_residual), float(np.max(np.abs(residual), initial=0.0)))
        msg = (
            f"{intervals} intervals; {self.mmpc_calls} MMPC solves "
            f"({len(self.mmpc_failures)} not successful)"
        )
        log = self.messages.arrays()
        fault_report = self.faults.report(log, until, self.mmpc_failures)
        invariants = self.invariants.report(net_residual)
        events = tuple(sorted(self.faults.events, key=lambda e: e["t_ms"]))
        if self.scenario.faults:
            began = sum(1 for f in fault_report if f["began"])
            msg += f"; {began} of {len(fault_report)} faults began"
        protections = invariants["buffer_bounds"]["protections"]
        if protections:
            msg += f"; {protections} protection episodes"
        # A solve that a solver fault made fail is the fault's doing, not the run's.
        failed = [f for f in self.mmpc_failures if "fault" not in f]
        if partial:
            msg = f"stopped at {until} ms: " + msg
        u_bus = None
        if isinstance(self.fleet, DeviceLevelFleet):
            dev = self.fleet.device
            t_s, lo, hi, end = self.fleet.u_bus_series()
            tt, tv, tp = dev.trace.arrays()
            u_bus = {"t_ms": t_s, "min_v": lo, "max_v": hi, "end_v": end, "trace_t_ms": tt,
                     "trace_v": tv, "trace_p_b_kw": tp,
                     "u_rated_v": np.array(dev.p.u_bus_v)}  # fmt: skip
            clip = float(self.fleet.bound_clip_kwh.sum())
            self.timings["device (within the processes above)"] = self.fleet.wall_s
            msg += (
                f"; device model: {dev.stepped_ms} ms stepped ({dev.saturated_ms} ms with a "
                f"B-layer at its rating), {clip:.2e} kWh clipped onto E bounds"
            )
        return SimulationResult(
            t_ms=stack["t_ms"],
            e_b_kwh=stack["e_b_kwh"],
            p_b_kw=stack["p_b_kw"],
            dp_kw=stack["dp_kw"],
            delta_e_ref_in_kwh=stack["delta_e_ref_in_kwh"],
            delta_e_ref_kwh=stack["delta_e_ref_kwh"],
            m_a=stack["m_a"],
            np_c_kw=stack["np_c_kw"],
            p_c_kw=stack["p_c_kw"],
            mp_c_kw=stack["mp_c_kw"],
            edge_kw=stack["edge_kw"],
            edge_sched_kw=stack["edge_sched_kw"],
            ledger=ledger,
            energy_residual_kwh=worst,
            events=self.kernel.events_scheduled(),
            messages=self.net.totals(),
            wall_s=wall,
            sim_ms=until,
            success=not partial and not failed,
            message=msg,
            timings_s=dict(self.timings),
            names=tuple(g.name for g in self.scenario.gers),
            edges=self.edge_list,
            positions=self._positions(),
            me_ref_kwh=stack["me_ref_kwh"],
            e_ref_kwh=stack["e_ref_kwh"],
            ext_kw=stack["ext_kw"],
            e_min_kwh=self.fleet.e_min.copy(),
            e_max_kwh=self.fleet.e_max.copy(),
            message_log=log,
            u_bus=u_bus,
            partial=partial,
            mmpc_failures=tuple(self.mmpc_failures),
            columns=stack,
            plans={**self.plan_stats, "not_this_period": list(self.plan_log)},
            network=self._network_report(stack, log),
            event_log=events,
            faults=tuple(fault_report),
            invariants=invariants,
        )


def simulate(scenario: NetworkScenario, seed: int | None = None, **kwargs: Any) -> SimulationResult:
    """Build the model and run it: the one call most users need."""
    return GridModel(scenario, seed=seed, **kwargs).run()


__all__ = ["MS_PER_H", "GerAgent", "GridModel", "SimulationResult", "simulate"]
