"""The GA solve of the MMPC, as in the paper, with plans feasible by construction.

The paper solves (2)-(10) with a genetic algorithm.  A plain GA over the 48 port powers with
(4) and (8) as penalty constraints ends feasible but 100-440 times above the optimum (measured
while planning), so this module encodes the problem so that every individual is feasible:

* **Genes** ``g(k) in [0, 1]``, one per interval: where the buffer power ``P_B(k)`` lies in
  the interval that keeps (8) -- ``|P_B| <= P_BN`` and ``E_min <= E(k) <= E_max`` given the
  energy ``E(k-1)`` left by the earlier genes -- and that the R-ports can balance under (9).
  Decoding walks the horizon once, vectorised over the population.
* **Port split.**  Given ``P_B(k)``, the balance (4) fixes the ports' total
  ``S(k) = -P_U(k) - P_B(k)``; the split of S over the ports that minimises
  ``sum_i omega_i (J_i^2 + eps (P_Ri - P_Ri^ref)^2)`` under (9) is a separable convex problem
  solved exactly (the stationarity condition is piecewise linear in its multiplier:
  :func:`split_ports`).  So the GA searches the buffer trajectory, the decoder the rest.
* **Seeds**: the medium-time dispatch (``P_R = P_ref``) is always in the first population;
  a warm start (the previous period's plan shifted by one interval) adds itself and
  perturbations of itself.

A slave has no port decisions: its genes place ``P_B`` in its feasible interval and the
fitness is the balance mismatch of (2) with ``gamma = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from pymoo.algorithms.soo.nonconvex.ga import GA
from pymoo.core.problem import Problem
from pymoo.optimize import minimize

from ger_abm.control.problem import (
    MmpcProblem,
    MmpcResult,
    buffer_drain,
    port_band,
    u_layer_power,
)
from ger_abm.errors import ConfigError

if TYPE_CHECKING:
    from ger_abm.control._checks import FloatArray

_EPS_MIN = 1e-9


@dataclass(frozen=True)
class _Prepared:
    """Per-problem constants of the decoder, arrays laid out (T, Ns)."""

    p_u: FloatArray  # (T,)
    lo: FloatArray  # (T, Ns)
    hi: FloatArray
    ref: FloatArray
    w: FloatArray  # (Ns,)
    rn: FloatArray  # (Ns,)
    eps: float
    given_sum: FloatArray | None  # (T,) for a slave


def _prepare(problem: MmpcProblem) -> _Prepared:

    lo, hi = port_band(problem.p_ref, problem.alpha)
    given = None if problem.p_r_given is None else problem.p_r_given.sum(axis=0)
    return _Prepared(
        p_u=u_layer_power(problem.p_u_var, problem.p_ref),
        lo=lo.T.copy(),
        hi=hi.T.copy(),
        ref=problem.p_ref.T.copy(),
        w=problem.omega if problem.role == "master" else np.ones(problem.n_ports),
        rn=problem.p_rn.copy(),
        eps=max(problem.tie_break, _EPS_MIN),
        given_sum=given,
    )


def _port_inverse(lam: np.ndarray, c: _Prepared) -> np.ndarray:
    """P_i(lambda): the port power whose marginal cost is lambda, clipped to (9).

    Args:
        lam: (..., T, Ns) multipliers.

    Returns:
        (..., T, Ns) kW.
    """
    two_w = 2.0 * c.w
    x = lam / two_w
    below = (x + c.lo + c.eps * c.ref) / (1.0 + c.eps)
    above = (x + c.hi + c.eps * c.ref) / (1.0 + c.eps)
    middle = c.ref + x / c.eps
    lam_lo = two_w * c.eps * (c.lo - c.ref)
    lam_hi = two_w * c.eps * (c.hi - c.ref)
    p = np.where(lam < lam_lo, below, np.where(lam <= lam_hi, middle, above))
    return np.clip(p, -c.rn, c.rn)


def _marginal(p: np.ndarray, c: _Prepared) -> np.ndarray:
    """d/dP of omega (J^2 + eps (P - ref)^2) at p, (..., T, Ns)."""
    return 2.0 * c.w * (np.maximum(p - c.hi, 0.0) - np.maximum(c.lo - p, 0.0) + c.eps * (p - c.ref))


def split_ports(s_kw: ArrayLike, c: _Prepared) -> np.ndarray:
    """Split each interval's port total over the ports at least cost, exactly.

    Minimises ``sum_i omega_i (J_i^2 + eps (P_i - ref_i)^2)`` subject to ``sum_i P_i = S`` and
    ``|P_i| <= P_RNi``.  Every ``P_i(lambda)`` is piecewise linear in the multiplier, with
    breakpoints where a port enters or leaves its band or hits its rating, so the total is
    too: evaluate it at all breakpoints and interpolate in the bracketing segment.

    Args:
        s_kw: (..., T) kW, the ports' total; clipped to ``+-sum P_RN``.

    Returns:
        (..., T, Ns) kW.
    """
    s = np.clip(np.asarray(s_kw, dtype=float), -c.rn.sum(), c.rn.sum())
    points = np.stack(
        [c.lo, c.hi, np.broadcast_to(-c.rn, c.lo.shape), np.broadcast_to(c.rn, c.lo.shape)], axis=-1
    )  # (T, Ns, 4)
    lam_b = _marginal(np.moveaxis(points, -1, 0), c)  # (4, T, Ns)
    lam_b = np.sort(np.moveaxis(lam_b, 0, -1).reshape(lam_b.shape[1], -1), axis=-1)  # (T, K)
    # Total port power at every breakpoint: (T, K).
    totals = _port_inverse(lam_b[..., None], _broadcast_k(c)).sum(axis=-1)
    k = lam_b.shape[-1]
    idx = np.sum(totals < s[..., None], axis=-1)  # (..., T)
    idx = np.clip(idx, 1, k - 1)
    lam_b_full = np.broadcast_to(lam_b, (*s.shape, k))
    totals_full = np.broadcast_to(totals, (*s.shape, k))
    l0 = np.take_along_axis(lam_b_full, (idx - 1)[..., None], axis=-1)[..., 0]
    l1 = np.take_along_axis(lam_b_full, idx[..., None], axis=-1)[..., 0]
    s0 = np.take_along_axis(totals_full, (idx - 1)[..., None], axis=-1)[..., 0]
    s1 = np.take_along_axis(totals_full, idx[..., None], axis=-1)[..., 0]
    span = s1 - s0
    frac = np.divide(s - s0, span, out=np.zeros_like(s), where=span > 0)
    lam = l0 + np.clip(frac, 0.0, 1.0) * (l1 - l0)
    return _port_inverse(lam[..., None], c)


def _broadcast_k(c: _Prepared) -> _Prepared:
    """The constants with a breakpoint axis inserted before the port axis: (T, 1, Ns)."""
    return _Prepared(
        p_u=c.p_u,
        lo=c.lo[:, None, :],
        hi=c.hi[:, None, :],
        ref=c.ref[:, None, :],
        w=c.w,
        rn=c.rn,
        eps=c.eps,
        given_sum=c.given_sum,
    )


def _buffer_window(
    problem: MmpcProblem, c: _Prepared, k: int, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feasible P_B(k) given E(k-1) = e: (lo, hi, shortfall), each shaped like e."""
    dt = problem.dt_h
    lo_b = np.maximum(-problem.p_bn, -(problem.e_max - e) / (problem.eta_ch * dt))
    hi_b = np.minimum(problem.p_bn, (e - problem.e_min) * problem.eta_dis / dt)
    if c.given_sum is not None:  # slave: the ports are given, any P_B is balanceable
        return lo_b, hi_b, np.zeros_like(e)
    rn_sum = c.rn.sum()
    lo_p, hi_p = -c.p_u[k] - rn_sum, -c.p_u[k] + rn_sum
    lo, hi = np.maximum(lo_b, lo_p), np.minimum(hi_b, hi_p)
    short = np.maximum(lo - hi, 0.0)
    # No P_B satisfies both: keep the buffer's physical limits, the ports take the rest.
    nearest = np.clip(np.clip(0.0, lo_p, hi_p), lo_b, hi_b)
    lo = np.where(short > 0, nearest, lo)
    hi = np.where(short > 0, nearest, hi)
    return lo, hi, short


def _step_energy(problem: MmpcProblem, e: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    drain = buffer_drain(p_b, problem.eta_ch, problem.eta_dis)  # (6)-(7)
    return np.clip(e - problem.dt_h * drain, problem.e_min, problem.e_max)


def _power_for_energy(problem: MmpcProblem, e_from: np.ndarray, e_to: np.ndarray) -> np.ndarray:
    """The buffer power (kW) that takes the energy from e_from to e_to in one interval, (6)-(7)."""
    drain = (e_from - e_to) / problem.dt_h
    return np.where(drain > 0, drain * problem.eta_dis, drain / problem.eta_ch)


def decode(
    problem: MmpcProblem, genes: ArrayLike, c: _Prepared | None = None, encoding: str = "energy"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Genes (pop, T) in [0, 1] -> (p_b (pop, T) kW, p_r (pop, Ns, T) kW, shortfall (pop,) kW).

    ``encoding="energy"``: gene k is the target energy at the end of interval k, as a
    fraction of ``[E_min, E_max]``; the buffer power that reaches it is clipped to the
    feasible window.  ``encoding="power"``: gene k places P_B(k) inside the window.
    """
    c = c or _prepare(problem)
    g = np.clip(np.atleast_2d(np.asarray(genes, dtype=float)), 0.0, 1.0)
    pop, t = g.shape
    e = np.full(pop, problem.e_init)
    p_b = np.empty((pop, t))
    shortfall = np.zeros(pop)
    span_e = problem.e_max - problem.e_min
    for k in range(t):
        lo, hi, short = _buffer_window(problem, c, k, e)
        if encoding == "energy":
            target = problem.e_min + g[:, k] * span_e
            p_b[:, k] = np.clip(_power_for_energy(problem, e, target), lo, hi)
        else:
            p_b[:, k] = lo + g[:, k] * (hi - lo)
        shortfall += short
        e = _step_energy(problem, e, p_b[:, k])
    if c.given_sum is not None:
        assert problem.p_r_given is not None
        p_r = np.broadcast_to(problem.p_r_given, (pop, *problem.p_r_given.shape))
    else:
        p_r = np.swapaxes(split_ports(-c.p_u - p_b, c), -1, -2)
    return p_b, p_r, shortfall


def encode(
    problem: MmpcProblem, p_b: ArrayLike, c: _Prepared | None = None, encoding: str = "energy"
) -> np.ndarray:
    """The genes (T,) whose decoding comes closest to the buffer plan ``p_b`` (T,) kW."""
    c = c or _prepare(problem)
    p_b = np.asarray(p_b, dtype=float)
    if p_b.shape != (problem.horizon,):
        raise ConfigError([f"warm_start.shape = {p_b.shape} must be ({problem.horizon},)"])
    e = np.array([problem.e_init])
    g = np.empty(problem.horizon)
    span_e = problem.e_max - problem.e_min
    for k in range(problem.horizon):
        lo, hi, _ = _buffer_window(problem, c, k, e)
        pb = np.clip(p_b[k : k + 1], lo, hi)
        e_next = _step_energy(problem, e, pb)
        if encoding == "energy":
            g[k] = float(np.clip((e_next[0] - problem.e_min) / span_e, 0.0, 1.0))
        else:
            span = float(hi[0] - lo[0])
            g[k] = 0.5 if span <= 0 else float(np.clip((pb[0] - lo[0]) / span, 0.0, 1.0))
        e = e_next
    return g


def fitness(problem: MmpcProblem, p_b: np.ndarray, p_r: np.ndarray, c: _Prepared) -> np.ndarray:
    """(2) plus the tie-break term for each individual, (pop,)."""
    if c.given_sum is not None:
        mismatch = c.given_sum + p_b + c.p_u
        return np.asarray(np.sum(mismatch**2, axis=-1))
    ref = problem.p_ref
    lo, hi = c.lo.T, c.hi.T
    j = p_r - np.clip(p_r, lo, hi)
    w = problem.omega[:, None]
    return np.asarray(np.sum(w * (j**2 + problem.tie_break * (p_r - ref) ** 2), axis=(-2, -1)))


class _GaProblem(Problem):
    def __init__(self, problem: MmpcProblem, encoding: str) -> None:
        super().__init__(n_var=problem.horizon, n_obj=1, n_ieq_constr=1, xl=0.0, xu=1.0)
        self.mmpc = problem
        self.c = _prepare(problem)
        self.encoding = encoding

    def _evaluate(
        self, x: np.ndarray, out: dict[str, object], *args: object, **kwargs: object
    ) -> None:
        p_b, p_r, short = decode(self.mmpc, x, self.c, self.encoding)
        out["F"] = fitness(self.mmpc, p_b, p_r, self.c)
        out["G"] = short[:, None]


def polish(
    problem: MmpcProblem,
    genes: np.ndarray,
    c: _Prepared,
    encoding: str,
    max_iter: int,
    step: float = 0.1,
    min_step: float = 1e-5,
) -> tuple[np.ndarray, float, int]:
    """Local refinement of the GA's best individual (a memetic step): a compass search that
    tries +-step on every gene in one vectorised batch, moves to the best improvement, and
    halves the step when none improves.

    Returns:
        (genes, fitness, iterations).
    """
    n = genes.size
    moves = np.vstack([np.eye(n), -np.eye(n)])

    def score(x: np.ndarray) -> np.ndarray:
        p_b, p_r, short = decode(problem, x, c, encoding)
        return fitness(problem, p_b, p_r, c) + np.where(short > 0, np.inf, 0.0)

    g = genes.copy()
    f = float(score(g[None, :])[0])
    it = 0
    while it < max_iter:
        it += 1
        cand = np.clip(g + step * moves, 0.0, 1.0)
        fc = score(cand)
        j = int(np.argmin(fc))
        if fc[j] < f - 1e-12 * max(1.0, abs(f)):
            g, f = cand[j], float(fc[j])
        else:
            step *= 0.5
            if step < min_step:
                break
    return g, f, it


def _seed_sequence(seed: int | np.random.Generator | None) -> np.random.SeedSequence:
    if isinstance(seed, np.random.Generator):
        return np.random.SeedSequence(int(seed.integers(2**63 - 1)))
    if seed is not None and (not isinstance(seed, int | np.integer) or seed < 0):
        raise ConfigError([f"seed = {seed!r} must be a non-negative int or a numpy Generator"])
    return np.random.SeedSequence(seed)


def initial_population(
    problem: MmpcProblem,
    pop_size: int,
    rng: np.random.Generator,
    warm_start: MmpcResult | ArrayLike | None = None,
    warm_fraction: float = 0.5,
    warm_sigma: float = 0.05,
    encoding: str = "energy",
) -> np.ndarray:
    """The first population (pop_size, T): the medium-time dispatch, the warm start and its
    perturbations, the rest uniform."""

    c = _prepare(problem)
    t = problem.horizon
    pop = rng.uniform(0.0, 1.0, size=(pop_size, t))
    # The medium-time dispatch: every port on its reference, the buffer takes P_U's variation.
    pop[0] = encode(problem, -problem.p_u_var, c, encoding)
    if warm_start is not None:
        plan = warm_start.p_b if isinstance(warm_start, MmpcResult) else warm_start
        g0 = encode(problem, plan, c, encoding)
        n_warm = max(1, int(warm_fraction * pop_size))
        pop[1] = g0
        noise = rng.normal(0.0, warm_sigma, size=(n_warm - 1, t))
        pop[2 : n_warm + 1] = np.clip(g0 + noise, 0.0, 1.0)[: max(0, pop_size - 2)]
    return pop


def solve_ga(
    problem: MmpcProblem,
    *,
    seed: int | np.random.Generator | None = None,
    warm_start: MmpcResult | ArrayLike | None = None,
    pop_size: int = 60,
    n_gen: int = 150,
    warm_sigma: float = 0.05,
    encoding: str = "power",
    polish_iter: int = 300,
) -> tuple[np.ndarray, np.ndarray, bool, str, int, dict[str, object]]:
    """Run pymoo's GA (SBX crossover, polynomial mutation, tournament selection, elitist
    survival) on the feasible-by-construction encoding.

    Args:
        problem: the GER's problem.
        seed: one seed for the run; the first population and pymoo draw from child streams.
        warm_start: a previous plan (an MmpcResult or (T,) kW of P_B), already shifted.
        pop_size: individuals per generation.
        n_gen: generations.
        warm_sigma: spread of the perturbations around the warm start, in gene units.
        encoding: ``"power"`` (gene = place of P_B in its feasible window) or ``"energy"``
            (gene = target energy); see :func:`decode`.
        polish_iter: iterations of the local refinement of the best individual
            (:func:`polish`); 0 for the plain GA.

    Returns:
        (p_r (Ns, T), p_b (T,), ok, message, evaluations, extras).
    """
    if encoding not in ("energy", "power"):
        raise ConfigError([f"encoding = {encoding!r} must be 'energy' or 'power'"], "solve_ga")
    if pop_size < 4 or n_gen < 1:
        raise ConfigError([f"pop_size = {pop_size}, n_gen = {n_gen} must be >= 4 and >= 1"])
    ss = _seed_sequence(seed)
    pop_ss, ga_ss = ss.spawn(2)
    x0 = initial_population(
        problem,
        pop_size,
        np.random.default_rng(pop_ss),
        warm_start,
        warm_sigma=warm_sigma,
        encoding=encoding,
    )
    ga_problem = _GaProblem(problem, encoding)
    algorithm = GA(pop_size=pop_size, sampling=x0, eliminate_duplicates=False)
    res = minimize(
        ga_problem,
        algorithm,
        termination=("n_gen", n_gen),
        seed=int(ga_ss.generate_state(1)[0]),
        verbose=False,
        save_history=False,
    )
    if res.X is not None:
        best = np.asarray(res.X, dtype=float)
        ok, msg = True, f"pymoo GA: {n_gen} generations of {pop_size}"
    else:  # no feasible individual: the problem itself is infeasible; take the least bad
        pop = res.pop
        cv = pop.get("CV")[:, 0]
        best = np.asarray(pop.get("X")[int(np.argmin(cv))], dtype=float)
        ok, msg = False, "pymoo GA: no feasible plan (ports cannot balance the U-layer)"
    n_eval = int(res.algorithm.evaluator.n_eval)
    extras: dict[str, object] = {
        "ga_fitness": float(np.asarray(res.F).ravel()[0]) if res.F is not None else float("inf")
    }
    if ok and polish_iter > 0:
        best, _, it = polish(problem, best, ga_problem.c, encoding, polish_iter)
        n_eval += it * 2 * problem.horizon + 1
        msg += f", then {it} iterations of compass search"
        extras["polish_iterations"] = it
    p_b, p_r, _ = decode(problem, best[None, :], ga_problem.c, encoding)
    extras["genes"] = best
    return p_r[0].copy(), p_b[0], ok, msg, n_eval, extras
