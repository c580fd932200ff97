"""The exact MMPC solve: the convex QP of SPEC-NOTES, solved by Clarabel.

Why Clarabel: it is an interior-point solver for convex QPs (and cones) with a plain
``min 1/2 x'Px + q'x  s.t.  Ax + s = b, s in K`` interface over scipy sparse matrices, a
wheel on PyPI with no system dependencies, and iterates to 1e-8 relative accuracy in a few
milliseconds at the paper's size -- the same yardstick accuracy at network size.  HiGHS's QP
interface would need a hand-built Hessian model per call and OSQP (first-order) converges
to lower accuracy, which would blur the GA's gap measurement.

Formulation (all powers in per-unit of ``base = max(P_RN, P_BN)``, energy in base-hours):

* master, variables ``[P_R (Ns*T), u (Ns*T), l (Ns*T), d (T), c (T)]``:
  ``min sum_i omega_i sum_k (u^2 + l^2 + eps (P_R - P_ref)^2) + mu sum (d + c)``
  with ``P_R - u <= hi``, ``P_R + l >= lo``, ``u, l >= 0`` (so ``J = u - l`` at the optimum),
  the balance (4) ``d - c + sum_i P_R = -P_U`` as an equality, ``|P_R| <= P_RN`` (9),
  ``0 <= d, c <= P_BN`` and ``E_min <= E(k) <= E_max`` (8) with
  ``E(k) = E_init - dt sum_{m<=k} (d/eta_dis - eta_ch c)`` (6)-(7) split into discharge d
  and charge c.
* slave: variables ``[d, c]``, ``min sum (sum_i P_R + d - c + P_U)^2 + mu sum (d + c)``.

The split is exact whenever charge and discharge are not both needed in one interval; the
tiny ``mu`` makes simultaneous charge and discharge costly so the solver does not use it
to burn energy.  The plan's ``P_B = d - c`` is re-checked through the true recursion (6)-(7)
in :func:`ger_abm.control.mmpc.finish_plan`.
"""

from __future__ import annotations

import heapq
from typing import TYPE_CHECKING

import clarabel
import numpy as np
from scipy import sparse

if TYPE_CHECKING:
    from ger_abm.control._checks import FloatArray
    from ger_abm.control.mmpc import MmpcProblem

_MU = 1e-7
_OVERLAP_KW = 1e-5


def _settings(max_iter: int) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = max_iter
    s.tol_gap_abs = 1e-10
    s.tol_gap_rel = 1e-10
    s.tol_feas = 1e-10
    s.presolve_enable = False  # keeps the solver's data updatable between B&B nodes
    return s


def _energy_rows(problem: MmpcProblem, base: float) -> tuple[sparse.csc_matrix, np.ndarray]:
    """Rows ``G @ [d, c] <= h`` for E_min <= E(k) <= E_max, in base units."""
    t = problem.horizon
    lower = sparse.csc_matrix(np.tril(np.ones((t, t))))
    drain = sparse.hstack(
        [lower * (problem.dt_h / problem.eta_dis), lower * (-problem.dt_h * problem.eta_ch)]
    )
    g = sparse.vstack([drain, -drain]).tocsc()
    h = np.concatenate(
        [
            np.full(t, (problem.e_init - problem.e_min) / base),
            np.full(t, (problem.e_max - problem.e_init) / base),
        ]
    )
    return g, h


def solve_exact(
    problem: MmpcProblem, *, max_iter: int = 200, max_nodes: int = 400
) -> tuple[FloatArray, FloatArray, bool, str, int, dict[str, object]]:
    """Solve the problem's QP.

    Args:
        problem: a master or slave problem.
        max_iter: Clarabel's iteration limit.
        max_nodes: QPs allowed to the branch and bound on charge/discharge directions when
            the relaxation is not tight.

    Returns:
        (p_r (Ns, T) kW, p_b (T,) kW, converged, message, iterations, extras) with extras
        ``lower_bound`` (of the objective (2) plus tie-break), ``proven_optimal`` and
        ``qp_solves``.
    """
    from ger_abm.control.mmpc import port_band, u_layer_power

    ns, t = problem.n_ports, problem.horizon
    base = max(float(problem.p_rn.max()), problem.p_bn)
    p_u = u_layer_power(problem.p_u_var, problem.p_ref) / base
    g_e, h_e = _energy_rows(problem, base)
    eye_t = sparse.identity(t, format="csc")
    bn = problem.p_bn / base
    # Buffer bounds 0 <= d, c <= P_BN, shared by both roles.
    g_b = sparse.vstack([-sparse.identity(2 * t), sparse.identity(2 * t)]).tocsc()
    h_b = np.concatenate([np.zeros(2 * t), np.full(2 * t, bn)])

    if problem.role == "slave":
        assert problem.p_r_given is not None
        r = problem.p_r_given.sum(axis=0) / base + p_u
        p_mat = sparse.bmat([[2 * eye_t, -2 * eye_t], [-2 * eye_t, 2 * eye_t]], format="csc")
        q = np.concatenate([2 * r + _MU, -2 * r + _MU])
        a = sparse.vstack([g_e, g_b]).tocsc()
        b = np.concatenate([h_e, h_b])
        cones = [clarabel.NonnegativeConeT(a.shape[0])]
        const = float(np.sum(r**2))
        x, ok, msg, n_it, info = _solve_fixing_directions(
            p_mat, q, a, b, cones, const, base, bn, t, 0, max_iter, max_nodes
        )
        d, c = x[:t], x[t:]
        return problem.p_r_given.copy(), (d - c) * base, ok, msg, n_it, info

    n = ns * t
    w = np.repeat(problem.omega, t)
    eps = problem.tie_break
    ref = problem.p_ref.ravel() / base
    lo, hi = (v.ravel() / base for v in port_band(problem.p_ref, problem.alpha))
    rn = np.repeat(problem.p_rn / base, t)
    diag = np.concatenate([2 * w * eps, 2 * w, 2 * w, np.zeros(2 * t)])
    p_mat = sparse.diags(diag, format="csc")
    q = np.concatenate([-2 * w * eps * ref, np.zeros(2 * n), np.full(2 * t, _MU)])
    eye_n = sparse.identity(n, format="csc")
    zn = sparse.csc_matrix((n, n))
    ztn = sparse.csc_matrix((2 * t, n))
    z4tn = sparse.csc_matrix((4 * t, n))
    sum_ports = sparse.hstack([eye_t] * ns).tocsc()
    # Equality (4): sum_i P_R + d - c = -P_U.
    a_eq = sparse.hstack([sum_ports, sparse.csc_matrix((t, 2 * n)), eye_t, -eye_t])
    b_eq = -p_u
    # Inequalities.
    a_in = sparse.bmat(
        [
            [eye_n, -eye_n, zn, None],  # P_R - u <= hi
            [-eye_n, zn, -eye_n, None],  # -P_R - l <= -lo
            [zn, -eye_n, zn, None],  # u >= 0
            [zn, zn, -eye_n, None],  # l >= 0
            [eye_n, zn, zn, None],  # P_R <= P_RN
            [-eye_n, zn, zn, None],  # -P_R <= P_RN
            [ztn, ztn, ztn, g_e],  # energy bounds (8)
            [z4tn, z4tn, z4tn, g_b],  # buffer power bounds (8)
        ],
        format="csc",
    )
    b_in = np.concatenate([hi, -lo, np.zeros(n), np.zeros(n), rn, rn, h_e, h_b])
    a = sparse.vstack([a_eq, a_in]).tocsc()
    b = np.concatenate([b_eq, b_in])
    cones = [clarabel.ZeroConeT(t), clarabel.NonnegativeConeT(a_in.shape[0])]
    const = float(np.sum(w * eps * ref**2))
    x, ok, msg, n_it, info = _solve_fixing_directions(
        p_mat, q, a, b, cones, const, base, bn, t, 3 * n, max_iter, max_nodes
    )
    d, c = x[3 * n : 3 * n + t], x[3 * n + t :]
    p_r = x[:n].reshape(ns, t) * base
    return p_r, (d - c) * base, ok, msg, n_it, info


def _solve_fixing_directions(
    p_mat: sparse.csc_matrix,
    q: np.ndarray,
    a: sparse.csc_matrix,
    b: np.ndarray,
    cones: list[object],
    const: float,
    base: float,
    bn: float,
    t: int,
    dc_start: int,
    max_iter: int,
    max_nodes: int,
    gap_rel: float = 1e-4,
    gap_abs: float = 1e-3,
) -> tuple[np.ndarray, bool, str, int, dict[str, object]]:
    """Solve the QP; where the relaxation charges and discharges at once, branch and bound.

    The last ``2T`` rows of ``b`` are the caps ``d <= P_BN``, ``c <= P_BN``; ``x`` holds d
    and c at ``dc_start``.  The split relaxation may burn energy by charging and discharging
    in one interval (only useful to it when E_max binds); then it is only a lower bound.
    Branch on the interval with the largest overlap (discharge only / charge only: a zero
    cap), best bound first, until every open node's bound is within ``gap_rel`` (relative) or
    ``gap_abs`` (kW^2, absolute) of the incumbent -- "optimal" means optimal within these --
    or ``max_nodes`` QPs have been solved.  A node whose solution has no overlap
    is feasible for the true recursion (6)-(7).  The first incumbent fixes every interval to
    the sign of the relaxed net power.
    """
    n_it = 0
    qp = _Qp(p_mat, q, a, b, cones, max_iter)

    def solve(fixed: np.ndarray) -> tuple[np.ndarray, float, bool, str, float, int]:
        nonlocal n_it
        bb = b.copy()
        bb[-2 * t : -t] = np.where(fixed == 0, 0.0, bn)  # fixed to charge: d = 0
        bb[-t:] = np.where(fixed == 1, 0.0, bn)  # fixed to discharge: c = 0
        xx, okk, mm, it = qp.solve(bb)
        n_it += it
        d, c = xx[dc_start : dc_start + t], xx[dc_start + t : dc_start + 2 * t]
        # The objective (2) plus tie-break, without the tiny throughput term mu (d + c).
        value = (qp.value(xx) - _MU * float(np.sum(d + c)) + const) * base**2
        overlap = np.minimum(d, c) * base
        worst = int(np.argmax(overlap))
        return xx, value, okk, mm, float(overlap[worst]), worst

    free = np.full(t, -1)
    x, value, ok, msg, overlap, worst = solve(free)
    if not ok or overlap <= _OVERLAP_KW:
        return x, ok, msg, n_it, {"lower_bound": value, "proven_optimal": ok, "qp_solves": 1}
    lower_root = value
    d, c = x[dc_start : dc_start + t], x[dc_start + t : dc_start + 2 * t]
    signs = ((d - c) >= 0.0).astype(int)
    best_x, best, ok_b, _, _, _ = solve(signs)
    if not ok_b:
        best = np.inf
    heap: list[tuple[float, int, np.ndarray, int]] = [(value, 0, free, worst)]
    counter, nodes = 1, 2
    proved = False

    floor = np.inf  # the least bound of the nodes pruned by bound

    def pruned(bound: float) -> bool:
        nonlocal floor
        if bound >= best - max(gap_rel * abs(best), gap_abs):
            floor = min(floor, bound)
            return True
        return False

    while heap and nodes < max_nodes:
        bound, _, fixed, k = heapq.heappop(heap)
        if pruned(bound):
            proved = True
            break
        for direction in (1, 0):
            child = fixed.copy()
            child[k] = direction
            xc, vc, okc, _, ovc, wc = solve(child)
            nodes += 1
            if not okc or pruned(vc):
                continue
            if ovc <= _OVERLAP_KW:
                best_x, best = xc, vc
                continue
            heapq.heappush(heap, (vc, counter, child, wc))
            counter += 1
            # Rounding: fix the child's free intervals to the sign of its net power.  A good
            # incumbent early prunes most of the tree.
            dc = xc[dc_start : dc_start + t] - xc[dc_start + t : dc_start + 2 * t]
            rounded = np.where(child >= 0, child, (dc >= 0.0).astype(int))
            xr, vr, okr, _, ovr, _ = solve(rounded)
            nodes += 1
            if okr and ovr <= _OVERLAP_KW and vr < best:
                best_x, best = xr, vr
    else:
        proved = not heap
    info: dict[str, object] = {"lower_bound": lower_root, "qp_solves": nodes}
    if not np.isfinite(best):
        info["proven_optimal"] = False
        return x, False, f"{msg}; no plan without simultaneous charge and discharge", n_it, info
    gap = (
        f"optimal within {gap_rel:g} rel / {gap_abs:g} abs"
        if proved
        else f"node limit {max_nodes}: within [{lower_root:.6g}, {best:.6g}]"
    )
    msg = (
        f"{msg}; relaxation not tight (charge and discharge overlapped by {overlap:.3g} kW, "
        f"bound {lower_root:.6g}): branch and bound on directions, {nodes} QPs, {gap}"
    )
    # A valid lower bound: the least relaxation among open and pruned nodes.
    info["lower_bound"] = float(min(best, floor, *(node[0] for node in heap)))
    info["proven_optimal"] = proved
    return best_x, True, msg, n_it, info


class _Qp:
    """One Clarabel solver, set up once, re-solved for new right-hand sides ``b``."""

    def __init__(
        self,
        p_mat: sparse.csc_matrix,
        q: np.ndarray,
        a: sparse.csc_matrix,
        b: np.ndarray,
        cones: list[object],
        max_iter: int,
    ) -> None:
        self.p_mat, self.q = p_mat, q
        self.solver = clarabel.DefaultSolver(
            sparse.triu(p_mat, format="csc"), q, a, b, cones, _settings(max_iter)
        )

    def solve(self, b: np.ndarray | None = None) -> tuple[np.ndarray, bool, str, int]:
        if b is not None:
            self.solver.update(b=b)
        sol = self.solver.solve()
        status = sol.status
        ok = status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
        x = np.asarray(sol.x, dtype=float)
        return x, bool(ok), f"clarabel: {status}", int(sol.iterations)

    def value(self, x: np.ndarray) -> float:
        return 0.5 * float(x @ (self.p_mat @ x)) + float(self.q @ x)
