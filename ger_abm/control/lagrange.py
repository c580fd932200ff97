"""Exact MMPC plans without a QP, each proven optimal by a Lagrangian bound.

Most MMPC problems of a network run do not need an interior-point solve (measured on a
100-GER day, ``benchmarks/bench_scale.py``: 54 % of the slaves' and 59 % of the masters'
problems have their decoupled optimum inside the energy bounds; most other slaves' optimum
touches E_min once or twice).  The plans here take a few hundred numpy operations each
and are returned only with a certificate; where none holds,
:func:`ger_abm.control.exact.solve_exact` goes on with Clarabel and its branch and bound,
as before (a master whose bands cannot take its balance, a tree past its budget or a
horizon past :data:`_BB_MAX_T`, a taut string's past :data:`_SWEEP_MAX_T`).

* :func:`decoupled_plan`: drop the energy bounds (8), and (2)-(10) falls apart into one
  problem per interval.  A slave's buffer then takes its balance (4) within its rating,
  ``P_B = clip(-(sum P_R + P_U), -P_BN, P_BN)``; a master's ports stay on their references
  (J = 0, tie-break 0) where the buffer can take the balance within its rating.  If that
  plan's energy (6)-(7) stays within (8), it is optimal for the problem itself, since the
  relaxation's optimum is a lower bound.
* :func:`slave_plan`: a slave's problem ``min sum_k (P_B(k) - tau(k))^2`` (``tau`` the
  balance (4) of its given ports) with the energy bounds, solved as a taut string.  With
  the drain ``g(P_B) = max(P_B, 0) / eta_dis + min(P_B, 0) eta_ch`` of (6)-(7), (8) reads
  ``A <= S(k) = sum_{i <= k} g(P_B(i)) <= B`` with ``B = (E_init - E_min) / dt`` and
  ``A = (E_init - E_max) / dt``.  Dualising those bounds with multipliers ``nu(k)`` leaves
  one problem per interval, ``min_p (p - tau)^2 + lam(k) g(p)`` over ``|p| <= P_BN`` with
  ``lam(k) = sum_{j >= k} nu(j)``, solved in closed form on each side of 0
  (:func:`_response`).  The optimal ``lam`` is a step function: constant between the
  intervals where S touches a bound, 0 after the last.  The forward sweep of
  :func:`_sweep` finds it (the taut-string algorithm of a string pulled through the
  tube [A, B]: the longest stretch one ``lam`` can keep inside, ended where the string
  touches the bound it must bend at).  The plan is then proven by weak duality: the dual
  function at the sweep's multipliers is a lower bound of the true (non-convex) problem,
  and it must meet the plan's value within :data:`_PROOF_REL`.  Where the true problem
  has a duality gap (E_max binding, so burning energy pays: the per-interval problem is
  non-convex for ``lam < 0``) the bound falls short, and
  :func:`slave_branch_and_bound` takes over.
* :func:`slave_branch_and_bound`: the QP route's branch and bound on the intervals'
  directions with a taut string at every node: a node's relaxation takes a free
  interval's cost at its convex envelope in the drain (the hull relaxation), its
  roundings fix every direction (a convex problem).  Proven within the QP route's gaps;
  on a 100-GER day's 388 such problems 5 sweeps at the median, 23 at most, in about a
  third of the QP route's time (``benchmarks/bench_closed_form.py``).
* :func:`master_plan`: a master whose ports can all stay in their bands has (2) = 0, and
  its tie-break stage is the same sweep, each interval's response now the ports' and the
  buffer's best split of the balance (4) at the price ``lam`` of the drain (:class:`_Ports`,
  :func:`_master_response`).
* :func:`master_branch_and_bound`: where that sweep's bound falls short (E_max binding),
  the slave's tree on the intervals' directions with the master's response on each side
  (:class:`_MasterTree`): on a 1,000-GER network's first 3 h it proves 55 of the 61
  masters that went to the QPs, in 5 sweeps at the median (23 at most), in about the
  QP route's time (10.2 against 10.3 ms, the failed sweep included) but as a pure
  function of the problem (the solve worker can take it), its tie-break within 2e-11 of
  the QP route's, or better where that one's stage 2 was unproven.

Every plan returned here is proven to within :data:`_PROOF_REL` of the optimum, far
tighter than the QP route's ``gap_rel``: it is the optimum Clarabel would give, to the
solver's accuracy (``tests/test_lagrange.py`` compares them on random and captured
instances).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from ger_abm.control.problem import (
    MmpcProblem,
    _Stacked,
    batch_groups,
    buffer_drain,
    buffer_power_from_balance,
    energy_trajectory,
    u_layer_power,
)

#: A plan counts as proven when the Lagrangian bound meets its value within this, relative
#: to the size of the terms (the value plus the priced drain, plus 1 kW^2): round-off only.
_PROOF_REL = 1e-10
#: kW (of S, energy over dt): how far S may lie outside [A, B] in a plan (round-off only).
_FEAS_REL = 1e-10
#: The longest horizon the taut strings take: their grid of multipliers grows as T^2 (at
#: 672 intervals, a week, a sweep took 0.22-0.29 s against the QP route's 0.15 s; at 288
#: both about 0.06 s).  Longer horizons go to the QPs; the decoupled plan is O(T).
_SWEEP_MAX_T = 288


def decoupled_plan(problem: MmpcProblem) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The optimum of the problem without its energy bounds (8), if it meets them.

    Returns:
        (p_r (Ns, T) kW, p_b (T,) kW, the optimal value of (2) in kW^2), or None: the
        plan's energy leaves [E_min, E_max], or (a master) a reference lies outside its
        rating, the buffer cannot take the balance within its rating, or there is no
        tie-break to make the optimum unique.
    """
    p_u = problem.terms().p_u
    if problem.role == "slave":
        assert problem.p_r_given is not None
        p_r = problem.p_r_given
        tau = buffer_power_from_balance(p_r, p_u)
        p_b = np.clip(tau, -problem.p_bn, problem.p_bn)
        value = float(np.add.reduce((p_b - tau) ** 2))  # (np.sum's, without its wrapper)
    else:
        if problem.tie_break == 0.0:  # (2) alone: every in-band plan is optimal
            return None
        p_r = problem.p_ref
        if np.any(np.abs(p_r) > problem.p_rn[:, None]):
            return None
        p_b = buffer_power_from_balance(p_r, p_u)
        if np.any(np.abs(p_b) > problem.p_bn):
            return None
        value = 0.0  # every port on its reference: J = 0 and the tie-break term 0
    e = energy_trajectory(p_b, problem.e_init, problem.dt_h, problem.eta_ch, problem.eta_dis)
    if np.minimum.reduce(e) < problem.e_min or np.maximum.reduce(e) > problem.e_max:
        return None
    return np.array(p_r, dtype=float), p_b, value


def decoupled_plans(
    problems: Sequence[MmpcProblem],
) -> list[tuple[np.ndarray, np.ndarray, float] | None]:
    """:func:`decoupled_plan` of each problem, bit for bit, the problems of one role and
    horizon (:func:`~ger_abm.control.problem.batch_groups`) in one pass of numpy calls on
    their stacked arrays (the same formulas with a leading batch axis; a row's sums are
    its own, in the same order: over fewer than 8 ports, or along its (T,) vectors).  A
    plan's P_R is a copy of its own, as decoupled_plan's; its P_B a view of its batch's."""
    out: list[tuple[np.ndarray, np.ndarray, float] | None] = [None] * len(problems)
    for group in decoupled_groups(problems):
        if isinstance(group, int):
            out[group] = decoupled_plan(problems[group])
            continue
        for b in np.flatnonzero(group.ok).tolist():
            out[group.rows[b]] = group.plan(b)
    return out


class DecoupledBatch:
    """The decoupled plans of one batch of problems (one role and horizon), as
    :func:`decoupled_groups` finds them: its problems' indices ``rows``, the problems
    ``probs``, their stack ``st`` (:class:`~ger_abm.control.problem._Stacked`), P_U
    ``p_u`` (B, T), the plans' P_B ``p_b`` (B, T), their values of (2), their energy ``e``
    (B, T) by (6)-(7), and ``ok`` (B,): where the plan meets the energy bounds (and, a
    master's, its ratings), and so is the optimum."""

    __slots__ = ("e", "ok", "p_b", "p_u", "probs", "role", "rows", "st", "value")

    def __init__(self, role: str, rows: list[int], probs: list[MmpcProblem]) -> None:
        self.role, self.rows, self.probs = role, rows, probs
        st = self.st = _Stacked(probs)
        p_u = self.p_u = u_layer_power(st.p_u_var, st.p_ref)
        if role == "slave":
            assert st.given is not None
            tau = buffer_power_from_balance(st.given, p_u)
            p_b = np.clip(tau, -st.p_bn, st.p_bn)
            self.value = np.add.reduce((p_b - tau) ** 2, axis=-1).tolist()
            ok = np.ones(len(rows), dtype=bool)
        else:
            p_b = buffer_power_from_balance(st.p_ref, p_u)
            ok = ((st.tie_break[:, 0] != 0.0)
                  & ~np.any(np.abs(st.p_ref) > st.p_rn[..., None], axis=(-2, -1))
                  & ~np.any(np.abs(p_b) > st.p_bn, axis=-1))  # fmt: skip
            self.value = [0.0] * len(rows)
        self.p_b = p_b
        e = self.e = energy_trajectory(p_b, st.e_init, st.dt_h, st.eta_ch, st.eta_dis)
        # (decoupled_plan's test as it is written: not (min < E_min or max > E_max))
        ok &= ~((np.minimum.reduce(e, axis=-1) < st.e_min[:, 0])
                | (np.maximum.reduce(e, axis=-1) > st.e_max[:, 0]))  # fmt: skip
        self.ok = ok

    def plan(self, b: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Row ``b``'s plan as :func:`decoupled_plan` returns it (where ``ok[b]``)."""
        pr = self.probs[b]
        own = pr.p_r_given if self.role == "slave" else pr.p_ref
        return np.array(own, dtype=float), self.p_b[b], self.value[b]


def decoupled_groups(problems: Sequence[MmpcProblem]) -> list[DecoupledBatch | int]:
    """The problems by :func:`~ger_abm.control.problem.batch_groups`: a
    :class:`DecoupledBatch` per batch, the index of a problem that goes alone (8 ports
    or more: :func:`decoupled_plan` solves it)."""
    out: list[DecoupledBatch | int] = []
    for key, rows in batch_groups(problems).items():
        if key[0] == "alone":
            out.append(rows[0])
        else:
            out.append(DecoupledBatch(str(key[0]), rows, [problems[i] for i in rows]))
    return out


def _response(
    tau: np.ndarray, lam: np.ndarray, p_bn: float, eta_ch: float, eta_dis: float,
    side: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(p, its cost): the minimiser over ``|p| <= P_BN`` of ``(p - tau)^2 + lam g(p)``,
    elementwise (broadcast), and the minimum.  Each side of 0 is a convex quadratic
    minimised in closed form; the better side wins (ties to discharge: both are 0 there).
    ``side`` (broadcast with the rest): 1 keeps an interval to discharge (``p >= 0``), 0
    to charge (``p <= 0``), -1 lets the better side win (the default everywhere)."""
    # np.clip's values by minimum and maximum (its wrapper costs more than they do here)
    pd = np.minimum(np.maximum(tau - lam / (2.0 * eta_dis), 0.0), p_bn)
    pc = np.minimum(np.maximum(tau - lam * (eta_ch / 2.0), -p_bn), 0.0)
    qd = (pd - tau) ** 2 + lam * (pd / eta_dis)
    qc = (pc - tau) ** 2 + lam * (pc * eta_ch)
    take_d = qd <= qc if side is None else np.where(side < 0, qd <= qc, side == 1)
    return np.where(take_d, pd, pc), np.where(take_d, qd, qc)


def _roots(c: np.ndarray, grid: np.ndarray, below: float, above: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row j of ``c`` (n, G), nonincreasing along it (``c[j]`` = S_j at the sorted
    ``grid`` of multipliers, linear between them): the least ``lam`` with
    ``S_j(lam) <= below`` (-inf if every grid value meets it, +inf if none does) and the
    largest with ``S_j(lam) >= above`` (+inf if every grid value meets it, -inf if none)."""
    n, g = c.shape
    # below: the crossing lies between points count - 1 and count; above: count - 1 and
    # count as well (the last point at or above is count - 1).  Both at once, (2, n).
    # (the counts by add.reduce into one array: np.count_nonzero's axis and np.stack are
    # Python wrappers; the same integers)
    count = np.empty((2, n), dtype=np.intp)
    np.add.reduce(c > below, axis=1, out=count[0])
    np.add.reduce(c >= above, axis=1, out=count[1])
    i0 = np.minimum(np.maximum(count - 1, 0), g - 2)
    at = i0 + np.arange(0, n * g, g)  # c[rows, i0] as an index of c's C-order flattening
    c0, c1 = c.take(at), c.take(at + 1)
    den = np.where(c0 > c1, c0 - c1, 1.0)
    g0 = grid.take(i0)
    x = g0 + (c0 - np.array([[below], [above]])) / den * (grid.take(i0 + 1) - g0)
    # no grid value above `below`: -inf; all of them: +inf (and alike for `above`)
    x = np.where(count == 0, -np.inf, np.where(count == g, np.inf, x))
    return x[0], x[1]


def _sweep(grid: np.ndarray, drains: np.ndarray, free: np.ndarray, hi_s: float,
           lo_s: float) -> np.ndarray | None:  # fmt: skip
    """The taut string: the step function ``lam`` (T,) of the bounds' multipliers.

    Args:
        grid: (G,) sorted multipliers holding every kink of every interval's response.
        drains: (T, G) each interval's drain g(p) at each grid multiplier (linear between).
        free: (T,) each interval's drain at ``lam = 0``.
        hi_s, lo_s: the bounds B and A of S(k), the drain summed to interval k.

    Returns:
        ``lam``, or None where no stretch can be kept inside the bounds.
    """
    t = drains.shape[0]
    cum, cum_free = drains.cumsum(axis=0), free.cumsum()
    lam = np.zeros(t)
    a, s_a = 0, 0.0
    while a < t:
        s_free = s_a + (cum_free[a:] - cum_free[a - 1] if a else cum_free)
        if s_free.max() <= hi_s and s_free.min() >= lo_s:
            break  # the free end: no bound touched from here on (lam = 0)
        # The stretch from a, looked at over a window that doubles until it holds the
        # interval no one lam keeps inside, or the horizon's end: the work of a stretch
        # grows with its length, not the horizon's (a week's horizon: 672 intervals).
        width = min(t - a, 32)
        while True:
            c = cum[a : a + width] - cum[a - 1] if a else cum[:width]
            # lam >= lower keeps S(j) <= B, lam <= upper keeps S(j) >= A
            lower, upper = _roots(c, grid, hi_s - s_a, lo_s - s_a)
            if (lower == np.inf).any() or (upper == -np.inf).any():
                return None  # E_min (E_max) cannot be kept even charging (discharging)
            run_lo, run_hi = np.maximum.accumulate(lower), np.minimum.accumulate(upper)
            empty = (run_lo > run_hi).nonzero()[0]
            if empty.size or a + width >= t:
                break
            width = min(2 * width, t - a)
        if empty.size == 0:  # one lam keeps the rest inside: the free end's 0, if it can
            level = min(max(0.0, float(run_lo[-1])), float(run_hi[-1]))
            if level == 0.0:
                break
            end, touches_b = t - a, level == run_lo[-1]
        else:  # the stretch ends before the first interval no one lam keeps inside
            end = int(empty[0])
            if end == 0:
                return None
            touches_b = bool(lower[end] <= run_hi[end - 1])
            level = float(run_lo[end - 1] if touches_b else run_hi[end - 1])
        # The string touches the bound it bends at where its multiplier is the level
        # (the last such interval of the stretch): S = B there, or S = A.
        if touches_b:
            touch, s_a = int((lower[:end] == level).nonzero()[0][-1]), hi_s
        else:
            touch, s_a = int((upper[:end] == level).nonzero()[0][-1]), lo_s
        lam[a : a + touch + 1] = level
        a += touch + 1
    return lam


def _within(drain: np.ndarray, hi_s: float, lo_s: float) -> bool:
    """Whether S, the drain (T,) summed to each interval, stays within [A, B] = [lo_s,
    hi_s] (round-off of :data:`_FEAS_REL` allowed)."""
    s = drain.cumsum()
    tol_s = _FEAS_REL * max(abs(hi_s), abs(lo_s), float(np.abs(s).max(initial=0.0)), 1.0)
    return not (s.max() > hi_s + tol_s or s.min() < lo_s - tol_s)


def _lagrangian_bound(cost: np.ndarray, lam: np.ndarray, hi_s: float, lo_s: float) -> float:
    """The dual function at the step function ``lam`` (T,): each interval's least cost
    plus ``lam g(p)`` (``cost``, T) less the bounds' multipliers times B and A (a lower
    bound of every plan by weak duality, whatever ``lam`` is)."""
    nu = lam - np.append(lam[1:], 0.0)  # lam(k) = sum_{j >= k} nu(j)
    return float(cost.sum()) - float(np.maximum(nu, 0.0).sum() * hi_s
                                     + np.minimum(nu, 0.0).sum() * lo_s)  # fmt: skip


def _slave_kinks(tau: np.ndarray, bn: float, ec: float, ed: float) -> np.ndarray:
    """Sorted multipliers where a slave interval's response changes piece (the kinks of
    S(lam)): each side's rating and 0, and 0 itself (repeated points are harmless)."""
    return np.sort(np.concatenate(
        [2 * ed * (tau - bn), 2 * ed * tau, 2 * tau / ec, 2 * (tau + bn) / ec, [0.0]]
    ))  # fmt: skip


def _dual_gap_closes(
    problem: MmpcProblem, lam: np.ndarray, p_b: np.ndarray, cost: np.ndarray, value: float
) -> float | None:
    """The Lagrangian lower bound at the sweep's multipliers, if the plan ``p_b`` (with
    ``value``) meets the energy bounds and the bound meets the value (else None).

    ``cost`` (T,): each interval's minimum of its own cost plus ``lam g(p)`` (over both
    sides of 0: the true, non-convex problem's), so by weak duality the bound holds for
    every plan of the problem."""
    ec, ed, dt = problem.eta_ch, problem.eta_dis, problem.dt_h
    hi_s = (problem.e_init - problem.e_min) / dt
    lo_s = (problem.e_init - problem.e_max) / dt
    drain = buffer_drain(p_b, ec, ed)
    if not _within(drain, hi_s, lo_s):
        return None
    bound = _lagrangian_bound(cost, lam, hi_s, lo_s)
    scale = value + float(np.abs(lam * drain).sum()) + 1.0
    if not (np.isfinite(bound) and np.isfinite(value)) or bound < value - _PROOF_REL * scale:
        return None
    return min(bound, value)


def slave_plan(problem: MmpcProblem) -> tuple[np.ndarray, float, float] | None:
    """A slave's optimal buffer plan with its energy bounds, proven (module docstring).

    Returns:
        (p_b (T,) kW, its value of (2) in kW^2, the Lagrangian lower bound in kW^2), or
        None where the sweep finds no plan or the bound does not prove it (the QP route
        then solves the problem).
    """
    assert problem.role == "slave" and problem.p_r_given is not None
    if problem.horizon > _SWEEP_MAX_T:
        return None
    bn, ec, ed, dt = problem.p_bn, problem.eta_ch, problem.eta_dis, problem.dt_h
    tau = buffer_power_from_balance(problem.p_r_given, problem.terms().p_u)
    grid = _slave_kinks(tau, bn, ec, ed)
    drains = buffer_drain(_response(tau[:, None], grid, bn, ec, ed)[0], ec, ed)  # (T, G)
    free = buffer_drain(tau.clip(-bn, bn), ec, ed)  # lam = 0: each interval's own optimum
    lam = _sweep(grid, drains, free, (problem.e_init - problem.e_min) / dt,
                 (problem.e_init - problem.e_max) / dt)  # fmt: skip
    if lam is None:
        return None
    p_b, cost = _response(tau, lam, bn, ec, ed)
    value = float(((p_b - tau) ** 2).sum())
    bound = _dual_gap_closes(problem, lam, p_b, cost, value)
    return None if bound is None else (p_b, value, bound)


#: The sweeps (nodes and their roundings) after which :func:`slave_branch_and_bound` gives
#: up (it finishes the node it is splitting: at most 3 more) at a horizon of up to 24
#: intervals, and fewer at longer ones (``2400 / T``, at least 16): a sweep's work grows
#: with T.  On a 100-GER day's 388 problems (T = 24) it took 5 at the
#: median and 23 at most.  Past it the QP route solves the problem.
_BB_MAX_SWEEPS = 100
#: The longest horizon the tree takes: on random E_max instances it was 2-3 times faster
#: than the QP route at 24-96 intervals, as fast at 144, and at 288 (a sweep 80 ms) twice
#: as slow, with up to 8 s spent before the QP route took over (a review's finding).
_BB_MAX_T = 96
#: The half-width of a jump's window in the grid of :class:`_SlaveTree`, relative to the
#: jump's multiplier: wide enough for the sweep's roots to tell its ends apart, narrow
#: enough that the multipliers it gives lose nothing of the bound that counts.
_JUMP_WINDOW = 1e-9


def _jump_price(tau: np.ndarray, bn: float, ec: float, ed: float) -> np.ndarray:
    """(T,) the multiplier at which an interval's response jumps from discharge (below it)
    to charge (above), where its cost ``(p - tau)^2 + lam g(p)`` is not convex in the drain:
    a balance that wants a charge (``tau < 0``) with a lossy buffer (``eta_ch eta_dis <
    1``); NaN elsewhere.  Both sides cost the same there; unclipped that is ``lam = 4 tau /
    (1 / eta_dis + eta_ch)``, and where a side's rating clips it, bisection finds it
    (their difference grows with ``lam``: its slope is the discharge's drain less the
    charge's)."""
    jumps = (tau < 0.0) & (ec * ed < 1.0)
    lam = np.where(jumps, 4.0 * tau / (1.0 / ed + ec), np.nan)
    clipped = jumps & ((tau - lam / (2.0 * ed) > bn) | (tau - lam * (ec / 2.0) < -bn))
    if clipped.any():
        t_c = tau[clipped]
        lo, hi = 2.0 * t_c / ec, 2.0 * ed * t_c  # the charge reaches 0, the discharge 0
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            q_d = _response(t_c, mid, bn, ec, ed, np.ones(t_c.size))[1]
            q_c = _response(t_c, mid, bn, ec, ed, np.zeros(t_c.size))[1]
            above = q_d > q_c  # charging is better: the jump lies below
            lo, hi = np.where(above, lo, mid), np.where(above, mid, hi)
        lam[clipped] = 0.5 * (lo + hi)
    return lam


class _SlaveTree:
    """A slave's problem for :func:`slave_branch_and_bound`: the taut string of a node
    (some intervals' directions fixed) and of a plan with every direction fixed.

    ``side`` (T,) of a node: 1 discharge only, 0 charge only, -1 free.  A free interval
    whose response jumps (:func:`_jump_price`) takes the convex envelope of its cost in the
    drain, the convex hull of its two modes (the relaxation the QP route bounds its nodes
    with, :func:`ger_abm.control.exact._hull_model`): at the jump its drain may lie anywhere
    between the two sides'.  The grid holds the jump as a window ``lam_J -+ eps`` (
    :data:`_JUMP_WINDOW`, relative), the discharge's drain at its start and the charge's at
    its end, so that S stays continuous and the sweep is the taut string it is elsewhere;
    an interval whose multiplier falls inside its window mixes the sides, in proportion."""

    def __init__(self, problem: MmpcProblem) -> None:
        assert problem.p_r_given is not None
        self.bn, self.ec, self.ed = problem.p_bn, problem.eta_ch, problem.eta_dis
        self.tau = buffer_power_from_balance(problem.p_r_given,
                                             problem.terms().p_u)  # fmt: skip
        self.hi_s = (problem.e_init - problem.e_min) / problem.dt_h
        self.lo_s = (problem.e_init - problem.e_max) / problem.dt_h
        tau, bn, ec, ed = self.tau, self.bn, self.ec, self.ed
        self.jump = _jump_price(tau, bn, ec, ed)
        self.jumps = ~np.isnan(self.jump)
        self._jump0 = np.nan_to_num(self.jump)  # 0 where none (masked by `jumps`)
        self.eps = _JUMP_WINDOW * np.maximum(np.abs(self._jump0), 1.0)
        self.kinks = _slave_kinks(tau, bn, ec, ed)  # sorted once
        self.sweeps = 0

    def _string(self, side: np.ndarray) -> np.ndarray | None:
        """The node's multipliers by the sweep (None where it finds none)."""
        self.sweeps += 1
        tau, bn, ec, ed = self.tau, self.bn, self.ec, self.ed
        jumping = self.jumps & (side < 0)
        if jumping.any():
            at, eps = self.jump[jumping], self.eps[jumping]
            grid = np.sort(np.concatenate([self.kinks, at - eps, at + eps]))
            sides = np.broadcast_to(side[:, None], (tau.size, grid.size)).copy()
            sides[jumping] = (grid[None, :] < at[:, None]).astype(int)  # discharge below
        else:
            grid, sides = self.kinks, side[:, None]
        drains = buffer_drain(_response(tau[:, None], grid, bn, ec, ed, sides)[0], ec, ed)
        free = buffer_drain(_response(tau, np.zeros(tau.size), bn, ec, ed, side)[0], ec, ed)
        return _sweep(grid, drains, free, self.hi_s, self.lo_s)

    def node(self, side: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(the node's Lagrangian bound kW^2, its intervals inside their jump's window, the
        relaxed plan's net power kW), or None where the sweep finds no multipliers."""
        lam = self._string(side)
        if lam is None:
            return None
        tau, bn, ec, ed = self.tau, self.bn, self.ec, self.ed
        p, cost = _response(tau, lam, bn, ec, ed, side)
        bound = _lagrangian_bound(cost, lam, self.hi_s, self.lo_s)
        inside = self.jumps & (side < 0) & (np.abs(lam - self._jump0) < self.eps)
        if inside.any():  # the sides mixed as the grid interpolates them
            k = np.flatnonzero(inside)
            start, end = self.jump[k] - self.eps[k], self.jump[k] + self.eps[k]
            share = (end - lam[k]) / (end - start)  # of the discharge
            pd = _response(tau[k], start, bn, ec, ed, np.ones(k.size))[0]
            pc = _response(tau[k], end, bn, ec, ed, np.zeros(k.size))[0]
            p[k] = share * pd + (1.0 - share) * pc
        return bound, inside, p

    def plan(self, side: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The best plan with every direction fixed (a convex problem: its taut string)
        and its value (2), or None where the sweep finds none or it leaves the bounds."""
        lam = self._string(side)
        if lam is None:
            return None
        p = _response(self.tau, lam, self.bn, self.ec, self.ed, side)[0]
        if not _within(buffer_drain(p, self.ec, self.ed), self.hi_s, self.lo_s):
            return None
        return p, float(np.sum((p - self.tau) ** 2))


def slave_branch_and_bound(
    problem: MmpcProblem, gap_rel: float, gap_abs: float
) -> tuple[np.ndarray, float, float, int] | None:
    """A slave's optimum where E_max binds and the Lagrangian bound of :func:`slave_plan`
    falls short: branch and bound on the intervals' directions, every node a taut string.

    The QP route's tree (:func:`ger_abm.control.exact._branch_and_bound`) without its QPs.
    A node fixes some intervals to discharge or charge; its bound is the Lagrangian bound
    (weak duality, as in :func:`_dual_gap_closes`) at the multipliers of its relaxation,
    which takes each free interval's cost at its convex envelope (:class:`_SlaveTree`), the
    hull relaxation's bound.  Each node is rounded to an incumbent: the plan with every
    interval fixed to its relaxed net power's sign, a convex taut string, feasible by
    construction (and checked).  Best bound first; a node is split on its earliest interval
    inside its jump's window, one the relaxation mixes; a node the bound reaches within
    the gap of the incumbent is closed.  Every node holds plans (``P_B = 0`` is on both
    sides and keeps E at E_init), so none is closed for want of one.

    Returns:
        (p_b (T,) kW, its value (2) kW^2, the tree's lower bound kW^2, the sweeps taken)
        with the value within ``gap_rel`` (relative) or ``gap_abs`` (kW^2) of the bound,
        as the QP route proves.  None (the QP route then solves the problem): past its
        budget of sweeps (:data:`_BB_MAX_SWEEPS`) or a horizon of :data:`_BB_MAX_T`;
        where a sweep finds no multipliers; where a node's relaxed plan mixes no sides
        yet no rounding met its bound (round-off, or a tie the sweep resolved against
        the multipliers' signs).
    """
    assert problem.role == "slave"
    t = problem.horizon
    if t > _BB_MAX_T:
        return None
    tree = _SlaveTree(problem)
    found = _search(tree, np.full(t, -1), _budget(t), gap_rel, gap_abs)
    if found is None:
        return None
    p_b, value, bound = found
    return p_b, value, bound, tree.sweeps


def _budget(t: int) -> int:
    """The sweeps a tree may take at a horizon of ``t`` intervals (:data:`_BB_MAX_SWEEPS`)."""
    return max(16, _BB_MAX_SWEEPS * 24 // max(t, 24))


def _search(tree: _SlaveTree | _MasterTree, start: np.ndarray, budget: int, gap_rel: float,
            gap_abs: float, empty_nodes: bool = False) -> tuple[Any, float, float] | None:  # fmt: skip
    """The branch and bound of :func:`slave_branch_and_bound` and
    :func:`master_branch_and_bound` on ``tree`` (its ``node``, ``plan`` and ``sweeps``)
    from the node ``start`` (1 discharge, 0 charge, -1 free per interval): (the best
    plan's payload, its value, the tree's lower bound), or None.

    A node whose sweep finds no multipliers ends the search (a slave's nodes all hold
    plans: ``P_B = 0`` is on both sides), unless ``empty_nodes``: then a node below the
    root is closed as holding no plan (a master's interval fixed to one side may have no
    buffer power there that its ports can balance; the sweep finds no multipliers exactly
    where no plan keeps the energy bounds, its relaxation having the same drains' range
    per interval as the problem)."""
    best_p: Any = None
    best = np.inf
    tried: set[bytes] = set()
    heap: list[tuple[float, int, np.ndarray, np.ndarray]] = []
    order = itertools.count()  # ties of bound: the earlier node first
    floor = np.inf  # the least bound of the nodes closed by it

    def tol(value: float) -> float:
        return max(gap_rel * abs(value), gap_abs) if np.isfinite(value) else 0.0

    def visit(side: np.ndarray, parent: float) -> bool:
        """Bound and round a node; keep it open while it may hold a better plan.  False
        where the tree cannot go on: the sweep found no multipliers, or the node mixes
        no sides and yet stays open."""
        nonlocal best, best_p, floor
        found = tree.node(side)
        if found is None:  # no multipliers: no plan, or (a slave's) round-off
            return empty_nodes and parent > -np.inf  # a master's child: closed, empty
        bound, at_jump, net = found
        bound = max(bound, parent)  # its plans are some of its parent's
        rounded = np.where(side >= 0, side, (net >= 0.0).astype(int))
        key = rounded.astype(np.int8).tobytes()
        if key not in tried:
            tried.add(key)
            plan = tree.plan(rounded)
            if plan is not None and plan[1] < best:
                best_p, best = plan
        if bound >= best - tol(best):
            floor = min(floor, bound)
        elif not at_jump.any():
            return False  # its relaxed plan is a plan, so its rounding should have met it
        else:
            heapq.heappush(heap, (bound, next(order), side, at_jump))
        return True

    if not visit(start, -np.inf):
        return None
    while heap:
        if tree.sweeps >= budget:
            return None
        bound, _, side, at_jump = heapq.heappop(heap)
        if bound >= best - tol(best):
            floor = min(floor, bound)
            break  # every open node's bound is at least this one's
        k = int(np.flatnonzero(at_jump)[0])
        for direction in (1, 0):
            child = side.copy()
            child[k] = direction
            if not visit(child, bound):
                return None
    if best_p is None:
        return None
    return best_p, best, min(floor, best)


class _Ports:
    """A master's ports in its tie-break stage with every J = 0: port i in interval k
    costs ``omega_i (P - P_ref)^2`` over its band within its rating, ``D = [d_lo, d_hi]``.

    For a price ``mu`` of the balance (4) each port takes ``clip(P_ref + mu / (2 omega),
    D)``, so their sum ``s(mu)`` is piecewise linear and nondecreasing in ``mu``, with kinks
    where a port reaches an end of D (:attr:`kinks`, per interval)."""

    def __init__(self, problem: MmpcProblem) -> None:
        lo, hi = problem.terms().band
        rn = problem.p_rn[:, None]
        self.d_lo, self.d_hi = np.maximum(lo, -rn), np.minimum(hi, rn)  # (Ns, T)
        self.ref = problem.p_ref
        self.w = problem.omega[:, None]  # (Ns, 1)
        half = 2.0 * self.w
        kinks = np.concatenate([half * (self.d_lo - self.ref), half * (self.d_hi - self.ref)])
        self.kinks = np.sort(kinks, axis=0).T  # (T, 2 Ns)
        self.s_kinks = self.supply(self.kinks)  # (T, 2 Ns), nondecreasing along each row

    def take(self, mu: np.ndarray) -> np.ndarray:
        """(Ns, T, X) the ports' powers at prices ``mu`` (T, X)."""
        return np.clip(self.ref[:, :, None] + mu[None] / (2.0 * self.w[:, :, None]),
                       self.d_lo[:, :, None], self.d_hi[:, :, None])  # fmt: skip

    def supply(self, mu: np.ndarray) -> np.ndarray:
        """(T, X) ``s(mu)``, the ports' sum at prices ``mu`` (T, X)."""
        return self.take(mu).sum(axis=0)

    def price(self, s: np.ndarray) -> np.ndarray:
        """(T, X) a price at which the ports sum to ``s`` (T, X), clipped into their range
        (any price of a flat stretch: the ports' powers are the same along it)."""
        kinks, sk = self.kinks, self.s_kinks
        n = kinks.shape[1]
        # (np.count_nonzero's and np.clip's integers, without their Python wrappers)
        idx = np.add.reduce(sk[:, None, :] < s[:, :, None], axis=2, dtype=np.intp)  # (T, X)
        i1 = np.minimum(np.maximum(idx, 1), n - 1)
        rows = np.arange(s.shape[0])[:, None]
        m0, m1 = kinks[rows, i1 - 1], kinks[rows, i1]
        s0, s1 = sk[rows, i1 - 1], sk[rows, i1]
        den = np.where(s1 > s0, s1 - s0, 1.0)
        mu = m0 + np.clip((s - s0) / den, 0.0, 1.0) * (m1 - m0)
        return np.where(idx == 0, kinks[:, :1], np.where(idx == n, kinks[:, -1:], mu))

    def cost(self, p_r: np.ndarray) -> np.ndarray:
        """(T, X) the tie-break cost of port powers ``p_r`` (Ns, T, X)."""
        return np.sum(self.w[:, :, None] * (p_r - self.ref[:, :, None]) ** 2, axis=0)


def _master_sides(
    ports: _Ports, p_u: np.ndarray, lam: np.ndarray, problem: MmpcProblem
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``[(p_b, cost, p_r)`` charging, ``(p_b, cost, p_r)`` discharging``]`` at multipliers
    ``lam`` (T, X): each side's minimiser (:func:`_master_response`), its cost ``inf``
    where the side is empty."""
    bn, ec, ed = problem.p_bn, problem.eta_ch, problem.eta_dis
    s_min, s_max = ports.s_kinks[:, :1], ports.s_kinks[:, -1:]  # (T, 1)
    p_lo = np.maximum(-bn, -p_u[:, None] - s_max)
    p_hi = np.minimum(bn, -p_u[:, None] - s_min)
    # Both sides at once, side by side along the last axis (the same operations on each
    # element as one side at a time: the same bits, in half the calls).
    x = lam.shape[1]
    shape = lam.shape
    lo = np.concatenate([np.broadcast_to(p_lo, shape),
                         np.broadcast_to(np.maximum(0.0, p_lo), shape)], axis=1)  # fmt: skip
    hi = np.concatenate([np.broadcast_to(np.minimum(0.0, p_hi), shape),
                         np.broadcast_to(p_hi, shape)], axis=1)  # fmt: skip
    p = np.clip(-p_u[:, None] - ports.supply(np.concatenate([lam * ec, lam / ed], axis=1)), lo, hi)
    p_r = ports.take(ports.price(-p_u[:, None] - p))
    q = ports.cost(p_r) + np.concatenate([lam, lam], axis=1) * buffer_drain(p, ec, ed)
    q = np.where(lo <= hi, q, np.inf)  # an empty side
    return [(p[:, :x], q[:, :x], p_r[:, :, :x]), (p[:, x:], q[:, x:], p_r[:, :, x:])]


def _master_response(
    ports: _Ports, p_u: np.ndarray, lam: np.ndarray, problem: MmpcProblem
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_b, cost, p_r) at multipliers ``lam`` (T, X): each interval's minimiser of the
    ports' tie-break cost plus ``lam g(P_B)`` under the balance (4), P_B within its rating
    and the ports within D, solved on each side of 0 and the better side taken (the
    non-convex problem's; ties to charge).  On a side the drain is linear (slope ``c`` =
    ``lam / eta_dis`` or ``lam eta_ch``), so the ports take the price ``c`` and the buffer
    the rest, clipped to the side's range (the minimiser of a convex function of P_B on an
    interval), the ports then re-priced to the clipped balance."""
    (pc, qc, rc), (pd, qd, rd) = _master_sides(ports, p_u, lam, problem)
    take = qd < qc
    return np.where(take, pd, pc), np.where(take, qd, qc), np.where(take[None], rd, rc)


def _master_kinks(problem: MmpcProblem, ports: _Ports, p_u: np.ndarray) -> np.ndarray:
    """(T, K) each interval's kinks of its response in lam, sorted: a port's kink seen
    through either side's slope, and where the buffer reaches 0 or an end of its range
    from either side."""
    ec, ed, t = problem.eta_ch, problem.eta_dis, problem.horizon
    s_ends = -p_u[:, None] - np.column_stack([np.zeros(t), np.full(t, problem.p_bn),
                                              np.full(t, -problem.p_bn)])  # fmt: skip
    mu_ends = ports.price(s_ends)
    kinks = np.concatenate([ports.kinks * ed, ports.kinks / ec, mu_ends * ed, mu_ends / ec,
                            np.zeros((t, 1))], axis=1)  # fmt: skip
    kinks.sort(axis=1)
    return kinks


def master_plan(problem: MmpcProblem) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A master's two-stage optimum where every port can stay in its band.

    Stage 1, (2): its optimum is 0 exactly when some plan keeps every port in its band
    (within its rating) and the buffer within its bounds; the plan of stage 2 is one, so
    it proves stage 1 (J = 0).  Stage 2, the tie-break ``sum omega (P_R - P_ref)^2`` with
    J = 0, is the taut string of :func:`_sweep` with :func:`_master_response` as each
    interval's response, proven by its Lagrangian bound as a slave's plan is.

    Returns:
        (p_r (Ns, T) kW, p_b (T,) kW, the tie-break's value without its weight, kW^2),
        or None: a band lies outside its rating, no plan keeps every port in its band, or
        the bound does not prove the plan (the QP route then solves the problem).
    """
    assert problem.role == "master"
    if problem.tie_break == 0.0 or problem.horizon > _SWEEP_MAX_T:
        return None
    ports = _Ports(problem)
    if np.any(ports.d_lo > ports.d_hi):
        return None
    p_u = problem.terms().p_u
    s_min, s_max = ports.s_kinks[:, 0], ports.s_kinks[:, -1]
    if np.any(np.maximum(-problem.p_bn, -p_u - s_max) > np.minimum(problem.p_bn, -p_u - s_min)):
        return None  # an interval whose balance no buffer power within its rating can take
    ec, ed, dt = problem.eta_ch, problem.eta_dis, problem.dt_h
    t = problem.horizon
    kinks = _master_kinks(problem, ports, p_u)
    # (T, K + 1) the response at every kink and at lam = 0, in one call (columnwise: the
    # same bits as two calls)
    at = np.concatenate([kinks, np.zeros((t, 1))], axis=1)
    both = buffer_drain(_master_response(ports, p_u, at, problem)[0], ec, ed)
    own, free = both[:, :-1], both[:, -1]
    grid = np.unique(kinks)
    drains = np.empty((t, grid.size))
    for k in range(t):  # each interval's response is linear between its own kinks
        drains[k] = np.interp(grid, kinks[k], own[k])
    lam = _sweep(grid, drains, free, (problem.e_init - problem.e_min) / dt,
                 (problem.e_init - problem.e_max) / dt)  # fmt: skip
    if lam is None:
        return None
    p_b, cost, p_r = (a[..., 0] for a in _master_response(ports, p_u, lam[:, None], problem))
    balance = p_r.sum(axis=0) + p_b + p_u  # (4): 0 up to round-off
    if np.abs(balance).max() > _FEAS_REL * max(float(np.abs(p_u).max()), problem.p_bn, 1.0):
        return None
    value = float(np.sum(ports.cost(p_r[:, :, None])))
    bound = _dual_gap_closes(problem, lam, p_b, cost, value)
    if bound is None:
        return None
    return p_r, p_b, value


class _MasterTree:
    """A master's tie-break stage (J = 0, every port within its band) for
    :func:`master_branch_and_bound`: the taut string of a node and of a plan with every
    direction fixed, as :class:`_SlaveTree`'s with :func:`_master_sides` as each interval's
    response on a side.

    Each side's drain is linear in lam between the interval's kinks
    (:func:`_master_kinks`), so it is interpolated onto the grid of all of them exactly.
    A free interval takes the better side: discharging below the multiplier where the
    sides cost the same (their difference is nondecreasing in lam: its slope is the
    discharge's drain less the charge's), charging above; that jump (located between the
    interval's kinks by the sides' costs, linearly) is held as a window ``lam_J -+ eps``
    of the grid, the discharge's drain at its start and the charge's at its end, the
    convex hull of the two modes, as in :class:`_SlaveTree`.  Where the jump is located
    only roughly the node's bound is still a bound: it is the dual function at the
    sweep's multipliers, the true per-interval minima (weak duality); only its tightness
    depends on the multipliers."""

    def __init__(self, problem: MmpcProblem, ports: _Ports, p_u: np.ndarray) -> None:
        self.problem, self.ports, self.p_u = problem, ports, p_u
        ec, ed = problem.eta_ch, problem.eta_dis
        bn = problem.p_bn
        self.hi_s = (problem.e_init - problem.e_min) / problem.dt_h
        self.lo_s = (problem.e_init - problem.e_max) / problem.dt_h
        s_min, s_max = ports.s_kinks[:, 0], ports.s_kinks[:, -1]
        p_lo = np.maximum(-bn, -p_u - s_max)
        p_hi = np.minimum(bn, -p_u - s_min)
        # an interval whose buffer range lies on one side of 0 takes that side only
        self.start = np.where(p_hi < 0.0, 0, np.where(p_lo > 0.0, 1, -1))
        kinks = _master_kinks(problem, ports, p_u)  # (T, K)
        # the sides at every kink and at lam = 0, in one call (columnwise: the same bits)
        (pc, qc, _), (pd, qd, _) = _master_sides(ports, p_u, np.concatenate(
            [kinks, np.zeros((problem.horizon, 1))], axis=1), problem)  # fmt: skip
        zero_c, zero_d = pc[:, -1], pd[:, -1]
        pc, qc, pd, qd = pc[:, :-1], qc[:, :-1], pd[:, :-1], qd[:, :-1]
        dc, dd = buffer_drain(pc, ec, ed), buffer_drain(pd, ec, ed)
        self.grid = grid = np.unique(kinks)
        t = problem.horizon
        self.drain_c, self.drain_d = np.empty((t, grid.size)), np.empty((t, grid.size))
        for k in range(t):
            self.drain_c[k] = np.interp(grid, kinks[k], dc[k])
            self.drain_d[k] = np.interp(grid, kinks[k], dd[k])
        # The jump: where qd - qc (nondecreasing) turns positive.  Between two kinks each
        # side's cost is quadratic in lam with the side's drain as its slope, so the
        # difference is the quadratic through its value at the first kink and its slopes
        # at both: its root there.  Past the last kink (before the first) the responses
        # are constant and the difference linear.  +inf: discharging is never worse; -inf:
        # charging always is better.
        diff = qd - qc
        slope = dd - dc  # (T, K), the difference's slope
        jump = np.full(t, np.nan)
        for i in np.flatnonzero(self.start < 0).tolist():
            row, at, g = diff[i], kinks[i], slope[i]
            above = np.flatnonzero(row > 0.0)
            if not above.size:
                jump[i] = at[-1] - row[-1] / g[-1] if g[-1] > 0.0 else np.inf
            elif above[0] == 0:
                jump[i] = at[0] - row[0] / g[0] if g[0] > 0.0 else -np.inf
            else:
                j = int(above[0])
                h = float(at[j] - at[j - 1])
                q0, g0, g1 = float(row[j - 1]), float(g[j - 1]), float(g[j])
                a2 = (g1 - g0) / (2.0 * h) if h > 0.0 else 0.0
                disc = g0 * g0 - 4.0 * a2 * q0
                den = g0 + np.sqrt(disc) if disc >= 0.0 else 0.0
                x = -2.0 * q0 / den if den > 0.0 else h * q0 / (q0 - float(row[j]))
                jump[i] = at[j - 1] + min(max(x, 0.0), h)
        self.jump = jump
        self.eps = _JUMP_WINDOW * np.maximum(np.abs(np.nan_to_num(jump, posinf=0.0,
                                                                  neginf=0.0)), 1.0)  # fmt: skip
        self.free_c = buffer_drain(zero_c, ec, ed)
        self.free_d = buffer_drain(zero_d, ec, ed)
        self.sweeps = 0

    def _string(self, side: np.ndarray) -> np.ndarray | None:
        """The node's multipliers by the sweep (None where it finds none)."""
        self.sweeps += 1
        free = side < 0
        jumping = free & np.isfinite(self.jump)
        if jumping.any():
            at, eps = self.jump[jumping], self.eps[jumping]
            grid = np.sort(np.concatenate([self.grid, at - eps, at + eps]))
            dc = np.array([np.interp(grid, self.grid, r) for r in self.drain_c])
            dd = np.array([np.interp(grid, self.grid, r) for r in self.drain_d])
        else:
            grid, dc, dd = self.grid, self.drain_c, self.drain_d
        # discharge where fixed so, and a free interval below its jump (its window's start)
        below = np.where(free[:, None], grid[None, :] <= np.nan_to_num(
            self.jump, nan=np.inf)[:, None] - np.where(jumping, self.eps, 0.0)[:, None],
            side[:, None] == 1)  # fmt: skip
        drains = np.where(below, dd, dc)
        # (as the rows: a free interval discharges up to its window's start)
        at_zero = np.where(free, 0.0 <= np.nan_to_num(self.jump, nan=np.inf)
                           - np.where(jumping, self.eps, 0.0), side == 1)  # fmt: skip
        return _sweep(grid, drains, np.where(at_zero, self.free_d, self.free_c), self.hi_s,
                      self.lo_s)  # fmt: skip

    def _at(self, side: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, ...]:
        """(p_b, cost, p_r, discharging) at ``lam``: each interval's side (a free one's
        better side)."""
        (pc, qc, rc), (pd, qd, rd) = _master_sides(self.ports, self.p_u, lam[:, None],
                                                   self.problem)  # fmt: skip
        pc, qc, rc, pd, qd, rd = pc[:, 0], qc[:, 0], rc[..., 0], pd[:, 0], qd[:, 0], rd[..., 0]
        # a free interval: the side the sweep's grid gave it (below its jump: discharge);
        # its cost the lesser of the two, the true minimum the bound must take
        dis = np.where(side < 0, lam < np.nan_to_num(self.jump, nan=np.inf), side == 1)
        cost = np.where(side < 0, np.minimum(qd, qc), np.where(dis, qd, qc))
        return (np.where(dis, pd, pc), cost, np.where(dis[None], rd, rc),
                np.stack([pc, pd]))  # fmt: skip

    def node(self, side: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(the node's Lagrangian bound kW^2, its intervals inside their jump's window, the
        relaxed plan's buffer power kW), or None where the sweep finds no multipliers."""
        lam = self._string(side)
        if lam is None:
            return None
        p_b, cost, _, both = self._at(side, lam)
        bound = _lagrangian_bound(cost, lam, self.hi_s, self.lo_s)
        jumping = (side < 0) & np.isfinite(self.jump)
        inside = jumping & (np.abs(lam - np.nan_to_num(self.jump)) < self.eps)
        if inside.any():  # the sides mixed as the grid interpolates them
            k = np.flatnonzero(inside)
            start, end = self.jump[k] - self.eps[k], self.jump[k] + self.eps[k]
            share = (end - lam[k]) / (end - start)  # of the discharge
            p_b = p_b.copy()
            p_b[k] = share * both[1][k] + (1.0 - share) * both[0][k]
        return bound, inside, p_b

    def plan(self, side: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], float] | None:
        """The best plan with every direction fixed (a convex problem: its taut string),
        ``((p_r, p_b), its tie-break value)``, or None where the sweep finds none or it
        breaks the balance (4) or the energy bounds."""
        lam = self._string(side)
        if lam is None:
            return None
        p_b, _, p_r, _ = self._at(side, lam)
        pr = self.problem
        balance = p_r.sum(axis=0) + p_b + self.p_u
        if np.abs(balance).max() > _FEAS_REL * max(float(np.abs(self.p_u).max()), pr.p_bn, 1.0):
            return None
        if not _within(buffer_drain(p_b, pr.eta_ch, pr.eta_dis), self.hi_s, self.lo_s):
            return None
        return (p_r, p_b), float(self.ports.cost(p_r[:, :, None]).sum())


def master_branch_and_bound(
    problem: MmpcProblem, gap_rel: float, gap_abs: float
) -> tuple[np.ndarray, np.ndarray, float, float, int] | None:
    """A master's two-stage optimum where every port can stay in its band but the
    Lagrangian bound of :func:`master_plan`'s sweep falls short (E_max binding: the
    tie-break's intervals are not convex in the drain): branch and bound on the
    intervals' directions, every node a taut string (:class:`_MasterTree`), as
    :func:`slave_branch_and_bound` does for a slave.  Stage 1, (2) = 0, holds for every
    plan the tree returns (every port within its band); the tie-break is proven within
    ``gap_rel`` / ``gap_abs`` (kW^2, of its value without its weight), as the QP route's
    stage 2 proves it.

    Returns:
        (p_r (Ns, T) kW, p_b (T,) kW, the tie-break's value kW^2, the tree's bound kW^2,
        the sweeps taken), or None (the QP route solves the problem): a band outside its
        rating, an interval no buffer power can balance, a horizon past
        :data:`_BB_MAX_T`, or the tree could not prove a plan (as
        :func:`slave_branch_and_bound`)."""
    assert problem.role == "master"
    t = problem.horizon
    if problem.tie_break == 0.0 or t > _BB_MAX_T:
        return None
    ports = _Ports(problem)
    if np.any(ports.d_lo > ports.d_hi):
        return None
    p_u = problem.terms().p_u
    s_min, s_max = ports.s_kinks[:, 0], ports.s_kinks[:, -1]
    if np.any(np.maximum(-problem.p_bn, -p_u - s_max) > np.minimum(problem.p_bn, -p_u - s_min)):
        return None
    tree = _MasterTree(problem, ports, p_u)
    found = _search(tree, tree.start, _budget(t), gap_rel, gap_abs, empty_nodes=True)
    if found is None:
        return None
    (p_r, p_b), value, bound = found
    return p_r, p_b, value, bound, tree.sweeps
