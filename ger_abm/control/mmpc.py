"""The MMPC dispatch of section 3.1: :func:`solve_mmpc`, the facade over the two solvers.

The problem (2)-(10), its result and the shared formulas live in :mod:`.problem` (re-exported
here); :mod:`.exact` and :mod:`.ga` import them from there and never this module, so the
facade imports its solvers (lazily: pymoo is slow to import) without a cycle.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ger_abm.control.problem import (
    Method,
    MmpcProblem,
    MmpcResult,
    Role,
    band_violation,
    buffer_power_from_balance,
    energy_trajectory,
    finish_plan,
    finish_plans,
    nominal_plan,
    objective_terms,
    port_band,
    shifted_plan,
    u_layer_power,
)
from ger_abm.errors import ConfigError

__all__ = [
    "Method",
    "MmpcProblem",
    "MmpcResult",
    "Role",
    "band_violation",
    "buffer_power_from_balance",
    "energy_trajectory",
    "finish_plan",
    "nominal_plan",
    "objective_terms",
    "port_band",
    "shifted_plan",
    "solve_closed_form",
    "solve_closed_forms",
    "solve_mmpc",
    "u_layer_power",
]


def solve_mmpc(
    problem: MmpcProblem,
    method: Method = "ga",
    seed: int | np.random.Generator | None = None,
    *,
    warm_start: MmpcResult | ArrayLike | None = None,
    **options: object,
) -> MmpcResult:
    """Solve (2)-(10) and post-process by (11)-(15).

    Args:
        problem: the GER's problem.
        method: ``"ga"``: pymoo's genetic algorithm as in the paper, with plans feasible by
            construction (:mod:`ger_abm.control.ga`); ``"exact"``: the convex QP of
            SPEC-NOTES solved by Clarabel, with branch and bound where its split of
            charge and discharge is not tight, so (2) is proven optimal; then the tie-break
            (:mod:`ger_abm.control.exact`; its options ``max_nodes``, ``gap_rel``,
            ``gap_abs``, ``max_iter``; ``extras`` holds ``proven_optimal`` and
            ``lower_bound``).
        seed: the GA's seed (an int or a numpy Generator to draw one from); ignored by
            ``"exact"``.
        warm_start: a previous result (shifted by one interval, as the horizon rolls) or a
            (T,) kW buffer-power plan to seed the GA with.
        **options: passed to the method (GA: ``pop_size``, ``n_gen``, ...).

    Returns:
        The plan; ``success`` says whether it is feasible and the solver converged.
    """
    if not isinstance(problem, MmpcProblem):
        raise ConfigError([f"problem = {type(problem).__name__} must be an MmpcProblem"])
    t0 = time.perf_counter()
    if method == "exact":
        from ger_abm.control.exact import solve_exact

        if warm_start is not None:
            raise ConfigError(["warm_start is only for method='ga'"], "solve_mmpc")
        p_r, p_b, ok, msg, n_it, extras = solve_exact(problem, **options)  # type: ignore[arg-type]
    elif method == "ga":
        from ger_abm.control.ga import solve_ga

        p_r, p_b, ok, msg, n_it, extras = solve_ga(
            problem,
            seed=seed,
            warm_start=warm_start,
            **options,  # type: ignore[arg-type]
        )
    else:
        raise ConfigError([f"method = {method!r} must be 'ga' or 'exact'"], "solve_mmpc")
    return _finished(problem, method, t0, (p_r, p_b, ok, msg, n_it, extras))


def solve_closed_form(
    problem: MmpcProblem, gap_rel: float = 1e-4, gap_abs: float = 1e-3
) -> MmpcResult | None:
    """``solve_mmpc(problem, "exact", gap_rel=..., gap_abs=...)`` where a closed form of
    :mod:`ger_abm.control.lagrange` proves the plan (the same result, bit for bit, but
    ``solve_time_s``); None where the exact solve would need its QPs.

    A pure function of the problem and the gaps (the QP route's solver cache plays no
    part in it), so it can be computed anywhere, ahead of time: the engine's solve
    worker (:mod:`ger_abm.engine.solve_pool`) does.
    """
    from ger_abm.control.exact import closed_form_solution

    t0 = time.perf_counter()
    out = closed_form_solution(problem, gap_rel, gap_abs)
    return None if out is None else _finished(problem, "exact", t0, out)


def solve_closed_forms(
    problems: Sequence[MmpcProblem], gap_rel: float = 1e-4, gap_abs: float = 1e-3
) -> list[MmpcResult | None]:
    """``[solve_closed_form(p, gap_rel, gap_abs) for p in problems]``, the same results bit
    for bit (but ``solve_time_s``: a batch's time shared among its plans), with the
    decoupled plans (about 70 % of a network's problems) found and finished in batches
    (:func:`~ger_abm.control.lagrange.decoupled_groups`,
    :func:`~ger_abm.control.problem.finish_slaves`, :func:`finish_plans`): one pass of
    numpy calls for the problems of one role and shape, not one per problem; a batch of
    slaves' plans is finished from the arrays its decoupled test stacked and computed."""
    from ger_abm.control.exact import DECOUPLED_MESSAGE, closed_form_beyond, decoupled_info
    from ger_abm.control.lagrange import decoupled_groups, decoupled_plan
    from ger_abm.control.problem import finish_slaves

    t0 = time.perf_counter()
    out: list[MmpcResult | None] = [None] * len(problems)
    found: list[int] = []  # finished by finish_plans
    outs: list[tuple[Any, ...]] = []
    direct: list[MmpcResult] = []  # finished with their batch's arrays
    beyond: list[int] = []

    def keep(i: int, plan: tuple[Any, ...], message: str, info: dict[str, object]) -> None:
        found.append(i)
        outs.append((plan[0], plan[1], message, info))

    for group in decoupled_groups(problems):
        if isinstance(group, int):
            plan = decoupled_plan(problems[group])
            if plan is None:
                beyond.append(group)
            else:
                keep(group, plan, DECOUPLED_MESSAGE, decoupled_info(problems[group], plan[2]))
            continue
        rows, probs = group.rows, group.probs
        ok = np.flatnonzero(group.ok)
        beyond += [rows[b] for b in np.flatnonzero(~group.ok).tolist()]
        if group.role != "slave":
            for b in ok.tolist():
                plan = group.plan(b)
                keep(rows[b], plan, DECOUPLED_MESSAGE, decoupled_info(probs[b], plan[2]))
            continue
        if not ok.size:
            continue
        st, sub = group.st.take(ok), [probs[b] for b in ok.tolist()]
        given = [p.p_r_given for p in sub]
        assert st.given is not None and not any(g is None for g in given)
        infos = [decoupled_info(probs[b], group.value[b]) for b in ok.tolist()]
        done = finish_slaves(sub, st, st.given, group.p_b[ok], group.p_u[ok], group.e[ok],
                             given, [DECOUPLED_MESSAGE] * len(sub),  # type: ignore[arg-type]
                             infos, method="exact", solve_time_s=0.0)  # fmt: skip
        for b, info, res in zip(ok.tolist(), infos, done, strict=True):
            if res is None:  # J not 0 everywhere: finish_plan finishes it
                keep(rows[b], group.plan(b), DECOUPLED_MESSAGE, info)
            else:
                out[rows[b]] = res
                direct.append(res)
    for i in sorted(beyond):
        got = closed_form_beyond(problems[i], gap_rel, gap_abs)  # (ok, no evaluations)
        if got is not None:
            keep(i, got, got[3], got[5])
    if found or direct:
        share = (time.perf_counter() - t0) / len(problems)
        for res in direct:
            res.__dict__["solve_time_s"] = share  # (a result made here: not yet shared)
    if found:
        finished = finish_plans([problems[i] for i in found], [(o[0], o[1]) for o in outs],
                            method="exact", messages=[o[2] for o in outs],
                            infos=[o[3] for o in outs], solve_time_s=share)  # fmt: skip
        for i, res in zip(found, finished, strict=True):
            out[i] = res
    return out


def _finished(problem: MmpcProblem, method: str, t0: float, out: tuple) -> MmpcResult:
    """A solver's ``(p_r, p_b, ok, message, iterations, extras)`` post-processed by
    :func:`finish_plan`, timed from ``t0``."""
    p_r, p_b, ok, msg, n_it, extras = out
    return finish_plan(
        problem,
        p_r,
        p_b,
        method=method,
        solver_ok=ok,
        solver_message=msg,
        solve_time_s=time.perf_counter() - t0,
        n_evaluations=n_it,
        extras=extras,
    )
