"""The exact MMPC solve: the convex QP of SPEC-NOTES, solved by Clarabel, made exact.

:func:`solve_exact` first tries the closed forms of :mod:`ger_abm.control.lagrange` (most
of a network run's problems: the optimum without the energy bounds where it meets them, or
a taut string through them), each returned only with a Lagrangian bound that proves it,
and near E_max the branch and bound below with a taut string at every node (a slave's,
:func:`ger_abm.control.lagrange.slave_branch_and_bound`; a master's tie-break stage where
every port can stay in its band, :func:`ger_abm.control.lagrange.master_branch_and_bound`);
the QPs below solve the rest.

Why Clarabel: it is an interior-point solver for convex QPs and second-order cones with a
plain ``min 1/2 x'Px + q'x  s.t.  Ax + s = b, s in K`` interface over scipy sparse
matrices, a wheel on PyPI with no system dependencies, and iterates to 1e-8 relative
accuracy in about a millisecond at the paper's size -- the same yardstick accuracy at
network size.  Its right-hand side ``b`` can be updated in place, which the branch and
bound below uses for every node.  HiGHS's QP interface has no cones (the hull relaxation
needs them) and OSQP (first-order) converges to lower accuracy, which would blur the GA's
gap measurement.

The split QP (powers in per-unit of ``base = max(P_RN, P_BN)``, energy in base-hours):

* master, variables ``[P_R (Ns*T), y (Ns*T), d (T), c (T), E (T)]``: ``y`` is the nearest
  point of the band (3), so ``J = P_R - y`` at the optimum and (2) is
  ``sum_i omega_i sum_k (P_R - y)^2``, with ``lo <= y <= hi``; the balance (4)
  ``sum_i P_R + d - c = -P_U`` as an equality; ``|P_R| <= P_RN`` (9); the buffer split
  into discharge ``d`` and charge ``c``, ``0 <= d, c <= P_BN``; the energy (6)-(7) as the
  sparse recursion ``E(k) = E(k-1) - dt (d/eta_dis - eta_ch c)``, ``E(-1) = E_init``; and
  ``E_min <= E <= E_max`` (8).
* slave, variables ``[d, c, E]``: ``min sum (sum_i P_R + d - c + P_U)^2``, the same buffer.

The split is exact whenever charge and discharge are not both needed in one interval.
When E_max binds, the relaxation may charge and discharge at once to burn energy, which
the real buffer cannot do.  Then the split QP with every interval's direction fixed (a
zero cap in ``b``) gives a feasible incumbent, and branch and bound on the directions
proves it, with the bounds of a second relaxation, the convex hull of each interval's two
modes (:func:`_hull_model`, one rotated second-order cone per interval and mode): it
cannot burn energy for free and is tight, or within 0.1 %, on most instances of
``benchmarks/bench_control.py`` (at 24 intervals the tree stays at a handful of nodes;
at 96, a gap spread over many intervals can take tens of solves).  A tiny
throughput cost ``mu (d + c)`` in the hull keeps it from mixing the modes where (2) is
indifferent, which would mislead the branching; every bound is the solver's dual
objective less the most that term can add (:data:`_MU_SLACK_KW2`).

The master's optimum is lexicographic, in two stages:

1. (2) alone is minimised and proven optimal (relative gap ``gap_rel``, absolute
   ``gap_abs`` kW^2).  (2) is flat inside the bands, so this stage leaves the in-band
   ports undetermined.
2. The tie-break ``sum_i omega_i (P_R - P_ref)^2`` is minimised with every J held at
   stage 1's values (so (2) keeps its proven value exactly): a QP of the same shape, its
   directions from its own relaxation or from stage 1, whichever is better (at most three
   QPs, no tree).  A port stays on its reference unless the buffer cannot follow.

Weighting both terms into one objective instead (``(2) + eps x tie-break``, as the GA does)
makes the proof chase the tie-break: the relaxation then burns energy to keep the ports on
their references even when every band is met, and the branch and bound spent hundreds of
QPs (0.1-1 s) proving a term that is not (2).  The plan's ``P_B = d - c`` is re-checked
through the true recursion (6)-(7) in :func:`ger_abm.control.problem.finish_plan`.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import clarabel
import numpy as np
from scipy import sparse

from ger_abm.control.lagrange import (
    decoupled_plan,
    master_branch_and_bound,
    master_plan,
    slave_branch_and_bound,
    slave_plan,
)
from ger_abm.control.problem import (
    MmpcProblem,
    band_violation,
    buffer_power_from_balance,
)
from ger_abm.errors import ConfigError

if TYPE_CHECKING:
    from ger_abm.control._checks import FloatArray

#: kW^2: the most the throughput term mu (d + c) adds to any plan (see :func:`_mu`); it stays
#: below the default gap_abs, so the bounds can subtract it and still prove a zero optimum.
_MU_SLACK_KW2 = 2.5e-4
_OVERLAP_KW = 1e-5
#: kW: stage 1's band violations J below this count as 0 (inside the band) in stage 2.
_J_ZERO_KW = 1e-6


def _base(problem: MmpcProblem) -> float:
    """kW: the per-unit base of every model, ``max(P_RN, P_BN)``."""
    return max(float(problem.p_rn.max()), problem.p_bn)


def _settings(max_iter: int) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = max_iter
    s.tol_gap_abs = 1e-10
    s.tol_gap_rel = 1e-10
    s.tol_feas = 1e-10
    s.presolve_enable = False  # keeps the solver's data updatable between B&B nodes
    # Iterative refinement stays on: without it a QP is 40 % faster (0.6 against 1.0 ms),
    # but a review's differential test found a "Solved" plan 3e-3 kWh outside its bounds
    # (and a bound 0.5 kW^2 too low), and cone programs stall.
    s.iterative_refinement_enable = True
    return s


class _Rows:
    """Constraint rows ``A x + s = b`` gathered as COO triplets (fast to assemble).

    With ``terms=False`` only the right-hand sides are kept (a model whose matrices a
    :class:`SolverCache` already holds needs only its new ``b``)."""

    def __init__(self, terms: bool = True) -> None:
        self.terms = terms
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.rhs: list[np.ndarray] = []
        self.m = 0

    def add(self, rhs: np.ndarray, *terms: tuple[np.ndarray, float | np.ndarray]) -> np.ndarray:
        """Rows ``sum_terms coef * x[cols] (+ s) = rhs``, one row per entry of ``rhs``.

        Each term is (cols, coef): ``cols`` has one column per row; ``coef`` a scalar or
        one value per row.  Returns the rows' indices.
        """
        rhs = np.asarray(rhs, dtype=float)
        idx = self.m + np.arange(rhs.size)
        for cols, coef in terms if self.terms else ():
            self.rows.append(idx)
            self.cols.append(np.asarray(cols))
            self.vals.append(np.broadcast_to(np.asarray(coef, dtype=float), rhs.shape))
        self.rhs.append(rhs)
        self.m += rhs.size
        return idx

    def add_terms(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
        """Terms of rows already added (rows' indices as :meth:`add` returned them)."""
        if self.terms:
            self.rows.append(rows)
            self.cols.append(cols)
            self.vals.append(vals)

    def triplets(self, offset: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, vals) of every term, rows shifted by ``offset``."""
        if not self.rows:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0)
        return (
            np.concatenate(self.rows) + offset,
            np.concatenate(self.cols),
            np.concatenate(self.vals),
        )


def _csc(
    rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]
) -> sparse.csc_matrix:
    """The CSC matrix of COO triplets, duplicates summed and explicit zeros kept.

    The same arrays as ``sparse.csc_matrix((vals, (rows, cols)), shape)`` (a differential
    test holds them equal), built in numpy: scipy's COO route costs ~0.4 ms a matrix in
    index-dtype checks and conversions, about a quarter of a small QP's solve.
    """
    order = np.lexsort((rows, cols))  # by column, then row (stable)
    r, c, v = rows[order], cols[order], vals[order].astype(float)
    if r.size > 1:
        new = np.empty(r.size, dtype=bool)
        new[0] = True
        np.not_equal(r[1:], r[:-1], out=new[1:])
        new[1:] |= c[1:] != c[:-1]
        if not new.all():
            starts = np.flatnonzero(new)
            v, r, c = np.add.reduceat(v, starts), r[starts], c[starts]
    indptr = np.zeros(shape[1] + 1, dtype=np.int32)
    np.cumsum(np.bincount(c, minlength=shape[1]), out=indptr[1:])
    return sparse.csc_matrix((v, r.astype(np.int32), indptr), shape=shape)


def _stacked(
    n_vars: int, *blocks: _Rows | tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> tuple[sparse.csc_matrix, np.ndarray]:
    """``A`` and ``b`` of row blocks stacked in order (``_Rows`` or (rows, cols, vals, rhs))."""
    parts, rhs, m = [], [], 0
    for block in blocks:
        if isinstance(block, _Rows):
            r, c, v = block.triplets(m)
            b = np.concatenate(block.rhs) if block.rhs else np.zeros(0)
        else:
            r, c, v, b = block
            r = r + m
        parts.append((r, c, v))
        rhs.append(b)
        m += b.size
    rows, cols, vals = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return _csc(rows, cols, vals, (m, n_vars)), np.concatenate(rhs)


@dataclass
class _Model:
    """One QP (or QP with cones) in Clarabel's form, with the rows of the buffer caps."""

    p_mat: sparse.csc_matrix  # upper triangle only, as Clarabel takes it
    q: np.ndarray
    a: sparse.csc_matrix
    b: np.ndarray
    cones: list[object]
    const: float  # objective constant, base units
    cap_d: np.ndarray  # rows of d <= P_BN
    cap_c: np.ndarray  # rows of c <= P_BN
    d: np.ndarray  # columns of d
    c: np.ndarray  # columns of c
    lam_lo: np.ndarray | None = None  # hull only: rows of -lam <= -lb
    lam_hi: np.ndarray | None = None  # hull only: rows of lam <= ub
    mu: float = 0.0  # weight of the throughput term mu (d + c) (the hull's; 0 split)
    scale: float = 1.0  # the objective's factor: q' x is scale x the cost in base units
    floor_d: np.ndarray | None = None  # split only: rows of -d <= 0
    floor_c: np.ndarray | None = None  # split only: rows of -c <= 0


def _buffer_rows(
    problem: MmpcProblem, eq: _Rows, ineq: _Rows, d: np.ndarray, c: np.ndarray, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Energy recursion (6)-(7), bounds (8) and the buffer's rating; returns the cap rows
    (d <= P_BN, c <= P_BN) and the floor rows (-d <= 0, then -c <= 0)."""
    t = problem.horizon
    start, (e_hi, e_lo, floors, bn, _) = _buffer_rhs(problem)
    eq.add(  # E(k) - E(k-1) + dt (d / eta_dis - eta_ch c) = 0, E(-1) = E_init
        start,
        (e, 1.0),
        (d, problem.dt_h / problem.eta_dis),
        (c, -problem.dt_h * problem.eta_ch),
    )
    eq.add_terms(eq.m - t + np.arange(1, t), e[:-1], np.full(t - 1, -1.0))
    ineq.add(e_hi, (e, 1.0))
    ineq.add(e_lo, (e, -1.0))
    floor = ineq.add(floors, (np.concatenate([d, c]), -1.0))
    return ineq.add(bn, (d, 1.0)), ineq.add(bn, (c, 1.0)), floor


def _buffer_rhs(problem: MmpcProblem) -> tuple[np.ndarray, list[np.ndarray]]:
    """The right-hand sides (base units) of :func:`_buffer_rows`' rows: the recursion's
    (T,) (``E_init`` in its first), and the inequalities' in their order: ``E_max`` (T,),
    ``-E_min`` (T,), the floors (2T,) and the caps ``P_BN`` of d and of c (T,) each."""
    t = problem.horizon
    base = _base(problem)
    start = np.zeros(t)
    start[0] = problem.e_init / base
    bn = np.full(t, problem.p_bn / base)
    e_hi, e_lo = np.full(t, problem.e_max / base), np.full(t, -problem.e_min / base)
    return start, [e_hi, e_lo, np.zeros(2 * t), bn, bn]


def _qp_model(
    problem: MmpcProblem,
    p_mat: sparse.csc_matrix | None,
    q: np.ndarray,
    const: float,
    eq: _Rows,
    ineq: _Rows,
    d: np.ndarray,
    c: np.ndarray,
    e: np.ndarray,
    like: _Model | None = None,
) -> _Model:
    """A split QP: the role's rows ``eq``/``ineq`` plus the buffer's, caps last.

    With ``like`` (a model of the same structure, :func:`_structure`), ``eq``/``ineq``
    hold only right-hand sides and the matrices are ``like``'s."""
    if like is not None:  # its rows are like's; only b is new (no terms, no indices)
        start, buffer_ineq = _buffer_rhs(problem)
        b = np.concatenate([*eq.rhs, start, *ineq.rhs, *buffer_ineq])
        return _Model(like.p_mat, q, like.a, b, like.cones, const, like.cap_d, like.cap_c,
                      d, c, floor_d=like.floor_d, floor_c=like.floor_c)  # fmt: skip
    n_vars = q.size
    cap_d, cap_c, floor = _buffer_rows(problem, eq, ineq, d, c, e)
    a, b = _stacked(n_vars, eq, ineq)
    assert p_mat is not None
    return _Model(
        p_mat,
        q,
        a,
        b,
        [clarabel.ZeroConeT(eq.m), clarabel.NonnegativeConeT(ineq.m)],
        const,
        cap_d + eq.m,
        cap_c + eq.m,
        d,
        c,
        floor_d=floor[: d.size] + eq.m,
        floor_c=floor[d.size :] + eq.m,
    )


def _master_model(
    problem: MmpcProblem, *, j_fixed: np.ndarray | None = None, like: _Model | None = None
) -> _Model:
    """The master's split QP.

    Stage 1 (``j_fixed`` None): (2), ``sum omega (P_R - y)^2``.  Stage 2: the tie-break
    ``sum omega (P_R - P_ref)^2`` (without its weight eps: it is the only objective there)
    with ``J = P_R - y`` held at ``j_fixed`` (Ns, T) kW, so (2) keeps stage 1's value.
    ``like``: see :func:`_qp_model`.
    """

    ns, t = problem.n_ports, problem.horizon
    n = ns * t
    base = _base(problem)
    w = np.repeat(problem.omega, t)
    ref = problem.p_ref.ravel() / base
    lo, hi = (v.ravel() / base for v in problem.terms().band)
    rn = np.repeat(problem.p_rn / base, t)
    p_r, y = np.arange(n), np.arange(n, 2 * n)
    d, c, e = (np.arange(2 * n + i * t, 2 * n + (i + 1) * t) for i in range(3))
    n_vars = 2 * n + 3 * t

    q = np.zeros(n_vars)
    if j_fixed is None:  # 1/2 x'Px = omega (P_R - y)^2, upper triangle only
        rows, cols = np.concatenate([p_r, y, p_r]), np.concatenate([p_r, y, y])
        vals = np.concatenate([2 * w, 2 * w, -2 * w])
        const = 0.0
    else:  # omega (P_R - ref)^2
        rows, cols, vals = p_r, p_r, 2 * w
        q[p_r] = -2 * w * ref
        const = float(np.sum(w * ref**2))
    p_mat = None if like is not None else _csc(rows, cols, vals, (n_vars, n_vars))

    eq, ineq = _Rows(like is None), _Rows(like is None)
    p_u = problem.terms().p_u / base
    port_terms = [(p_r[i * t : (i + 1) * t], 1.0) for i in range(ns)]
    eq.add(-p_u, *port_terms, (d, 1.0), (c, -1.0))  # balance (4)
    if j_fixed is not None:
        eq.add(np.asarray(j_fixed, dtype=float).ravel() / base, (p_r, 1.0), (y, -1.0))
    ineq.add(hi, (y, 1.0))
    ineq.add(-lo, (y, -1.0))
    ineq.add(rn, (p_r, 1.0))
    ineq.add(rn, (p_r, -1.0))
    return _qp_model(problem, p_mat, q, const, eq, ineq, d, c, e, like)


def _slave_model(problem: MmpcProblem, like: _Model | None = None) -> _Model:
    """The slave's split QP: the mismatch of its given ports, (2) with omega = 0, gamma = 1.
    ``like``: see :func:`_qp_model`."""

    assert problem.p_r_given is not None
    t = problem.horizon
    base = _base(problem)
    r = problem.p_r_given.sum(axis=0) / base + problem.terms().p_u / base
    d, c, e = (np.arange(i * t, (i + 1) * t) for i in range(3))
    n_vars = 3 * t
    two = np.full(t, 2.0)
    p_mat = None if like is not None else _csc(
        np.concatenate([d, c, d]), np.concatenate([d, c, c]), np.concatenate([two, two, -two]),
        (n_vars, n_vars),
    )  # fmt: skip
    q = np.zeros(n_vars)
    q[d] = 2 * r
    q[c] = -2 * r
    eq, ineq = _Rows(like is None), _Rows(like is None)
    return _qp_model(problem, p_mat, q, float(np.sum(r**2)), eq, ineq, d, c, e, like)


def _mu(problem: MmpcProblem) -> float:
    """The throughput weight mu (per unit): small enough that ``mu (d + c)`` adds at most
    ``_MU_SLACK_KW2`` to a plan, large enough to keep the relaxations from charging and
    discharging at once where (2) is indifferent (with mu = 0, one benchmark instance
    needed 387 solves instead of 5)."""
    base = _base(problem)
    return _MU_SLACK_KW2 / (2 * problem.horizon * (problem.p_bn / base) * base**2)


def _capped(model: _Model, fixed: np.ndarray, bn: float) -> np.ndarray:
    """``b`` with the caps of the fixed intervals set to zero."""
    b = model.b.copy()
    b[model.cap_d] = np.where(fixed == 0, 0.0, bn)  # charge only: d = 0
    b[model.cap_c] = np.where(fixed == 1, 0.0, bn)  # discharge only: c = 0
    return b


#: The hull's objective factor: its cost (2) in base units times this.  In base units a
#: plan's (2) is about 1e-5 (kW^2 / base^2, base ~ 100 kW) against constraints of order 1;
#: there Clarabel stalls (AlmostSolved) with a primal-dual gap of ~3e-7, about 0.01 kW^2,
#: ten times gap_abs, so nodes at the incumbent's cost were never closed and hard instances
#: spent max_nodes (benchmarks/bench_hard_mmpc.py).  Times 1e3 the gap is ~1e-6 kW^2.
_HULL_SCALE = 1e3

#: One entry of a cone's vector z per row: (terms (cols (T,), coef (T,)), const (T,)).
_ZEntry = tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]


def _hull_model(problem: MmpcProblem) -> _Model:
    """The convex hull of each interval's disjunction "discharge only or charge only".

    Every interval's variables are split into a discharge copy, scaled by ``lam`` in
    [0, 1], and a charge copy, scaled by ``1 - lam`` (disjunctive programming; Ceria and
    Soares 1999).  Each copy meets the interval's constraints scaled by its weight and pays
    the perspective of its cost, ``|z|^2 / lam``: a rotated second-order cone
    ``(t + lam, t - lam, 2 z)`` with epigraph ``t``.  Summed, the copies are a point of the
    convex hull of the two modes and their costs a lower bound of the true cost there, so
    this relaxation cannot burn energy for free; at the paper's size it is tight or within
    0.1 % where the split relaxation is not.

    It bounds stage 1, (2); its objective is that bound in base units times
    :data:`_HULL_SCALE` (``scale``).  Fixing an interval's direction sets ``lam`` to 1
    (discharge) or 0 (charge) through the rows ``lam_lo`` / ``lam_hi``.
    """

    ns, t = problem.n_ports, problem.horizon
    master = problem.role == "master"
    n = ns * t if master else 0
    base = _base(problem)
    bn = problem.p_bn / base
    p_u = problem.terms().p_u / base
    p_d, y_d, p_c, y_c = (np.arange(i * n, (i + 1) * n) for i in range(4))
    lam, d, c, e, j_d, j_c = (np.arange(4 * n + i * t, 4 * n + (i + 1) * t) for i in range(6))
    n_vars = 4 * n + 6 * t
    q = np.zeros(n_vars)
    q[d] = q[c] = _mu(problem) * _HULL_SCALE
    q[j_d] = q[j_c] = _HULL_SCALE  # the copies' epigraphs of (2)
    eq, ineq = _Rows(), _Rows()
    if master:
        lo, hi = (v.ravel() / base for v in problem.terms().band)
        rn = np.repeat(problem.p_rn / base, t)
        lam_n = np.tile(lam, ns)  # the interval's weight for each port-interval
        ports_d = [(p_d[i * t : (i + 1) * t], 1.0) for i in range(ns)]
        ports_c = [(p_c[i * t : (i + 1) * t], 1.0) for i in range(ns)]
        eq.add(np.zeros(t), *ports_d, (d, 1.0), (lam, p_u))  # balance (4), discharge copy
        eq.add(-p_u, *ports_c, (c, -1.0), (lam, -p_u))  # balance (4), charge copy
        ineq.add(np.zeros(n), (y_d, 1.0), (lam_n, -hi))  # y_d <= hi lam
        ineq.add(np.zeros(n), (y_d, -1.0), (lam_n, lo))  # y_d >= lo lam
        ineq.add(np.zeros(n), (p_d, 1.0), (lam_n, -rn))  # |P_d| <= P_RN lam
        ineq.add(np.zeros(n), (p_d, -1.0), (lam_n, -rn))
        ineq.add(hi, (y_c, 1.0), (lam_n, hi))  # y_c <= hi (1 - lam)
        ineq.add(-lo, (y_c, -1.0), (lam_n, -lo))  # y_c >= lo (1 - lam)
        ineq.add(rn, (p_c, 1.0), (lam_n, rn))  # |P_c| <= P_RN (1 - lam)
        ineq.add(rn, (p_c, -1.0), (lam_n, rn))
    _buffer_rows(problem, eq, ineq, d, c, e)
    ineq.add(np.zeros(t), (d, 1.0), (lam, -bn))  # d <= P_BN lam
    ineq.add(np.full(t, bn), (c, 1.0), (lam, bn))  # c <= P_BN (1 - lam)
    lam_lo = ineq.add(np.zeros(t), (lam, -1.0))
    lam_hi = ineq.add(np.ones(t), (lam, 1.0))

    zeros = np.zeros(t)

    def j_entries(discharge: bool) -> list[_ZEntry]:
        """z of (2): sqrt(omega) (P_m - y_m) per port, or a slave's mismatch."""
        if master:
            sw = np.sqrt(problem.omega)
            p_m, y_m = (p_d, y_d) if discharge else (p_c, y_c)
            return [
                (
                    [
                        (p_m[i * t : (i + 1) * t], np.full(t, sw[i])),
                        (y_m[i * t : (i + 1) * t], np.full(t, -sw[i])),
                    ],
                    zeros,
                )
                for i in range(ns)
            ]
        assert problem.p_r_given is not None
        r = problem.p_r_given.sum(axis=0) / base + p_u
        if discharge:  # r lam + d
            return [([(lam, r), (d, np.ones(t))], zeros)]
        return [([(lam, -r), (c, -np.ones(t))], r)]  # r (1 - lam) - c

    width = 2 + len(j_entries(True))
    rows, cols, vals = [], [], []
    rhs = np.zeros(2 * t * width)
    k = np.arange(t)
    for copy, (epi, discharge) in enumerate(((j_d, True), (j_c, False))):
        sign, one = (1.0, 0.0) if discharge else (-1.0, 1.0)  # lam_m = one + sign lam
        r0 = (2 * k + copy) * width
        # s = b - A x: s0 = t + lam_m, s1 = t - lam_m, s_(2+j) = 2 z_j.
        for r, (tc, lc, bc) in ((r0, (1.0, sign, one)), (r0 + 1, (1.0, -sign, -one))):
            rows += [r, r]
            cols += [epi, lam]
            vals += [np.full(t, -tc), np.full(t, -lc)]
            rhs[r] = bc
        for j, (terms, const) in enumerate(j_entries(discharge)):
            for col, coef in terms:
                rows.append(r0 + 2 + j)
                cols.append(col)
                vals.append(-2.0 * coef)
            rhs[r0 + 2 + j] = 2.0 * const
    soc = (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), rhs)
    a, b = _stacked(n_vars, eq, ineq, soc)
    cones: list[object] = [clarabel.ZeroConeT(eq.m), clarabel.NonnegativeConeT(ineq.m)]
    return _Model(
        sparse.csc_matrix((n_vars, n_vars)),
        q,
        a,
        b,
        cones + [clarabel.SecondOrderConeT(width)] * (2 * t),
        0.0,
        np.zeros(0, dtype=int),
        np.zeros(0, dtype=int),
        d,
        c,
        lam_lo + eq.m,
        lam_hi + eq.m,
        _mu(problem),
        _HULL_SCALE,
    )


def solve_exact(
    problem: MmpcProblem,
    *,
    max_iter: int = 200,
    max_nodes: int = 400,
    gap_rel: float = 1e-4,
    gap_abs: float = 1e-3,
    cache: SolverCache | None = None,
    closed_form: bool = True,
) -> tuple[FloatArray, FloatArray, bool, str, int, dict[str, object]]:
    """Solve the problem to its proven optimum (see the module's docstring).

    Args:
        problem: a master or slave problem.
        max_iter: Clarabel's iteration limit per solve.
        max_nodes: solves (QPs and cone programs) allowed to each stage.  ``max_nodes=2``
            is the fast path: the split relaxation and one re-solve with every direction
            fixed to the sign of its net power, with no proof.
        gap_rel: relative optimality gap of the proofs.
        gap_abs: kW^2, absolute optimality gap of the proofs.
        cache: a :class:`SolverCache` holding the split QPs of earlier problems of the
            same GER (their matrices and Clarabel solvers, updated with this problem's
            ``q`` and ``b``); None builds them afresh.  Either way the optimum is proven
            within the same gaps; the iterates, and so the last bits of a plan (or a
            choice between equally good plans), may differ.
        closed_form: first try the plans of :mod:`ger_abm.control.lagrange` (the
            decoupled optimum; a slave's taut string; a master's, where every port can
            stay in its band), each returned only when a Lagrangian bound proves it to
            round-off, and a slave's branch and bound with taut strings for its QPs,
            proven within ``gap_rel`` / ``gap_abs``, and a master's tie-break alike
            where its ports can stay in their bands (at most
            :data:`ger_abm.control.lagrange._BB_MAX_SWEEPS` of them, whatever
            ``max_nodes``, up to 96 intervals); ``extras["closed_form"]`` names the
            route, ``qp_solves`` is 0.  False solves every problem by the QPs.

    Returns:
        (p_r (Ns, T) kW, p_b (T,) kW, converged, message, iterations, extras) with extras
        ``lower_bound`` (kW^2, of the objective (2)), ``proven_optimal`` (of (2)),
        ``tie_break_proven`` (a master's stage 2) and ``qp_solves`` (both stages).
    """
    if not (isinstance(max_nodes, int) and max_nodes >= 2):
        raise ConfigError([f"max_nodes = {max_nodes!r} must be an int >= 2"], "solve_exact")
    if closed_form:
        exact = closed_form_solution(problem, gap_rel, gap_abs)
        if exact is not None:
            return exact
    ns, t = problem.n_ports, problem.horizon
    n = ns * t
    base = _base(problem)
    if cache is None:
        cache = SolverCache(keep=False)
    if problem.role == "slave":
        model, qp = cache.split(problem, 0, max_iter, lambda like: _slave_model(problem, like))
        x, ok, msg, n_it, info = _branch_and_bound(
            problem, model, lambda: _hull_model(problem), max_iter, max_nodes, gap_rel, gap_abs,
            qp=qp, guess=_guess(problem),
        )  # fmt: skip
        assert problem.p_r_given is not None
        return problem.p_r_given.copy(), (x[model.d] - x[model.c]) * base, ok, msg, n_it, info

    model, qp = cache.split(problem, 1, max_iter, lambda like: _master_model(problem, like=like))
    x, ok, msg, n_it, info = _branch_and_bound(
        problem, model, lambda: _hull_model(problem), max_iter, max_nodes, gap_rel, gap_abs,
        qp=qp, guess=_guess(problem),
    )  # fmt: skip
    p_r = x[:n].reshape(ns, t) * base
    p_b = (x[model.d] - x[model.c]) * base
    if not ok or problem.tie_break == 0.0:
        return p_r, p_b, ok, msg, n_it, info
    # Stage 2: the tie-break, with J (so (2)) held at stage 1's values.

    j_exact = band_violation(p_r, problem.p_ref, problem.alpha)
    # Round-off J (about 1e-8 kW) held as J would pin in-band ports to a band's edge: zero
    # it; if that leaves no plan (a J of 1e-6 kW that was real), hold the exact values.
    j_clean = np.where(np.abs(j_exact) <= _J_ZERO_KW, 0.0, j_exact)
    directions = (p_b >= 0).astype(int)  # stage 1's: stage 2's first incumbent and guess
    for j_star in (j_clean, j_exact):
        tie, tqp = cache.split(
            problem,
            2,
            max_iter,
            lambda like, j=j_star: _master_model(problem, j_fixed=j, like=like),  # type: ignore[misc]
        )
        x2, ok2, msg2, it2, info2 = _branch_and_bound(
            problem, tie, None, max_iter, max_nodes, gap_rel, gap_abs,
            start=directions, qp=tqp, guess=directions,
        )  # fmt: skip
        n_it += it2
        info["qp_solves"] = int(info["qp_solves"]) + int(info2["qp_solves"])  # type: ignore[call-overload]
        if ok2:
            break
    info["tie_break_proven"] = bool(ok2 and info2["proven_optimal"])
    d2, c2 = x2[tie.d], x2[tie.c]
    if not ok2 or np.minimum(d2, c2).max() * base > _OVERLAP_KW:
        return p_r, p_b, ok, f"{msg}; tie-break stage: {msg2}; stage 1's plan kept", n_it, info
    return (
        x2[:n].reshape(ns, t) * base,
        (d2 - c2) * base,
        ok,
        f"{msg}; tie-break: {msg2}",
        n_it,
        info,
    )


def closed_form_solution(
    problem: MmpcProblem, gap_rel: float = 1e-4, gap_abs: float = 1e-3
) -> tuple[FloatArray, FloatArray, bool, str, int, dict[str, object]] | None:
    """:func:`solve_exact`'s result from a plan of :mod:`ger_abm.control.lagrange`, proven
    optimal without a QP, or None (the QPs solve the problem).  A slave's branch and bound
    proves its plan within the gaps ``gap_rel`` / ``gap_abs``, as the QP route's does."""
    decoupled = decoupled_plan(problem)
    if decoupled is not None:
        p_r, p_b, value = decoupled
        return p_r, p_b, True, DECOUPLED_MESSAGE, 0, decoupled_info(problem, value)
    return closed_form_beyond(problem, gap_rel, gap_abs)


#: the message of a plan :func:`~ger_abm.control.lagrange.decoupled_plan` proves
DECOUPLED_MESSAGE = "closed form: the optimum without the energy bounds meets them, proven"


def decoupled_info(problem: MmpcProblem, value: float) -> dict[str, object]:
    """The solver's information of a plan :func:`~ger_abm.control.lagrange.decoupled_plan`
    proves (of value ``value``)."""
    info: dict[str, object] = {"lower_bound": value, "proven_optimal": True, "qp_solves": 0,
                               "closed_form": "decoupled"}  # fmt: skip
    if problem.role == "master":
        info["tie_break_proven"] = True
    return info


def closed_form_beyond(
    problem: MmpcProblem, gap_rel: float = 1e-4, gap_abs: float = 1e-3
) -> tuple[FloatArray, FloatArray, bool, str, int, dict[str, object]] | None:
    """:func:`closed_form_solution` of a problem whose decoupled plan does not meet its
    energy bounds (the taut strings and the trees)."""
    sweeps = 0
    if problem.role == "slave":
        assert problem.p_r_given is not None
        p_r = problem.p_r_given.copy()
        taut = slave_plan(problem)
        if taut is not None:
            p_b, _value, bound = taut
            how = "taut string"
            msg = "closed form: the taut string through the energy bounds, proven by its dual"
        else:
            tree = slave_branch_and_bound(problem, gap_rel, gap_abs)
            if tree is None:
                return None
            p_b, _value, bound, sweeps = tree
            how = "branch and bound"
            msg = (f"closed form: branch and bound on directions, {sweeps} taut strings, "
                   f"optimal within {gap_rel:g} rel / {gap_abs:g} abs")  # fmt: skip
    else:
        staged = master_plan(problem)
        if staged is not None:
            p_r, p_b, _ = staged
            how = "taut string"
            msg = ("closed form: every port in its band, (2) = 0; the tie-break by the taut "
                   "string through the energy bounds, proven by its dual")
        else:  # E_max binding: the tie-break's dual gap, closed by a tree
            master_tree = master_branch_and_bound(problem, gap_rel, gap_abs)
            if master_tree is None:
                return None
            p_r, p_b, _, _, sweeps = master_tree
            how = "branch and bound"
            msg = ("closed form: every port in its band, (2) = 0; the tie-break by branch "
                   f"and bound on directions, {sweeps} taut strings, optimal within "
                   f"{gap_rel:g} rel / {gap_abs:g} abs")
        bound = 0.0  # every port in its band: (2) is 0, its least value
    info: dict[str, object] = {"lower_bound": bound, "proven_optimal": True, "qp_solves": 0,
                               "closed_form": how}  # fmt: skip
    if sweeps:
        info["sweeps"] = sweeps
    if problem.role == "master":
        info["tie_break_proven"] = True
    return p_r, p_b, True, msg, 0, info


def _branch_and_bound(
    problem: MmpcProblem,
    split: _Model,
    make_hull: Callable[[], _Model] | None,
    max_iter: int,
    max_nodes: int,
    gap_rel: float,
    gap_abs: float,
    start: np.ndarray | None = None,
    qp: _Qp | None = None,
    guess: np.ndarray | None = None,
) -> tuple[np.ndarray, bool, str, int, dict[str, object]]:
    """One stage: the split relaxation, then, where it is not tight, branch and bound.

    ``start`` (T,) of 0/1: directions known to give a feasible plan (stage 1's, for stage
    2), tried as the first incumbent.  ``qp``: the solver of ``split`` (set up with its
    ``q``); None sets one up.

    ``guess`` (T,) of 0/1: directions to solve first (:func:`_guess`).  Its solve's dual
    is feasible for the relaxation too (only ``b`` differs), so it bounds the relaxation,
    and so the problem, from below (:func:`_released_bound`); where that bound meets the
    solve's value within the gap, the solve is the optimum, proven with one QP instead of
    two or three (the proof the relaxation's own bound gives the rounding below).
    Otherwise the stage goes on as without a guess, that solve counted: where the stage
    rounds to the guess's directions it takes that solve instead of solving them again
    (stage 2's ``start`` is its guess), so it ends on the plan it would have without a
    guess.  Only with ``max_nodes >= _GUESS_NODES``: a small budget runs as before.

    The split relaxation may burn energy by charging and discharging in one interval (only
    useful to it when E_max binds); then it is only a lower bound.  The incumbent is the
    split QP with every interval's direction fixed to the sign of a relaxed net power (a
    zero cap in ``b``): it cannot overlap, so it is feasible for the true recursion (6)-(7).
    If the split bound does not prove it, the proof switches to the hull relaxation
    (:func:`_hull_model`), whose bound is tight or nearly so: best bound first, branching on
    an interval whose copies overlap (strong branching, ``lam`` fixed to 1 or 0; a child's
    bound at least its parent's), each node rounded to a new incumbent, until every open
    node's bound is within ``gap_rel`` (relative) or ``gap_abs`` (kW^2, absolute) of the
    incumbent -- "optimal" means optimal within these -- or ``max_nodes`` QPs and cone
    programs have been solved.  Every bound is the solver's dual objective (valid even where
    it stops short of its tolerance; its primal value is not) less the most the throughput
    term can add.  A node whose relaxation is infeasible holds no plan and is closed; a hull
    node that the solver does not finish falls back to the split bound of the same node, and
    a node that neither solves leaves the stage unproven.
    """
    t = problem.horizon
    base = _base(problem)
    bn = problem.p_bn / base
    assert split.mu == 0.0  # the split's values are (2) as they stand
    n_it = 0
    if qp is None:
        qp = _Qp(split, max_iter)
    tried: set[bytes] = set()

    def mu_slack(fixed: np.ndarray, mu: float) -> float:
        """kW^2: the most the hull's throughput term mu (d + c) can add within a node."""
        return mu * bn * float(2 * t - np.sum(fixed >= 0)) * base**2

    def solve_split(fixed: np.ndarray) -> tuple[np.ndarray, float, float, str, np.ndarray]:
        """(x, value kW^2 of its plan, lower bound kW^2 of the node, status, overlap kW).

        The value is (2) of the plan (``sum omega (P_R - y)^2 >= sum omega J^2``); the bound
        comes from the dual objective, which stays valid when the solver stops short."""
        nonlocal n_it
        xx, _, _, it = qp.solve(_capped(split, fixed, bn))
        n_it += it
        d, c = xx[split.d], xx[split.c]
        primal = qp.value(xx) + split.const
        value = primal * base**2
        bound = min(primal, qp.dual + split.const) * base**2
        return xx, value, bound, qp.status, np.minimum(d, c) * base

    def tol(value: float) -> float:
        return max(gap_rel * abs(value), gap_abs) if np.isfinite(value) else 0.0

    guessed = 0
    # directions solved by the guess -> its solve, taken by the first rounding to them
    presolved: dict[bytes, tuple[np.ndarray, float, float, str, np.ndarray]] = {}
    if guess is not None and max_nodes >= _GUESS_NODES:
        xg, vg, lbg, sg, ovg = solve_split(guess)
        guessed = 1
        presolved[guess.astype(np.int8).tobytes()] = (xg, vg, lbg, sg, ovg)
        if _solved(sg):
            bound = _released_bound(qp, split, guess, bn) * base**2
            if bound >= vg - tol(vg):
                proof: dict[str, object] = {
                    "lower_bound": min(bound, vg),
                    "proven_optimal": True,
                    "qp_solves": 1,
                }
                return xg, True, f"clarabel: {sg}; directions as guessed, proven", n_it, proof
    free = np.full(t, -1)
    x, _, lower_root, status, overlap = solve_split(free)
    if not _solved(status) or overlap.max() <= _OVERLAP_KW:
        ok = _solved(status)
        root: dict[str, object] = {
            "lower_bound": lower_root,
            "proven_optimal": ok,
            "qp_solves": 1 + guessed,
        }
        return x, ok, f"clarabel: {status}", n_it, root
    msg = f"clarabel: {status}"
    worst_overlap = float(overlap.max())
    nodes = 1 + guessed
    best_x, best = x, np.inf

    def round_to_incumbent(fixed: np.ndarray, net_kw: np.ndarray) -> bool:
        """Solve the node's rounding (once); False if the solve limit stopped it."""
        nonlocal best_x, best, nodes
        rounded = np.where(fixed >= 0, fixed, (net_kw >= 0.0).astype(int))
        key = rounded.astype(np.int8).tobytes()
        if key in tried:
            return True
        if key in presolved:  # the guess's directions: its solve, counted already
            tried.add(key)
            xr, vr, _, str_, ovr = presolved.pop(key)
        else:
            if nodes >= max_nodes:
                return False
            tried.add(key)
            xr, vr, _, str_, ovr = solve_split(rounded)
            nodes += 1
        if _solved(str_) and ovr.max() <= _OVERLAP_KW and vr < best:
            best_x, best = xr, vr
        return True

    if start is not None:
        round_to_incumbent(start, np.zeros(t))
    round_to_incumbent(free, x[split.d] - x[split.c])
    proved = lower_root >= best - tol(best)
    bound_floor = lower_root if proved else np.inf
    heap: list[tuple[float, int, np.ndarray, np.ndarray]] = []
    unresolved: list[float] = []  # parent bounds of nodes that no relaxation solved
    if not proved and nodes < max_nodes and make_hull is not None:
        hull = make_hull()
        hqp = _Qp(hull, max_iter)

        def solve_hull(fixed: np.ndarray) -> tuple[float, str, np.ndarray, np.ndarray]:
            """(bound kW^2, status, overlap kW, net power kW) of a node."""
            nonlocal n_it
            b = hull.b.copy()
            b[hull.lam_lo] = -(fixed == 1).astype(float)
            b[hull.lam_hi] = (fixed != 0).astype(float)
            xx, _, _, it = hqp.solve(b)
            n_it += it
            d, c = xx[hull.d], xx[hull.c]
            bound = min(float(hull.q @ xx), hqp.dual) / hull.scale * base**2
            bound -= mu_slack(fixed, hull.mu)
            return bound, hqp.status, np.minimum(d, c) * base, (d - c) * base

        counter = 0
        cache: dict[bytes, tuple[float, str, np.ndarray, np.ndarray]] = {}

        def relax(fixed: np.ndarray) -> tuple[float, str, np.ndarray, np.ndarray] | None:
            """(bound kW^2, status, overlap kW, net power kW) of a node, solved once: the
            hull's, or the split relaxation's where the hull does not solve; None at the
            solve limit."""
            nonlocal nodes
            key = fixed.astype(np.int8).tobytes()
            if key in cache:
                return cache[key]
            if nodes >= max_nodes:
                return None
            bound, status, ov, net_kw = solve_hull(fixed)
            nodes += 1
            if not (_solved(status) or status in _INFEASIBLE):
                if nodes >= max_nodes:
                    return None
                xs, _, bound, status, ov = solve_split(fixed)
                nodes += 1
                net_kw = (xs[split.d] - xs[split.c]) * base
            cache[key] = (bound, status, ov, net_kw)
            return cache[key]

        def keep_open(bound: float, fixed: np.ndarray, ov: np.ndarray) -> None:
            nonlocal counter
            heapq.heappush(heap, (bound, counter, fixed, ov))
            counter += 1

        def visit(fixed: np.ndarray, parent_bound: float) -> None:
            """Bound a node, round it, and keep it open if it may still hold a better plan.

            A node's plans are some of its parent's, so its bound is the larger of its own
            relaxation's and its parent's: a relaxation's dual bound may come out below
            its parent's (the solver's tolerance, a hull node on the split bound), and
            taken alone it would let the tree's lower bound fall as the tree grows."""
            nonlocal bound_floor
            rec = relax(fixed)
            if rec is None:  # the solve limit: the node stays open with its parent's bound
                keep_open(parent_bound, fixed, np.zeros(t))
                return
            bound, status, ov, net_kw = rec
            if status in _INFEASIBLE:  # the relaxation holds every plan of the node: none
                return
            if not _solved(status):  # neither relaxation solved: unproven
                unresolved.append(parent_bound)
                return
            bound = max(bound, parent_bound)
            rounded = round_to_incumbent(fixed, net_kw)
            if bound >= best - tol(best):
                bound_floor = min(bound_floor, bound)
                return
            if ov.max() <= _OVERLAP_KW and rounded:
                # Its relaxed plan is a feasible one, no dearer than the rounding just taken.
                bound_floor = min(bound_floor, bound)
                return
            keep_open(bound, fixed, ov)

        def child(fixed: np.ndarray, k: int, direction: int) -> np.ndarray:
            out = fixed.copy()
            out[k] = direction
            return out

        idle: set[int] = set()  # intervals whose children kept their parent's bound

        def choose(fixed: np.ndarray, ov: np.ndarray, bound: float) -> int:
            """Strong branching: the candidate whose weaker child has the highest bound.

            Candidates are the free intervals whose copies overlap, earliest first: an
            interval's direction moves the energy of every later one (with the buffer at
            E_max the first decides whether there is room), and on the hard instances of
            ``benchmarks/bench_hard_mmpc.py`` the interval that raised the bound was often
            the earliest, tried last in order of overlap (on 19 of them at most 58 solves
            an instance that way, 12 earliest first).  An interval whose two directions are equally
            good (both children keep the parent's bound) makes the tree exponential on
            such plateaus; those intervals are remembered for the rest of the tree and
            passed over, up to ``_STRONG`` candidates a node.  The search stops at a
            candidate that raises the bound or one of whose children will be pruned (a
            step down the tree that adds no node: on a plateau of zero bounds the tree
            had tried every interval at every node, 156 solves, 16 so).  The children
            solved here are reused."""
            free_ov = np.where(fixed < 0, ov, -1.0)
            order = [k for k in range(t) if free_ov[k] > _OVERLAP_KW]
            if not order:
                return int(np.argmax(fixed < 0))
            fresh = [k for k in order if k not in idle] or order
            best_k, best_score = fresh[0], (-np.inf, -np.inf)
            # A rise that counts: 1 % of the gap left, above the solver's noise (~1e-6 kW^2).
            gap_left = best - bound if np.isfinite(best) else 0.0
            rise = max(0.01 * gap_left, 1e-6 * abs(bound), 1e-5)
            for k in fresh[:_STRONG]:
                scores = []
                for direction in (1, 0):
                    rec = relax(child(fixed, k, direction))
                    if rec is None:
                        return best_k
                    b, status, _, _ = rec
                    scores.append(
                        np.inf if status in _INFEASIBLE else b if _solved(status) else -np.inf
                    )
                # A weaker child that does not rise is no better than the parent's bound:
                # among those candidates the stronger child decides (the least noise of
                # the weaker did before).
                weaker = min(scores)
                score = (weaker if weaker > bound + rise else bound, max(scores))
                if score > best_score:
                    best_k, best_score = k, score
                if score[0] >= best - tol(best):
                    break  # both children will be pruned
                if score[0] > bound + rise:
                    break  # a candidate that raises the bound: good enough
                if score[1] >= best - tol(best):
                    break  # one child will be pruned: the node goes on as the other alone
                idle.add(k)
            return best_k

        visit(free, lower_root)
        while heap and nodes < max_nodes:
            bound, _, fixed, ov = heapq.heappop(heap)
            if bound >= best - tol(best):
                bound_floor = min(bound_floor, bound)
                heap.clear()
                break
            k = choose(fixed, ov, bound)
            for direction in (1, 0):
                visit(child(fixed, k, direction), bound)
        proved = not heap and not unresolved
    if not np.isfinite(best):
        failed: dict[str, object] = {"proven_optimal": False, "qp_solves": nodes}
        failed["lower_bound"] = lower_root
        return x, False, f"{msg}; no plan without simultaneous charge and discharge", n_it, failed
    info: dict[str, object] = {"qp_solves": nodes, "proven_optimal": bool(proved)}
    # A valid lower bound: the least bound among the leaves of the tree (closed or open);
    # before the tree, the split relaxation's.
    if bound_floor < np.inf or heap or unresolved:
        info["lower_bound"] = float(min([bound_floor, *unresolved] + [nd[0] for nd in heap]))
    else:
        info["lower_bound"] = lower_root
    if proved:
        gap = f"optimal within {gap_rel:g} rel / {gap_abs:g} abs"
    elif unresolved:
        gap = f"{len(unresolved)} node(s) that no relaxation solved"
    elif make_hull is None:
        gap = "best rounding, no tree"
    else:
        gap = f"solve limit {max_nodes}"
    if not proved:
        gap += f": within [{info['lower_bound']:.6g}, {best:.6g}]"
    msg = (
        f"{msg}; relaxation not tight (charge and discharge overlapped by "
        f"{worst_overlap:.3g} kW, bound {lower_root:.6g}): branch and bound on directions, "
        f"{nodes} solves, {gap}"
    )
    return best_x, True, msg, n_it, info


def _guess(problem: MmpcProblem) -> np.ndarray:
    """(T,) directions, 1 discharge / 0 charge: the sign of P_B by the balance (4) with the
    ports as given (a slave's) or at their references within their ratings (a master's)."""
    if problem.p_r_given is not None:
        ports = problem.p_r_given
    else:
        ports = np.clip(problem.p_ref, -problem.p_rn[:, None], problem.p_rn[:, None])
    p_b = buffer_power_from_balance(ports, problem.terms().p_u)
    return (p_b >= 0.0).astype(int)


def _released_bound(qp: _Qp, split: _Model, fixed: np.ndarray, bn: float) -> float:
    """A lower bound (base units) of the split relaxation from the dual of ``qp``'s last
    solve, with every direction ``fixed`` (0/1, no free interval).

    That solve's dual (x, z) is feasible for the relaxation as well (P x + q + A'z = 0 and
    z in the dual cone do not involve ``b``), and the relaxation's ``b`` differs only in
    the zero caps, which it releases to P_BN: its dual objective at (x, z) is the solve's
    less ``P_BN z`` over those rows.  A variable held at zero by its cap and its floor
    (``-d <= 0``) has a multiplier on each that only their difference pins down (the
    interior point leaves both large); lowering both by the smaller keeps (x, z) feasible
    and the solve's own objective (both right-hand sides are 0 there), and leaves the
    bound as tight as it can be.
    """
    assert split.floor_d is not None and split.floor_c is not None
    z = qp.z
    zd = np.maximum(z[split.cap_d] - z[split.floor_d], 0.0)
    zc = np.maximum(z[split.cap_c] - z[split.floor_c], 0.0)
    released = bn * (float(np.sum(zd[fixed == 0])) + float(np.sum(zc[fixed == 1])))
    return qp.dual + split.const - released


#: The least ``max_nodes`` a stage tries a guess with: below it the stage runs as it did
#: before guesses (a guess that does not prove would take a node from a small budget).
_GUESS_NODES = 8
_INFEASIBLE = ("PrimalInfeasible",)
#: Most candidates strong branching tries a node (the free intervals whose copies overlap).
_STRONG = 64


def _solved(status: str) -> bool:
    return status in ("Solved", "AlmostSolved")


class _Qp:
    """One Clarabel solver, set up once, re-solved for new right-hand sides ``b``."""

    def __init__(self, model: _Model, max_iter: int) -> None:
        self.p_mat, self.q = model.p_mat, model.q
        self._p_diag = model.p_mat.diagonal()
        self.status, self.dual = "", -np.inf
        self.z = np.zeros(0)
        self.solver = clarabel.DefaultSolver(
            model.p_mat,  # its upper triangle, as built (tests/test_exact.py holds it)
            model.q,
            model.a,
            model.b,
            model.cones,
            _settings(max_iter),
        )

    def set_data(self, model: _Model) -> None:
        """A model of the same structure (its matrices are this solver's): its q and b."""
        assert model.p_mat is self.p_mat
        self.q = model.q
        self.solver.update(q=model.q, b=model.b)

    def solve(self, b: np.ndarray | None = None) -> tuple[np.ndarray, bool, str, int]:
        """(x, solved, message, iterations); ``status`` and ``dual`` (the dual objective,
        a lower bound even when the solver stops short) are kept on the instance."""
        if b is not None:
            self.solver.update(b=b)
        sol = self.solver.solve()
        self.status = str(sol.status)
        self.dual = float(sol.obj_val_dual) if np.isfinite(sol.obj_val_dual) else -np.inf
        self.z = np.asarray(sol.z, dtype=float)
        x = np.asarray(sol.x, dtype=float)
        return x, _solved(self.status), f"clarabel: {self.status}", int(sol.iterations)

    def value(self, x: np.ndarray) -> float:
        """1/2 x'Px + q'x, with P held as its upper triangle U (as Clarabel takes it):
        x'Px = 2 x'Ux - sum diag(U) x^2."""
        xux = float(x @ (self.p_mat @ x))
        return xux - 0.5 * float(self._p_diag @ (x * x)) + float(self.q @ x)


def _structure(problem: MmpcProblem, stage: int, max_iter: int) -> tuple[object, ...]:
    """What a split QP's matrices (and solver settings) depend on; the data (P_ref, bands,
    ratings, P_U, E_init, bounds, J) go to ``q`` and ``b`` only."""
    omega = np.asarray(problem.omega, dtype=float).tobytes() if problem.role == "master" else b""
    return (problem.role, stage, problem.n_ports if problem.role == "master" else 0,
            problem.horizon, problem.dt_h, problem.eta_ch, problem.eta_dis, omega, max_iter)  # fmt: skip


class SolverCache:
    """One GER's split QPs, set up once per structure and re-solved with new data.

    Between two periods only a problem's data change (``q`` and ``b``: references,
    bands, ratings, P_U, E_init, a slave's given ports, stage 2's J), not its matrices,
    which depend on the sizes, the efficiencies and the weights (:func:`_structure`).
    Building the matrices and a Clarabel solver costs about twice a slave's solve at the
    ten-GER day's size (0.65 + 0.22 ms against 0.3 ms); the cache builds them once per
    structure and then updates ``q`` and ``b`` in place (Clarabel's data updates, presolve
    off).  A solver keeps the equilibration of its first data, so its iterates differ
    from a fresh solver's in their last digits: the proof and its gaps are the same
    (``tests/test_exact.py`` compares both on random instances).  The hull relaxations of
    the branch and bound (rare) are still built per problem.

    An agent holds its own (``ger_abm.engine`` gives each GER one): its solves depend on
    its own history only, so a run stays deterministic.
    """

    def __init__(self, *, keep: bool = True) -> None:
        self.keep = keep
        self._entries: dict[tuple[object, ...], tuple[_Model, _Qp]] = {}
        self.builds = 0  # solvers set up
        self.reuses = 0  # solves on a solver set up before

    def split(
        self,
        problem: MmpcProblem,
        stage: int,
        max_iter: int,
        build: Callable[[_Model | None], _Model],
    ) -> tuple[_Model, _Qp]:
        """The split model of ``problem`` (``build(like)``) and its solver, set up with its
        ``q`` and ``b``; stage 0 a slave's, 1 and 2 a master's."""
        key = _structure(problem, stage, max_iter)
        hit = self._entries.get(key) if self.keep else None
        if hit is None:
            model = build(None)
            qp = _Qp(model, max_iter)
            self.builds += 1
            if self.keep:
                self._entries[key] = (model, qp)
            return model, qp
        like, qp = hit
        model = build(like)
        qp.set_data(model)
        self.reuses += 1
        return model, qp
