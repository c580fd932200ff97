"""Scenario validation: the MMPC options a scenario may pass to the solvers."""

from __future__ import annotations

import dataclasses

import pytest

from ger_abm.engine import simulate
from ger_abm.errors import ConfigError
from tests.engine_helpers import random_scenario


def test_unknown_and_bad_mmpc_options_are_named_together() -> None:
    sc = dataclasses.replace(
        random_scenario(0), mmpc_options={"max_node": 2, "gap_rel": -1.0, "max_iter": 1.5}
    )
    with pytest.raises(ConfigError) as info:
        sc.validate()
    text = str(info.value)
    assert "mmpc_options.max_node = 2 is not an option of mmpc_method = 'exact'" in text
    assert "mmpc_options.gap_rel = -1.0 must be a finite number >= 0" in text
    assert "mmpc_options.max_iter = 1.5 must be an int >= 1" in text


def test_options_follow_the_method() -> None:
    exact_opts = dataclasses.replace(
        random_scenario(0), mmpc_method="ga", mmpc_options={"max_nodes": 2}
    )
    with pytest.raises(ConfigError, match="max_nodes = 2 is not an option of mmpc_method = 'ga'"):
        exact_opts.validate()
    dataclasses.replace(random_scenario(0), mmpc_method="ga", mmpc_options={"n_gen": 5}).validate()


def test_options_reach_the_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    import ger_abm.engine.model as model

    seen: list[dict[str, object]] = []
    real = model.solve_mmpc

    def spy(problem, method, seed=None, **options):  # type: ignore[no-untyped-def]
        seen.append(dict(options))
        return real(problem, method, seed=seed, **options)

    monkeypatch.setattr(model, "solve_mmpc", spy)
    sc = dataclasses.replace(
        random_scenario(1), duration_ms=1_800_000, mmpc_options={"max_nodes": 2}
    )
    assert simulate(sc).success
    assert seen and all(o == {"max_nodes": 2} for o in seen)
