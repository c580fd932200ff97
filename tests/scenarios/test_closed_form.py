"""Whole runs: the MMPC's closed forms (``ger_abm.control.lagrange``) against the QP route
on the problems a network run poses."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import ger_abm.control.exact as exact
from ger_abm.control.mmpc import solve_mmpc
from ger_abm.control.problem import finish_plan
from ger_abm.engine.model import GridModel
from ger_abm.io.network_toml import load_network
from tests.engine_helpers import random_scenario

DAY = Path(__file__).resolve().parents[2] / "ger_abm" / "scenarios" / "ten_ger_day.toml"


def _run_capturing(sc, monkeypatch: pytest.MonkeyPatch):  # -> (result, [(problem, out)])
    seen = []
    solve = exact.solve_exact

    def capture(problem, **options):
        out = solve(problem, **options)
        seen.append((problem, out))
        return out

    monkeypatch.setattr(exact, "solve_exact", capture)
    return GridModel(sc).run(), seen


def test_a_network_run_s_problems_are_mostly_solved_in_closed_form_and_as_well(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every closed-form plan of a six-GER, 2-h run, re-solved by the QPs: (2) no worse
    (within the QP route's gap), a master's tie-break no worse than the QP route's plan;
    most problems never reach Clarabel."""
    sc = random_scenario(21, n=6, duration_ms=2 * 3_600_000, sigma_kw=40.0)
    res, seen = _run_capturing(sc, monkeypatch)
    assert res.energy_residual_kwh < 1e-9
    closed = [(p, out) for p, out in seen if out[5].get("closed_form")]
    assert len(closed) >= 0.5 * len(seen), (len(closed), len(seen))
    kinds = {out[5]["closed_form"] for _, out in closed}
    assert kinds == {"decoupled", "taut string", "branch and bound"}
    for problem, out in closed:
        mine = finish_plan(problem, out[0], out[1], method="exact", solver_ok=True,
                           solver_message="", solve_time_s=0.0, n_evaluations=0)  # fmt: skip
        assert mine.success and out[5]["proven_optimal"]
        ref = solve_mmpc(problem, "exact", closed_form=False)
        gap = max(1e-4 * ref.objective, 1e-3)
        # the tree proves to the QP route's gap, the others to round-off
        slack = gap if out[5]["closed_form"] == "branch and bound" else 0.0
        assert mine.objective <= ref.objective + slack + 1e-6 * max(ref.objective, 1.0)
        assert mine.objective >= float(ref.extras["lower_bound"]) - 1e-6  # type: ignore[arg-type]
        if problem.role == "master":
            assert mine.objective_tie_break <= ref.objective_tie_break + 1e-9 + gap * problem.tie_break


def test_the_ten_ger_day_with_and_without_the_closed_forms() -> None:
    """The day with every MMPC problem solved by the QPs, against the default: the ledger
    closed in both, powers within 0.5 kW and energies within 0.15 kWh (the closed forms
    prove tie-breaks the QP route left unproven, 9 of 192 master solves, up to 3.9 kW^2
    better; elsewhere they agree to the solver's accuracy).  The same plan and P_c
    messages; offers (and their accepts) only where P_c is round-off, |P_c| < 1e-9 kW,
    whose sign the last bits of a plan decide (the protocol offers any P_c > 0: 17 of
    1,682 offers when written)."""
    sc = load_network(DAY)
    off = dataclasses.replace(sc, mmpc_options={**sc.mmpc_options, "closed_form": False})
    on_res, off_res = GridModel(sc).run(), GridModel(off).run()
    kinds = [Counter(np.asarray(r.message_log["kind"]).tolist()) for r in (on_res, off_res)]
    assert kinds[0]["plan"] == kinds[1]["plan"] and kinds[0]["pc"] == kinds[1]["pc"]
    assert abs(kinds[0]["offer"] - kinds[1]["offer"]) <= 0.02 * kinds[1]["offer"]
    flipped = (on_res.p_c_kw > 0) != (off_res.p_c_kw > 0)
    assert np.abs(on_res.p_c_kw[flipped]).max(initial=0.0) < 1e-9
    assert np.abs(off_res.p_c_kw[flipped]).max(initial=0.0) < 1e-9
    for r in (on_res, off_res):
        assert r.energy_residual_kwh < 1e-9
    for name, atol in (("p_b_kw", 0.5), ("edge_kw", 0.5), ("e_b_kwh", 0.15)):
        np.testing.assert_allclose(getattr(on_res, name), getattr(off_res, name), rtol=0,
                                   atol=atol, err_msg=name)  # fmt: skip
