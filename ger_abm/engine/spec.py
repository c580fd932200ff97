"""The engine's scenario: GERs, edges and run settings, validated as a whole before a run.

Every problem is collected into one :class:`~ger_abm.errors.ConfigError`, each naming the
field and the value (as mosaik's ``World.connect`` checks a whole scenario first).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ger_abm.control._checks import FloatArray
from ger_abm.device.fleet import DeviceParams
from ger_abm.engine.faults import FaultSpec, validate_faults
from ger_abm.engine.kernel import MMPC_PERIOD_MS, TRACKING_PERIOD_MS
from ger_abm.engine.network import LinkSpec
from ger_abm.engine.protocol import FcsTimings
from ger_abm.engine.timing import TimingSpec
from ger_abm.errors import Problems

#: Bounds of the physical quantities (finite, so that a run's sums stay finite).
MAX_KW = 1e6
MAX_KWH = 1e6
MIN_RATING = 1e-3
MIN_ETA = 0.01
MIN_ALPHA = 1e-3
MAX_ALPHA = 10.0
#: The longest run and MMPC period: 366 days, ms.
MAX_DURATION_MS = 366 * 86_400_000
#: The longest MMPC horizon, 15-min intervals (a week).
MAX_HORIZON = 672

#: The options of :func:`ger_abm.control.solve_mmpc` a scenario may set, per method:
#: (type, least value) for numbers, or the tuple of allowed strings.
MMPC_OPTIONS: dict[str, dict[str, tuple[type, float] | tuple[str, ...]]] = {
    "exact": {
        "max_iter": (int, 1),
        "max_nodes": (int, 2),
        "gap_rel": (float, 0.0),
        "gap_abs": (float, 0.0),
        # Not the solver's: the engine's.  Each GER re-solves its own solvers with new
        # data (ger_abm.control.exact.SolverCache); false builds them for every problem.
        "reuse_solvers": (bool, 0),
        # False: every problem by the QPs, none by the closed forms of
        # ger_abm.control.lagrange (a reference run).
        "closed_form": (bool, 0),
    },
    "ga": {
        "pop_size": (int, 4),
        "n_gen": (int, 1),
        "polish_iter": (int, 0),
        "warm_sigma": (float, 0.0),
        "encoding": ("energy", "power"),
    },
}
#: The largest value of each numeric option (a run must end).
MMPC_OPTION_MAX: dict[str, float] = {
    "max_iter": 10_000,
    "max_nodes": 100_000,
    "gap_rel": 1.0,
    "gap_abs": 1e12,
    "pop_size": 10_000,
    "n_gen": 100_000,
    "polish_iter": 100_000,
    "warm_sigma": 1e6,
}


@dataclass(frozen=True)
class GridPortSpec:
    """A GER's port to the upstream grid (an R-port without a GER behind it).

    Attributes:
        p_ref_kw: medium-time dispatch, kW into the GER, one value per 15-min slot (cyclic).
        p_rn_kw: rating, kW.
        alpha: permitted relative variation.
    """

    p_ref_kw: FloatArray
    p_rn_kw: float = 200.0
    alpha: float = 0.2


@dataclass(frozen=True)
class GerSpec:
    """One GER.

    Attributes:
        name: label.
        role: ``"master"`` or ``"slave"`` (section 3.1.1).
        e_min_kwh, e_max_kwh, e_init_kwh: buffer energy bounds and start.
        p_bn_kw: buffer converter rating.
        eta_ch, eta_dis: efficiencies.
        e_bd_kwh, p_cn_kw: the FLC's basic domains (Table 1).
        p_u_var_kw: short-term forecast variation of the U-layer, kW per 15-min slot (cyclic).
        sigma_kw: standard deviation of the real-time variation dP (Gaussian), kW.
        tau_s: correlation time of dP (an AR(1) process sampled every ``sample_ms``), s; 0 is
            white noise.
        tracking: ``"flc"`` (the paper), ``"none"``, or a name registered with the model.
        grid: the GER's grid port, if any.
        clock_offset_ms: the phase of the GER's clock against true time, ms: its k-th
            tick of a period P falls at ``offset + k P (1 + drift)``.
        clock_drift_ppm: its clock's rate error, parts per million: > 0 a slow clock (its
            ticks further apart than true time's), < 0 a fast one.
        dp_source: an added real-time variation of the U-layer (profiles from files, their
            forecast errors: :mod:`ger_abm.io.profiles`), or None: called at every 3-min
            block as ``dp_source(seed, first, count)`` with the GER's own seed sequence
            (a child of the run's seed), the first sample's index in true time and the
            number of samples; returns ``count`` values, kW, added to the AR(1) dP.
        position: (x, y) its place on a map of the network (any unit, y up), where the
            recording and the topology figure draw it; every GER has one or none (then a
            seeded layout is drawn).
    """

    name: str
    role: str = "slave"
    e_min_kwh: float = 10.0
    e_max_kwh: float = 40.0
    e_init_kwh: float = 25.0
    p_bn_kw: float = 80.0
    eta_ch: float = 0.9
    eta_dis: float = 0.9
    e_bd_kwh: float = 30.0
    p_cn_kw: float = 80.0
    p_u_var_kw: FloatArray = field(default_factory=lambda: np.zeros(1))
    sigma_kw: float = 10.0
    tau_s: float = 600.0
    tracking: str = "flc"
    grid: GridPortSpec | None = None
    clock_offset_ms: int = 0
    clock_drift_ppm: float = 0.0
    dp_source: Callable[[np.random.SeedSequence, int, int], FloatArray] | None = None
    position: tuple[float, float] | None = None


@dataclass(frozen=True)
class EdgeSpec:
    """An electrical connection between GERs ``a`` and ``b`` (agent indices).

    Attributes:
        p_ref_kw: medium-time dispatch of the flow into ``a`` from ``b``, kW per slot.
        p_rn_kw: port rating at both ends, kW.
        alpha_a, alpha_b: the permitted variation at each end.
        link: the communication link along the edge.
    """

    a: int
    b: int
    p_ref_kw: FloatArray
    p_rn_kw: float = 160.0
    alpha_a: float = 0.2
    alpha_b: float = 0.2
    link: LinkSpec = field(default_factory=LinkSpec)


@dataclass(frozen=True)
class NetworkScenario:
    """A whole run.

    Attributes:
        name: label.
        gers: the GERs, in agent-index order.
        edges: the connections.
        duration_ms: simulated time, ms (a multiple of the 3-min tracking period).
        sample_ms: sample period of the real-time variation, ms (1 s by default).
        horizon: MMPC horizon, 15-min intervals.
        mmpc_method: ``"exact"`` or ``"ga"``.
        mmpc_period_ms: time between two MMPC solves, ms (15 min; a multiple of it).  A
            tracking study against one fixed plan (as the paper's case 4.2) sets the run's
            length.
        mmpc_options: passed to :func:`ger_abm.control.solve_mmpc`; the keys of
            :data:`MMPC_OPTIONS` for the method (none: the exact solve proves (2) optimal
            within its 400-solve limit; ``max_nodes = 2``: its fast path, no proof).  The
            GA starts from the GER's previous plan shifted by the periods since.
        timings: FCS round deadlines.
        seed: the run's one seed.
        device: the device model's parameters, or None for the energy-level integrator.
        timing: compute times and the slaves' plan deadline (default: decisions take
            effect at once).
        faults: faults in the run (:mod:`ger_abm.engine.faults`), in their order.
    """

    name: str
    gers: tuple[GerSpec, ...]
    edges: tuple[EdgeSpec, ...]
    duration_ms: int
    sample_ms: int = 1_000
    horizon: int = 24
    mmpc_method: str = "exact"
    mmpc_period_ms: int = MMPC_PERIOD_MS
    mmpc_options: dict[str, object] = field(default_factory=dict)
    timings: FcsTimings = field(default_factory=FcsTimings)
    seed: int = 0
    device: DeviceParams | None = None
    timing: TimingSpec = field(default_factory=TimingSpec)
    faults: tuple[FaultSpec, ...] = ()

    def validate(
        self,
        known_tracking: tuple[str, ...] = ("flc", "none"),
        names: Mapping[str, str] | None = None,
    ) -> None:
        """Check the whole scenario; raise one ConfigError listing every problem.

        Args:
            known_tracking: the tracking policies a GER may name.
            names: the input's names of the fields checked (see :class:`Problems`), e.g.
                ``{"gers[3].sigma_kw": "defaults.sigma_kw", "edges[2]": "topology.edges[2]"}``
                from a file's loader; by default the fields are named as here: ``gers[i].f``,
                ``edges[k]``, ``edges[k].link.f``, ``timings.f``, ``mmpc_options.f``.
        """
        p = Problems(f"scenario {self.name!r}", names)
        n = len(self.gers)
        check_name(p, "name", self.name)
        if n < 1:
            p.add("gers", [], "must list at least one GER")
        if not _is_int(self.duration_ms) or not 0 < self.duration_ms <= MAX_DURATION_MS:
            p.add("duration_ms", self.duration_ms, f"must be an int in (0, {MAX_DURATION_MS}]")
        elif self.duration_ms % TRACKING_PERIOD_MS:
            p.add("duration_ms", self.duration_ms, f"must be a multiple of {TRACKING_PERIOD_MS}")
        if (
            not _is_int(self.sample_ms)
            or self.sample_ms <= 0
            or TRACKING_PERIOD_MS % self.sample_ms
        ):
            p.add(
                "sample_ms", self.sample_ms, f"must be a positive divisor of {TRACKING_PERIOD_MS}"
            )
        if not _is_int(self.horizon) or not 1 <= self.horizon <= MAX_HORIZON:
            p.add("horizon", self.horizon, f"must be an int in [1, {MAX_HORIZON}]")
        if (
            not _is_int(self.mmpc_period_ms)
            or not 0 < self.mmpc_period_ms <= MAX_DURATION_MS
            or (self.mmpc_period_ms % MMPC_PERIOD_MS)
        ):
            p.add(
                "mmpc_period_ms",
                self.mmpc_period_ms,
                f"must be a multiple of {MMPC_PERIOD_MS} in (0, {MAX_DURATION_MS}]",
            )
        if not _is_int(self.seed) or self.seed < 0:
            p.add("seed", self.seed, "must be a non-negative integer")
        if self.mmpc_method not in ("exact", "ga"):
            p.add("mmpc_method", self.mmpc_method, "must be 'exact' or 'ga'")
        else:
            known = MMPC_OPTIONS[self.mmpc_method]
            for opt, value in self.mmpc_options.items():
                why = _option_problem(known.get(opt), value, MMPC_OPTION_MAX.get(opt))
                if opt not in known:
                    why = (
                        f"is not an option of mmpc_method = {self.mmpc_method!r} "
                        f"(known: {', '.join(sorted(known))})"
                    )
                if why:
                    p.add(f"mmpc_options.{opt}", value, why)
        self._validate_timings(p)
        names_seen: dict[str, int] = {}
        for i, g in enumerate(self.gers):
            self._validate_ger(p, i, g, known_tracking)
            if isinstance(g.name, str) and g.name in names_seen:
                p.add(
                    f"gers[{i}].name",
                    g.name,
                    f"duplicates {p.name(f'gers[{names_seen[g.name]}].name')}",
                )
            elif isinstance(g.name, str):
                names_seen[g.name] = i
        placed = [i for i, g in enumerate(self.gers) if g.position is not None]
        if placed and len(placed) < n:
            first = next(i for i, g in enumerate(self.gers) if g.position is None)
            k = placed[0]
            p.add(f"gers[{k}].position", list(self.gers[k].position or ()),
                  f"but {p.name(f'gers[{first}]')} has none: give every GER a position, or "
                  "none")  # fmt: skip
        seen: set[tuple[int, int]] = set()
        ports = [int(g.grid is not None) for g in self.gers]
        for k, e in enumerate(self.edges):
            w = f"edges[{k}]"
            pair = [e.a, e.b]
            if not (_is_int(e.a) and _is_int(e.b) and 0 <= e.a < n and 0 <= e.b < n):
                p.add(w, pair, f"must be GER indices in [0, {n})")
                continue
            if e.a == e.b:
                p.add(w, pair, "must join two different GERs (no self-loop)")
            key = (min(e.a, e.b), max(e.a, e.b))
            if key in seen:
                p.add(w, pair, "duplicates an earlier edge")
            seen.add(key)
            ports[e.a] += 1
            ports[e.b] += 1
            if self.gers[e.a].role == "master" and self.gers[e.b].role == "master":
                p.add(w, pair, "joins two master GERs: one end must follow")
            check_number(p, f"{w}.p_rn_kw", e.p_rn_kw, MIN_RATING, MAX_KW)
            check_number(p, f"{w}.alpha_a", e.alpha_a, MIN_ALPHA, MAX_ALPHA)
            check_number(p, f"{w}.alpha_b", e.alpha_b, MIN_ALPHA, MAX_ALPHA)
            _check_profile(p, f"{w}.p_ref_kw", e.p_ref_kw)
            if isinstance(e.link, LinkSpec):
                e.link.validate(p, f"{w}.link")
            else:
                p.add(f"{w}.link", e.link, "must be a LinkSpec")
        for i, count in enumerate(ports):
            if count == 0:
                p.add(
                    f"gers[{i}]",
                    self.gers[i].name,
                    "has no R-port: join it to another GER by an edge or give it a grid port",
                )
        if self.device is not None:
            self.device.validate("device", p)
        self.timing.validate(p, "timing")
        if not isinstance(self.faults, tuple):
            p.add("faults", self.faults, "must be a tuple of FaultSpec")
        else:
            validate_faults(p, self.faults, self.gers, self.edges)
        # Clock offsets may exceed the FCS deadlines: the protocol matches messages by
        # their exchange, so a neighbour's P_c or offer that arrives after the round it
        # feeds has closed counts as late (and that GER's exchange as incomplete); it is
        # never used in another exchange (tests/test_model.py).
        p.raise_if_any()

    def _validate_timings(self, p: Problems) -> None:
        t = self.timings
        fields = ("offer_deadline_ms", "accept_deadline_ms", "exchange_ms")
        values = [getattr(t, f) for f in fields]
        ok = True
        for f, v in zip(fields, values, strict=True):
            if not _is_int(v) or not 0 < v < TRACKING_PERIOD_MS:
                p.add(f"timings.{f}", v, f"must be an int in (0, {TRACKING_PERIOD_MS}) ms")
                ok = False
        if ok:
            for k in (1, 2):
                if not values[k - 1] < values[k]:
                    p.add(
                        f"timings.{fields[k]}",
                        values[k],
                        f"must be > {fields[k - 1]} = {values[k - 1]} "
                        "(0 < offer < accept < exchange)",
                    )

    @staticmethod
    def _validate_ger(p: Problems, i: int, g: GerSpec, known_tracking: tuple[str, ...]) -> None:
        w = f"gers[{i}]"
        check_name(p, f"{w}.name", g.name)
        if g.position is not None and not (
            isinstance(g.position, tuple) and len(g.position) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in g.position)
        ):  # fmt: skip
            p.add(f"{w}.position", g.position, "must be [x, y], two finite numbers")
        if g.role not in ("master", "slave"):
            p.add(f"{w}.role", g.role, "must be 'master' or 'slave'")
        energies = [
            check_number(p, f"{w}.{f}", getattr(g, f), 0.0, MAX_KWH)
            for f in ("e_min_kwh", "e_max_kwh", "e_init_kwh")
        ]
        if all(energies):
            if not g.e_min_kwh < g.e_max_kwh:
                p.add(f"{w}.e_min_kwh", g.e_min_kwh, f"must be < e_max_kwh = {g.e_max_kwh}")
            elif not g.e_min_kwh <= g.e_init_kwh <= g.e_max_kwh:
                p.add(
                    f"{w}.e_init_kwh", g.e_init_kwh, f"must lie in [{g.e_min_kwh}, {g.e_max_kwh}]"
                )
        check_number(p, f"{w}.p_bn_kw", g.p_bn_kw, MIN_RATING, MAX_KW)
        check_number(p, f"{w}.e_bd_kwh", g.e_bd_kwh, MIN_RATING, MAX_KWH)
        check_number(p, f"{w}.p_cn_kw", g.p_cn_kw, MIN_RATING, MAX_KW)
        for f in ("eta_ch", "eta_dis"):
            check_number(p, f"{w}.{f}", getattr(g, f), MIN_ETA, 1.0)
        check_number(p, f"{w}.sigma_kw", g.sigma_kw, 0.0, MAX_KW)
        check_number(p, f"{w}.tau_s", g.tau_s, 0.0, MAX_DURATION_MS / 1000)
        if g.tracking not in known_tracking:
            p.add(f"{w}.tracking", g.tracking, f"must be one of {known_tracking}")
        _check_profile(p, f"{w}.p_u_var_kw", g.p_u_var_kw)
        if g.grid is not None:
            _check_profile(p, f"{w}.grid.p_ref_kw", g.grid.p_ref_kw)
            check_number(p, f"{w}.grid.p_rn_kw", g.grid.p_rn_kw, MIN_RATING, MAX_KW)
            check_number(p, f"{w}.grid.alpha", g.grid.alpha, MIN_ALPHA, MAX_ALPHA)
        if not _is_int(g.clock_offset_ms) or not 0 <= g.clock_offset_ms < TRACKING_PERIOD_MS:
            p.add(f"{w}.clock_offset_ms", g.clock_offset_ms,
                  f"must be an int of ms in [0, {TRACKING_PERIOD_MS})")  # fmt: skip
        check_number(p, f"{w}.clock_drift_ppm", g.clock_drift_ppm, -1000.0, 1000.0)
        if g.dp_source is not None and not callable(g.dp_source):
            p.add(f"{w}.dp_source", g.dp_source, "must be None or a callable")

    @property
    def slots_per_day(self) -> int:
        return 86_400_000 // MMPC_PERIOD_MS


def _option_problem(
    spec: tuple[type, float] | tuple[str, ...] | None, value: object, most: float | None = None
) -> str:
    """Why ``value`` does not fit an option's spec and upper bound ("" if it does)."""
    if spec is None:
        return ""
    if isinstance(spec[0], str):  # a tuple of allowed strings
        return "" if value in spec else f"must be one of {', '.join(map(repr, spec))}"
    if spec[0] is bool:
        return "" if isinstance(value, bool) else "must be true or false"
    kind, least = spec[0], float(spec[1])
    what = "int" if kind is int else "number"
    span = f">= {least:g}" if most is None else f"in [{least:g}, {most:g}]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"must be {'an int' if kind is int else 'a number'} {span}"
    if kind is int and not isinstance(value, int):
        return f"must be an int {span}"
    try:
        ok = math.isfinite(value) and value >= least and (most is None or value <= most)
    except OverflowError:  # an int too large for a float
        ok = False
    return "" if ok else f"must be a finite {what} {span}"


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_number(
    p: Problems, field: str, v: object, lo: float, hi: float, *, above: bool = False
) -> bool:
    """Record a problem unless ``v`` is a finite number in ``[lo, hi]`` (``(lo, hi]`` if
    ``above``); True if it is."""
    span = f"{'(' if above else '['}{lo:g}, {hi:g}]"
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        p.add(field, v, f"must be a number in {span}")
        return False
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    lo_ok = x > lo if above else x >= lo
    if not (math.isfinite(x) and lo_ok and x <= hi):
        p.add(field, v, f"must be a finite number in {span}")
        return False
    return True


def _check_profile(p: Problems, field: str, v: object) -> None:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        p.add(field, "<array>", "must be an array of numbers")
        return
    if arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr)):
        p.add(field, "<array>", "must be a non-empty 1-D array of finite numbers")
    elif np.max(np.abs(arr)) > MAX_KW:
        p.add(field, "<array>", f"must lie within +-{MAX_KW:g} kW")


#: A name used in paths (output folders, CSV columns, recording entities).
NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")


def check_name(p: Problems, field: str, v: object) -> None:
    """Record a problem unless ``v`` is a safe name: 1 to 64 characters from
    ``[A-Za-z0-9_.-]``, not starting with ``.``."""
    if not isinstance(v, str) or not NAME_RE.fullmatch(v):
        p.add(
            field,
            v,
            "must be a name of 1 to 64 characters from A-Z a-z 0-9 _ . - not starting with '.'",
        )
