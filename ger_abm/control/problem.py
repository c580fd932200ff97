"""The MMPC problem (2)-(10) of section 3.1, its result, and the formulas both solvers share.

Equation map (paper numbering; read ``shared/SPEC-NOTES.md`` first):

* (2) objective ............ :func:`objective_terms`
* (3) band violation J ..... :func:`band_violation` (with :func:`port_band`)
* (4) balance, (5) P_U ..... :func:`u_layer_power`, :func:`buffer_power_from_balance`
* (6)-(7) energy ........... :func:`energy_trajectory` (with :func:`buffer_drain`)
* (8)-(10) bounds .......... enforced by the solvers (:mod:`.exact`, :mod:`.ga`)
* (11)-(15) shift and UC ... :mod:`.shift`, applied to either solver's plan in :func:`finish_plan`

The solvers import this module; :func:`ger_abm.control.mmpc.solve_mmpc` is the facade over
them (as pymoo's ``minimize``), so nothing here imports a solver and no module imports back.

Sign convention (SPEC-NOTES): every power is positive into the GER's DC bus.  ``P_R > 0``
imports through an R-port, ``P_B > 0`` discharges the buffer, ``P_U > 0`` is a U-layer surplus.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from ger_abm.control._checks import FloatArray, as_float_array, check_efficiency, check_scalar
from ger_abm.control.shift import buffer_shift, uc_divisor, uncomfortable_index
from ger_abm.errors import Problems

Role = Literal["master", "slave"]
Method = Literal["ga", "exact"]


@dataclass(frozen=True, eq=False)
class MmpcProblem:
    """One GER's MMPC problem over a horizon of ``T`` intervals of ``dt_h`` hours.

    Attributes:
        p_ref: (Ns, T) kW, the medium-time dispatch ``P_Ri^ref(k)`` of each R-port.
        alpha: (Ns,) the permitted relative variation of each port; > 0 for a master.
        p_rn: (Ns,) kW, port ratings ``P_RNi`` (9).
        p_u_var: (T,) kW, forecast U-layer variation ``sum dP_PV + sum dP_WT - dP_Load``.
        e_init: kWh, buffer energy at the start of the horizon (10).
        e_min: kWh, lower energy bound (8).
        e_max: kWh, upper energy bound (8).
        p_bn: kW, buffer converter rating ``P_BN`` (8).
        eta_ch: charge efficiency in (0, 1].
        eta_dis: discharge efficiency in (0, 1].
        dt_h: h, interval length (0.25 h = 15 min).
        role: ``"master"`` (decides its port powers) or ``"slave"`` (ports given).
        p_r_given: (Ns, T) kW, a slave's port powers as set by its masters.
        tie_break: dimensionless weight ``eps`` of the tie-break term
            ``sum_i omega_i * eps * (P_Ri - P_Ri^ref)^2`` of a master.  The printed
            objective is flat inside the bands, so without it the optimum is not unique;
            with it, a port stays on its reference unless the buffer cannot follow.  The GA
            adds it to (2) (1e-4 distorts J by about 1e-4 of the in-band deviation); the
            exact solve minimises it in a second stage with (2) held at stage 1's value
            (proven optimal unless the solve limit stopped the proof), where only
            ``eps > 0`` (on) or ``0`` (off) matters.
        bound_tol_frac: tolerance of "reaches E_min / E_max" in (14), as a fraction of
            ``e_max - e_min`` (SPEC-NOTES: 0.5 %).
    """

    p_ref: FloatArray
    alpha: FloatArray
    p_rn: FloatArray
    p_u_var: FloatArray
    e_init: float
    e_min: float
    e_max: float
    p_bn: float
    eta_ch: float = 0.9
    eta_dis: float = 0.9
    dt_h: float = 0.25
    role: Role = "master"
    p_r_given: FloatArray | None = None
    tie_break: float = 1e-4
    bound_tol_frac: float = 0.005

    def __post_init__(self) -> None:
        p = Problems("MmpcProblem")
        p_ref = as_float_array(p, "p_ref", self.p_ref)
        if p_ref.ndim != 2 or p_ref.shape[0] < 1 or p_ref.shape[1] < 1:
            p.add("p_ref.shape", p_ref.shape, "must be (Ns, T) with Ns >= 1 and T >= 1")
            p.raise_if_any()
        ns, t = p_ref.shape
        alpha = as_float_array(p, "alpha", self.alpha, (ns,))
        p_rn = as_float_array(p, "p_rn", self.p_rn, (ns,))
        p_u_var = as_float_array(p, "p_u_var", self.p_u_var, (t,))
        if self.role not in ("master", "slave"):
            p.add("role", self.role, "must be 'master' or 'slave'")
        if alpha.shape == (ns,) and np.all(np.isfinite(alpha)):
            for i, a in enumerate(alpha):
                if self.role == "master" and a <= 0:
                    p.add(f"alpha[{i}]", float(a), "must be > 0 on a master port (omega = 1/alpha)")
                elif a < 0:
                    p.add(f"alpha[{i}]", float(a), "must be >= 0")
        if p_rn.shape == (ns,):
            for i, r in enumerate(p_rn):
                if np.isfinite(r) and r <= 0:
                    p.add(f"p_rn[{i}]", float(r), "must be > 0")
        e_min = check_scalar(p, "e_min", self.e_min, lo=0.0)
        e_max = check_scalar(p, "e_max", self.e_max)
        e_init = check_scalar(p, "e_init", self.e_init)
        if np.isfinite(e_min) and np.isfinite(e_max) and e_min >= e_max:
            p.add("e_min", e_min, f"must be < e_max = {e_max}")
        elif np.isfinite(e_init) and not (e_min <= e_init <= e_max):
            p.add("e_init", e_init, f"must lie in [e_min, e_max] = [{e_min}, {e_max}]")
        check_scalar(p, "p_bn", self.p_bn, lo=0.0, lo_open=True)
        check_efficiency(p, "eta_ch", self.eta_ch)
        check_efficiency(p, "eta_dis", self.eta_dis)
        check_scalar(p, "dt_h", self.dt_h, lo=0.0, lo_open=True)
        check_scalar(p, "tie_break", self.tie_break, lo=0.0)
        check_scalar(p, "bound_tol_frac", self.bound_tol_frac, lo=0.0, hi=0.5)
        given = None
        if self.role == "slave":
            if self.p_r_given is None:
                p.add("p_r_given", None, "is required for a slave GER")
            else:
                given = as_float_array(p, "p_r_given", self.p_r_given, (ns, t))
        elif self.p_r_given is not None:
            p.add("p_r_given", "<array>", "is only for a slave GER")
        p.raise_if_any()
        for name, value in (
            ("p_ref", p_ref),
            ("alpha", alpha),
            ("p_rn", p_rn),
            ("p_u_var", p_u_var),
            ("p_r_given", given),
        ):
            object.__setattr__(self, name, value)
        for name in ("e_init", "e_min", "e_max", "p_bn", "eta_ch", "eta_dis", "dt_h"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def prechecked(
        cls,
        *,
        p_ref: FloatArray,
        alpha: FloatArray,
        p_rn: FloatArray,
        p_u_var: FloatArray,
        e_init: float,
        e_min: float,
        e_max: float,
        p_bn: float,
        eta_ch: float,
        eta_dis: float,
        dt_h: float,
        role: str,
        p_r_given: FloatArray | None = None,
        tie_break: float = 1e-4,
        bound_tol_frac: float = 0.005,
    ) -> MmpcProblem:
        """The same problem as ``MmpcProblem(...)`` with these fields, for a caller whose
        constant data are already checked: the simulation engine, from its validated
        scenario, every period.  Only for such a caller; anything else takes the validating
        constructor.

        The caller guarantees the shapes (``p_ref`` and a slave's ``p_r_given`` (Ns, T),
        ``alpha`` and ``p_rn`` (Ns,), ``p_u_var`` (T,)), float64 arrays, and the domains of
        ``alpha``, ``p_rn``, ``e_min``, ``e_max``, ``p_bn``, the efficiencies, ``dt_h``,
        ``tie_break`` and ``bound_tol_frac``.  What changes from period to period
        is checked here, and the role: the arrays are finite, ``e_init`` is a finite number
        in ``[e_min, e_max]``, ``role`` is ``"master"`` (no ``p_r_given``) or ``"slave"``
        (with it); where not, the validating constructor runs and reports it.  The arrays
        are made read-only (not copied: the caller hands them over).
        """
        given_ok = role == "slave" if p_r_given is not None else role == "master"
        fields = (p_ref, alpha, p_rn, p_u_var) + ((p_r_given,) if p_r_given is not None else ())
        e0 = float(e_init)
        if not (
            given_ok
            and all(a.dtype == np.float64 and np.isfinite(a).all() for a in fields)
            and float(e_min) <= e0 <= float(e_max)
        ):
            return cls(p_ref=p_ref, alpha=alpha, p_rn=p_rn, p_u_var=p_u_var, e_init=e_init,
                       e_min=e_min, e_max=e_max, p_bn=p_bn, eta_ch=eta_ch, eta_dis=eta_dis,
                       dt_h=dt_h, role=role, p_r_given=p_r_given,  # type: ignore[arg-type]
                       tie_break=tie_break, bound_tol_frac=bound_tol_frac)  # fmt: skip
        for a in fields:
            a.setflags(write=False)
        self = object.__new__(cls)
        values = (p_ref, alpha, p_rn, p_u_var, e0, float(e_min), float(e_max), float(p_bn),
                  float(eta_ch), float(eta_dis), float(dt_h), role, p_r_given, tie_break,
                  bound_tol_frac)  # fmt: skip
        for name, value in zip(_FIELDS, values, strict=True):
            object.__setattr__(self, name, value)
        return self

    @property
    def n_ports(self) -> int:
        """Ns, the number of R-ports."""
        return int(self.p_ref.shape[0])

    @property
    def horizon(self) -> int:
        """T, the number of intervals."""
        return int(self.p_ref.shape[1])

    @property
    def omega(self) -> FloatArray:
        """(Ns,) weights of (2): ``1/alpha`` for a master, 0 for a slave."""
        if self.role == "slave":
            return np.zeros(self.n_ports)
        return np.asarray(1.0 / self.alpha)

    def identical(self, other: MmpcProblem) -> bool:
        """The same problem to the last bit: every array's dtype, shape and bytes, every
        number's bits (0.0 is not -0.0), the same role.  What a solve is a pure function of
        (``==`` on floats would take -0.0 for 0.0)."""
        for name in _FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if type(a) is not type(b):
                return False
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
                    return False
            elif isinstance(a, float):
                if a.hex() != b.hex():
                    return False
            elif a != b:
                return False
        return True

    @property
    def bound_tol(self) -> float:
        """kWh, the tolerance of (14)."""
        return self.bound_tol_frac * (self.e_max - self.e_min)

    def terms(self) -> ProblemTerms:
        """What the solvers and :func:`finish_plan` read of the problem alone, the same for
        every plan of it: P_U (5), the ports' bands (3), the divisor of UC (15) and the
        feasibility tolerance.  Computed at the first call and kept where the arrays it
        is computed from are read-only (as both constructors leave them; a copy's, say
        ``copy.deepcopy``'s, are not: then computed anew at each call); not pickled, not
        packed.  Its arrays are read-only; a result's P_U is a view of its own."""
        got = self.__dict__.get("_terms")
        if got is None:
            keep = not (self.p_ref.flags.writeable or self.alpha.flags.writeable
                        or self.p_rn.flags.writeable or self.p_u_var.flags.writeable)  # fmt: skip
            p_ref = self.p_ref
            base = uc_divisor(p_ref, self.p_rn)
            got = ProblemTerms(
                p_u=u_layer_power(self.p_u_var, p_ref),
                band=port_band(p_ref, self.alpha),
                uc_base=base,
                feas_tol=_feasibility_tol(self.p_bn, float(_max(self.p_rn)), self.e_max),
            )
            for a in (got.p_u, *got.band, base):
                a.setflags(write=False)
            if keep:
                object.__setattr__(self, "_terms", got)
        return got

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        state.pop("_terms", None)  # (derived: recomputed where it is needed)
        return state

    def rolled(
        self, p_ref: ArrayLike, p_u_var: ArrayLike, e_init: float, **changes: object
    ) -> MmpcProblem:
        """The next period's problem: the same GER with new profiles and measured energy."""
        kwargs = {f: getattr(self, f) for f in _FIELDS}
        kwargs.update(p_ref=p_ref, p_u_var=p_u_var, e_init=e_init, **changes)
        return MmpcProblem(**kwargs)


_FIELDS = (
    "p_ref",
    "alpha",
    "p_rn",
    "p_u_var",
    "e_init",
    "e_min",
    "e_max",
    "p_bn",
    "eta_ch",
    "eta_dis",
    "dt_h",
    "role",
    "p_r_given",
    "tie_break",
    "bound_tol_frac",
)


@dataclass(frozen=True, eq=False)
class ProblemTerms:
    """A problem's own terms of the post-processing (:meth:`MmpcProblem.terms`).

    Attributes:
        p_u: (T,) kW, (5).
        band: (lo, hi), each (Ns, T) kW, the ports' bands (3).
        uc_base: (Ns, T) kW, the divisor of (15): ``|P_ref|``, or P_RN where P_ref = 0.
        feas_tol: the tolerance of a plan's feasibility (its worst violation of (4), (8),
            (9)): ``1e-6 * max(P_BN, max P_RN, E_max)``.
    """

    p_u: FloatArray
    band: tuple[FloatArray, FloatArray]
    uc_base: FloatArray
    feas_tol: float


@dataclass(frozen=True, eq=False)
class MmpcResult:
    """The solved plan and its post-processing (11)-(15).

    Attributes:
        p_r: (Ns, T) kW, R-port powers (for a slave, the given ones).
        p_b: (T,) kW, buffer power, > 0 discharging.
        e_ref: (T,) kWh, buffer energy at the end of each interval, by (6)-(7); for a
            feasible plan snapped into [e_min, e_max] (solver round-off, about 1e-8 kWh).
        j: (Ns, T) kW, band violations (3).
        objective: value of (2) as printed (master: sum omega J^2; slave: sum mismatch^2).
        objective_tie_break: value of the tie-break term (0 for a slave).
        uc: (Ns,) uncomfortable index (15).
        t_a: 0-based interval at which E_ref first reaches a bound (14), or None.
        t_b: 0-based interval of (13), or None.
        branch: ``"min"``, ``"max"`` or None: which bound t_a reached.
        delta_e_res: kWh, (13) (0 without t_a).
        delta_e_sh: kWh, (12) (>= 0 on the E_min branch, <= 0 on the E_max branch).
        me_ref: (T,) kWh, the shifted reference (11).
        p_u: (T,) kW, U-layer power by (5) as corrected in SPEC-NOTES.
        balance_residual: (T,) kW, ``sum P_R + P_B + P_U``; 0 for a master, what load
            control must cover for a slave.
        max_violation: worst constraint violation of (8)-(9) and of (4) for a master, in kW
            or kWh (0 when feasible).
        success: the solver converged and the plan is feasible.
        message: the solver's word, or what is wrong.
        method: ``"ga"`` or ``"exact"``.
        solve_time_s: s, wall time of the solve.
        n_evaluations: objective evaluations (GA) or solver iterations (exact).
    """

    p_r: FloatArray
    p_b: FloatArray
    e_ref: FloatArray
    j: FloatArray
    objective: float
    objective_tie_break: float
    uc: FloatArray
    t_a: int | None
    t_b: int | None
    branch: str | None
    delta_e_res: float
    delta_e_sh: float
    me_ref: FloatArray
    p_u: FloatArray
    balance_residual: FloatArray
    max_violation: float
    success: bool
    message: str
    method: str
    solve_time_s: float = 0.0
    n_evaluations: int = 0
    extras: dict[str, object] = field(default_factory=dict)

    @property
    def total_objective(self) -> float:
        """The function both solvers minimise: (2) plus the tie-break term."""
        return self.objective + self.objective_tie_break


# ----------------------------------------------------------------------------- formulas


def port_band(p_ref: ArrayLike, alpha: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The permitted band of each port, (3): ``[(1-alpha) P_ref, (1+alpha) P_ref]`` sorted.

    Args:
        p_ref: (Ns, T) kW (leading axes: batches).
        alpha: (Ns,).

    Returns:
        (lo, hi), each (Ns, T) kW.
    """
    p_ref = np.asarray(p_ref, dtype=float)
    a = np.asarray(alpha, dtype=float)[..., None]  # (leading axes: batches of problems)
    b1, b2 = (1.0 - a) * p_ref, (1.0 + a) * p_ref
    return np.minimum(b1, b2), np.maximum(b1, b2)


def band_violation(
    p_r: ArrayLike, p_ref: ArrayLike, alpha: ArrayLike,
    band: tuple[FloatArray, FloatArray] | None = None,
) -> FloatArray:  # fmt: skip
    """J of (3): how far each port power lies outside its band; > 0 is a shortage.

    Args:
        band: the band :func:`port_band` gives for ``p_ref`` and ``alpha``, where the
            caller has it already (:meth:`MmpcProblem.terms`).

    Returns:
        (Ns, T) kW, ``P_R - clip(P_R, lo, hi)``.
    """
    p_r = np.asarray(p_r, dtype=float)
    lo, hi = port_band(p_ref, alpha) if band is None else band
    return p_r - p_r.clip(lo, hi)


def u_layer_power(p_u_var: ArrayLike, p_ref: ArrayLike) -> FloatArray:
    """P_U of (5), corrected (SPEC-NOTES): ``p_u_var - sum_i P_Ri^ref``.

    With a perfect forecast and ``P_R = P_ref`` the balance (4) gives ``P_B = 0``.
    Leading axes of ``p_ref`` (..., Ns, T) and ``p_u_var`` (..., T) are batches.
    """
    return np.asarray(p_u_var, dtype=float) - np.asarray(p_ref, dtype=float).sum(axis=-2)


def buffer_power_from_balance(p_r: ArrayLike, p_u: ArrayLike) -> FloatArray:
    """P_B from the balance (4): ``-(sum_i P_Ri + P_U)``, kW."""
    return -(np.asarray(p_r, dtype=float).sum(axis=-2) + np.asarray(p_u, dtype=float))


def buffer_drain(p_b: ArrayLike, eta_ch: float, eta_dis: float) -> FloatArray:
    """kW: the energy per hour a buffer power takes from the store, (6)-(7):
    ``max(P_B, 0) / eta_dis + min(P_B, 0) * eta_ch`` (> 0 discharging)."""
    p_b = np.asarray(p_b, dtype=float)
    return np.maximum(p_b, 0.0) / eta_dis + np.minimum(p_b, 0.0) * eta_ch


def energy_trajectory(
    p_b: ArrayLike, e_init: float, dt_h: float, eta_ch: float, eta_dis: float
) -> FloatArray:
    """Buffer energy at the end of each interval, (6)-(7).

    ``E(k) = E(k-1) - dt*max(P_B,0)/eta_dis - dt*min(P_B,0)*eta_ch``, ``E(-1) = e_init``.

    Args:
        p_b: (..., T) kW, > 0 discharging; leading axes are batches.
        e_init: kWh (scalar or broadcastable to the leading axes).

    Returns:
        (..., T) kWh.
    """
    drain = buffer_drain(p_b, eta_ch, eta_dis)
    if type(e_init) is float:  # (the same subtraction, without the scalar's array)
        return e_init - dt_h * drain.cumsum(axis=-1)
    return np.asarray(e_init, dtype=float)[..., None] - dt_h * drain.cumsum(axis=-1)


def objective_terms(problem: MmpcProblem, p_r: ArrayLike, p_b: ArrayLike) -> tuple[float, float]:
    """(2) as printed, and the tie-break term, for a plan.

    Returns:
        (objective, tie_break_term).
    """
    p_r = np.asarray(p_r, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    if problem.role == "slave":
        mismatch = p_r.sum(axis=0) + p_b + u_layer_power(problem.p_u_var, problem.p_ref)
        return float(np.sum(mismatch**2)), 0.0
    return _master_terms(problem, p_r, band_violation(p_r, problem.p_ref, problem.alpha))


def _master_terms(problem: MmpcProblem, p_r: FloatArray, j: FloatArray) -> tuple[float, float]:
    """A master's (2) and tie-break term of :func:`objective_terms` from its plan's ports
    ``p_r`` (Ns, T) kW and their band violations ``j`` (Ns, T) kW (3)."""
    w = problem.omega[:, None]
    dev = p_r - problem.p_ref
    return float((w * j**2).sum()), float(problem.tie_break * (w * dev**2).sum())


def finish_plan(
    problem: MmpcProblem,
    p_r: ArrayLike,
    p_b: ArrayLike,
    *,
    method: str,
    solver_ok: bool,
    solver_message: str,
    solve_time_s: float,
    n_evaluations: int,
    extras: dict[str, object] | None = None,
) -> MmpcResult:
    """Everything that follows a plan, computed once for either method.

    Energy by (6)-(7), J by (3), (2), feasibility of (4), (8), (9), the shift (11)-(14) and
    UC (15).  What depends on the problem alone (P_U, the bands, UC's divisor, the
    feasibility tolerance) is the problem's :meth:`~MmpcProblem.terms`, computed once.
    """
    p_r = np.array(p_r, dtype=float)
    p_b = np.array(p_b, dtype=float)
    terms = problem.terms()
    p_u = terms.p_u.view()  # (a view of the kept array: read-only for good)
    e_ref = energy_trajectory(p_b, problem.e_init, problem.dt_h, problem.eta_ch, problem.eta_dis)
    j = band_violation(p_r, problem.p_ref, problem.alpha, band=terms.band)
    residual = p_r.sum(axis=0) + p_b + p_u
    # objective_terms(problem, p_r, p_b), from the J and the balance just computed
    obj, tie = (
        (float(_sum(residual**2)), 0.0) if problem.role == "slave"
        else _master_terms(problem, p_r, j)
    )  # fmt: skip
    # The worst violations: max(x - c) is x.max() - c (a rounded subtraction never
    # reverses an order), floored at 0 as max(..., initial=0.0) would.
    violations = [
        max(float(_max(e_ref)) - problem.e_max, 0.0),
        max(problem.e_min - float(_min(e_ref)), 0.0),
        max(float(_max(np.abs(p_b))) - problem.p_bn, 0.0),
    ]
    if problem.role == "master":
        violations.append(float((np.abs(p_r) - problem.p_rn[:, None]).max(initial=0.0)))
        violations.append(float(_max(np.abs(residual))))
    max_violation = max(violations)
    feasible = max_violation <= terms.feas_tol
    if feasible:
        # Solver round-off (about 1e-8 kWh) can leave E_ref a hair outside (8); snap it, so
        # that E_ref(0) is always a valid next period's E_init.
        e_ref = e_ref.clip(problem.e_min, problem.e_max)
    message = solver_message
    if not feasible:
        message += f"; plan infeasible: worst violation {max_violation:.3g}"
    shift = buffer_shift(
        e_ref,
        j,
        e_min=problem.e_min,
        e_max=problem.e_max,
        dt_h=problem.dt_h,
        eta_ch=problem.eta_ch,
        eta_dis=problem.eta_dis,
        tol_kwh=problem.bound_tol,
    )
    uc = uncomfortable_index(j, problem.p_ref, problem.p_rn, base=terms.uc_base)
    for a in (p_r, p_b, e_ref, j, uc, residual, shift.me_ref, p_u):
        a.setflags(write=False)
    return _result({
        "p_r": p_r, "p_b": p_b, "e_ref": e_ref, "j": j, "objective": obj,
        "objective_tie_break": tie, "uc": uc, "t_a": shift.t_a, "t_b": shift.t_b,
        "branch": shift.branch, "delta_e_res": shift.delta_e_res,
        "delta_e_sh": shift.delta_e_sh, "me_ref": shift.me_ref, "p_u": p_u,
        "balance_residual": residual, "max_violation": max_violation,
        "success": bool(solver_ok and feasible), "message": message, "method": method,
        "solve_time_s": solve_time_s, "n_evaluations": n_evaluations,
        "extras": dict(extras or {}),
    })  # fmt: skip


# (the reductions themselves, without the array methods' Python wrappers: the same bits)
_sum, _max, _min = np.add.reduce, np.maximum.reduce, np.minimum.reduce


def _feasibility_tol(p_bn: float, p_rn_max: float, e_max: float) -> float:
    """How far a plan may violate (4), (8), (9) and still count as feasible (round-off):
    ``1e-6 * max(P_BN, max P_RN, E_max)``."""
    return 1e-6 * max(p_bn, p_rn_max, e_max)


def _result(values: dict[str, object]) -> MmpcResult:
    """An :class:`MmpcResult` of every field's value, as its constructor would make it (a
    frozen dataclass's ``__init__`` sets its 22 fields one call each)."""
    res = object.__new__(MmpcResult)
    res.__dict__.update(values)
    return res


def finish_plans(
    problems: Sequence[MmpcProblem],
    plans: Sequence[tuple[ArrayLike, ArrayLike]],
    *,
    method: str,
    messages: Sequence[str],
    infos: Sequence[dict[str, object]],
    solve_time_s: float = 0.0,
) -> list[MmpcResult]:
    """:func:`finish_plan` of each problem's plan ``(p_r, p_b)`` (each solver-ok, with no
    evaluations), bit for bit: slaves' plans in batches (:func:`batch_groups`), one pass of
    numpy calls on their stacked arrays, the same formulas called with a leading batch
    axis; the others one by one.

    Where the stacked arrays' memory layout could change a sum's order (NumPy sums a
    contiguous run of 8 or more values pairwise, others one after the other), a batch
    holds only what cannot: sums over fewer than 8 ports, and a row's own (T,) vectors.
    A plan whose J (3) is not 0 everywhere (its UC (15) and shift (12) sum J over (Ns, T)
    in its own layout) and a master's plan (its tie-break term sums over (Ns, T)) are
    finished one by one (of a 1,000-GER run's plans, about 0.1 % and 10 %).  The plan's P_R
    is a copy of its own, as finish_plan's; a row's other arrays are views of its batch's,
    read-only."""
    out: list[MmpcResult | None] = [None] * len(problems)

    def alone(i: int) -> None:
        out[i] = finish_plan(problems[i], plans[i][0], plans[i][1], method=method,
                             solver_ok=True, solver_message=messages[i],
                             solve_time_s=solve_time_s, n_evaluations=0, extras=infos[i])  # fmt: skip

    for key, rows in batch_groups(problems).items():
        if key[0] != "slave":
            for i in rows:
                alone(i)
            continue
        probs = [problems[i] for i in rows]
        st = _Stacked(probs)
        p_r = st.pad([plans[i][0] for i in rows])  # (B, Ns, T)
        p_b = np.array([plans[i][1] for i in rows], dtype=float)  # (B, T)
        p_u = u_layer_power(st.p_u_var, st.p_ref)
        e_ref = energy_trajectory(p_b, st.e_init, st.dt_h, st.eta_ch, st.eta_dis)
        done = finish_slaves(probs, st, p_r, p_b, p_u, e_ref, [plans[i][0] for i in rows],
                             [messages[i] for i in rows], [infos[i] for i in rows],
                             method=method, solve_time_s=solve_time_s)  # fmt: skip
        for i, res in zip(rows, done, strict=True):
            if res is None:
                alone(i)
            else:
                out[i] = res
    return out  # type: ignore[return-value]


def finish_slaves(
    probs: Sequence[MmpcProblem],
    st: _Stacked,
    p_r: FloatArray,
    p_b: FloatArray,
    p_u: FloatArray,
    e_ref: FloatArray,
    own_p_r: Sequence[ArrayLike],
    messages: Sequence[str],
    infos: Sequence[dict[str, object]],
    *,
    method: str,
    solve_time_s: float,
) -> list[MmpcResult | None]:
    """:func:`finish_plans` of one batch of slaves, from their stacked arrays: ``st``
    (:class:`_Stacked` of ``probs``), the plans' ``p_r`` (B, Ns, T) padded as ``st`` pads
    its ports, ``p_b`` (B, T), their P_U (B, T) and the energy ``e_ref`` (B, T) of ``p_b``
    by (6)-(7) (a new array: its feasible rows are clipped in place); ``own_p_r`` each
    plan's own P_R (its copy is the result's).  A caller that has these arrays already
    (the decoupled plans: :class:`~ger_abm.control.lagrange.DecoupledBatch`, in
    :func:`~ger_abm.control.mmpc.solve_closed_forms`) builds none of them twice.  None
    for a plan whose J (3) is not 0 everywhere: :func:`finish_plan` finishes it."""
    j = band_violation(p_r, st.p_ref, st.alpha, band=port_band(st.p_ref, st.alpha))
    j_zero = ~np.any(j != 0.0, axis=(-2, -1))  # (a padded port's J is +0.0)
    residual = p_r.sum(axis=-2) + p_b + p_u
    obj = _sum(residual**2, axis=-1)
    # the worst violations of each row, as finish_plan takes them
    viol = [_max(e_ref, axis=-1) - st.e_max[:, 0], st.e_min[:, 0] - _min(e_ref, axis=-1),
            _max(np.abs(p_b), axis=-1) - st.p_bn[:, 0]]  # fmt: skip
    worst = [max(max(a, 0.0), max(b, 0.0), max(c, 0.0))
             for a, b, c in zip(*(v.tolist() for v in viol), strict=True)]  # fmt: skip
    # each row's terms().feas_tol, without the rest of its terms
    feasible = np.array([w_ <= _feasibility_tol(p.p_bn, float(_max(p.p_rn)), p.e_max)
                         for w_, p in zip(worst, probs, strict=True)])  # fmt: skip
    for b in np.flatnonzero(feasible).tolist():  # each row's clip with its own scalars:
        pr = probs[b]  # (NumPy's clip picks a zero's sign by its loop, not its bounds')
        e_ref[b] = e_ref[b].clip(pr.e_min, pr.e_max)
    # the shift: no row reaches a bound but those whose extremes do (buffer_shift's
    # test); those go through buffer_shift itself
    tol = st.bound_tol
    hit = (np.fmin.reduce(e_ref, axis=-1) <= (st.e_min + tol)[:, 0]) | (
        np.fmax.reduce(e_ref, axis=-1) >= (st.e_max - tol)[:, 0])
    me_ref = e_ref.copy()
    for a in (p_b, e_ref, j, residual, me_ref, p_u):
        a.setflags(write=False)
    objs = obj.tolist()
    out: list[MmpcResult | None] = [None] * len(probs)
    for b, pr in enumerate(probs):
        if not j_zero[b]:
            continue
        n = st.ns[b]  # (its own ports: a padded slave's first n)
        j_b = j[b, :n]
        if hit[b]:
            sh = buffer_shift(e_ref[b], j_b, e_min=pr.e_min, e_max=pr.e_max, dt_h=pr.dt_h,
                              eta_ch=pr.eta_ch, eta_dis=pr.eta_dis, tol_kwh=pr.bound_tol)  # fmt: skip
            sh.me_ref.setflags(write=False)
            t_a, t_b, branch, res_, sh_, me = (sh.t_a, sh.t_b, sh.branch, sh.delta_e_res,
                                                sh.delta_e_sh, sh.me_ref)  # fmt: skip
        else:
            t_a, t_b, branch, res_, sh_, me = None, None, None, 0.0, 0.0, me_ref[b]
        message = messages[b]
        if not feasible[b]:
            message += f"; plan infeasible: worst violation {worst[b]:.3g}"
        p_r_b = np.array(own_p_r[b], dtype=float)  # finish_plan's copy, its layout
        p_r_b.setflags(write=False)
        uc = np.zeros(n)  # (15) of J = 0
        uc.setflags(write=False)
        out[b] = _result({
            "p_r": p_r_b, "p_b": p_b[b], "e_ref": e_ref[b], "j": j_b,
            "objective": objs[b], "objective_tie_break": 0.0, "uc": uc,
            "t_a": t_a, "t_b": t_b, "branch": branch, "delta_e_res": res_,
            "delta_e_sh": sh_, "me_ref": me, "p_u": p_u[b],
            "balance_residual": residual[b], "max_violation": worst[b],
            "success": bool(feasible[b]), "message": message, "method": method,
            "solve_time_s": solve_time_s, "n_evaluations": 0, "extras": dict(infos[b]),
        })  # fmt: skip
    return out


class _Stacked:
    """The fields of problems of one role and horizon, stacked: arrays (B, ...) and
    scalars (B, 1), so that each broadcasts against its row's (B, T) as the scalar against
    (T,).  Slaves of fewer ports than the most are padded with ports of -0.0 (P_ref and the
    given powers; alpha 0, P_RN 1): adding -0.0 leaves every sum over the ports as it was,
    to the bit, and the padded ports' own values are not read.  Masters are not padded
    (:func:`batch_groups`: their (Ns, T) sums run over all Ns * T values at once)."""

    def __init__(self, probs: Sequence[MmpcProblem]) -> None:
        ns = max(p.p_ref.shape[0] for p in probs)
        t = probs[0].p_ref.shape[1]
        b = len(probs)
        self.ns = [p.p_ref.shape[0] for p in probs]
        if all(n == ns for n in self.ns):
            self.p_ref = np.array([p.p_ref for p in probs])
            self.alpha = np.array([p.alpha for p in probs])
            self.p_rn = np.array([p.p_rn for p in probs])
            given = [p.p_r_given for p in probs]
            self.given = None if given[0] is None else np.array(given)
        else:
            self.p_ref = np.full((b, ns, t), -0.0)
            self.alpha = np.zeros((b, ns))
            self.p_rn = np.ones((b, ns))
            self.given = np.full((b, ns, t), -0.0)
            for k, p in enumerate(probs):
                n = self.ns[k]
                self.p_ref[k, :n] = p.p_ref
                self.alpha[k, :n] = p.alpha
                self.p_rn[k, :n] = p.p_rn
                self.given[k, :n] = p.p_r_given
        self.p_u_var = np.array([p.p_u_var for p in probs])
        col = np.array([(p.e_init, p.e_min, p.e_max, p.p_bn, p.eta_ch, p.eta_dis, p.dt_h,
                         p.tie_break, p.bound_tol) for p in probs], dtype=float).T[:, :, None]  # fmt: skip
        (self.e_init, self.e_min, self.e_max, self.p_bn, self.eta_ch, self.eta_dis, self.dt_h,
         self.tie_break, self.bound_tol) = col  # fmt: skip
        self.e_init = self.e_init[:, 0]  # (B,): energy_trajectory adds its axis

    def take(self, idx: np.ndarray) -> _Stacked:
        """The stack of the problems ``idx`` (indices of its rows), padded as this one is
        (a padded port adds -0.0 to a sum, whatever the width)."""
        out = object.__new__(_Stacked)
        out.ns = [self.ns[b] for b in idx.tolist()]
        for name in ("p_ref", "alpha", "p_rn", "given", "p_u_var", "e_init", "e_min", "e_max",
                     "p_bn", "eta_ch", "eta_dis", "dt_h", "tie_break", "bound_tol"):
            a = getattr(self, name)
            setattr(out, name, None if a is None else a[idx])
        return out

    def pad(self, arrays: Sequence[ArrayLike]) -> FloatArray:
        """(B, Ns, T) of one (n_b, T) array per problem, padded as the ports are."""
        if all(n == self.p_ref.shape[1] for n in self.ns):
            return np.array(arrays, dtype=float)
        out = np.full(self.p_ref.shape, -0.0)
        for k, a in enumerate(arrays):
            out[k, : self.ns[k]] = a
        return out


#: ports from which NumPy may sum a problem's ports pairwise, in an order its memory
#: layout decides (8 values: its pairwise summation's block); batches hold fewer
_PAIRWISE_FROM = 8


def batch_groups(problems: Sequence[MmpcProblem]) -> dict[tuple[object, ...], list[int]]:
    """The problems' indices by what a batch of them shares: a slave's role and horizon (its
    ports padded), a master's role and shape; a problem of 8 ports or more alone (key
    ``("alone", index)``: its sums over the ports follow its own memory layout)."""
    groups: dict[tuple[object, ...], list[int]] = {}
    for i, pr in enumerate(problems):
        ns, t = pr.p_ref.shape
        if ns >= _PAIRWISE_FROM:
            key: tuple[object, ...] = ("alone", i)
        else:
            key = ("slave", t) if pr.role == "slave" else ("master", ns, t)
        groups.setdefault(key, []).append(i)
    return groups


def nominal_plan(problem: MmpcProblem, message: str = "nominal plan") -> MmpcResult:
    """The plan to carry out when no solve has succeeded yet: every port at its reference
    (a slave's as given), within its rating (9), and the buffer taking the balance (4)
    within its rating (8); ``success`` says whether that plan is feasible.
    """
    given = problem.p_ref if problem.p_r_given is None else problem.p_r_given
    p_r = np.clip(given, -problem.p_rn[:, None], problem.p_rn[:, None])
    p_u = u_layer_power(problem.p_u_var, problem.p_ref)
    p_b = np.clip(buffer_power_from_balance(p_r, p_u), -problem.p_bn, problem.p_bn)
    return finish_plan(problem, p_r, p_b, method="nominal", solver_ok=True,
                       solver_message=message, solve_time_s=0.0, n_evaluations=0)  # fmt: skip


def shifted_plan(previous: MmpcResult | ArrayLike, steps: int = 1) -> FloatArray:
    """A previous period's buffer-power plan rolled by ``steps`` intervals, last value held.

    This is the warm start of the next period's GA: the horizon rolls every 15 min.
    """
    p_b = previous.p_b if isinstance(previous, MmpcResult) else np.asarray(previous, float)
    if steps <= 0:
        return np.array(p_b, dtype=float)
    return np.concatenate([p_b[steps:], np.repeat(p_b[-1:], min(steps, p_b.size))])
