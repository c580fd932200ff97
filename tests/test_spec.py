"""Scenario validation: the MMPC options a scenario may pass to the solvers."""

from __future__ import annotations

import dataclasses
import re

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
    assert "mmpc_options.gap_rel = -1.0 must be a finite number in [0, 1]" in text
    assert "mmpc_options.max_iter = 1.5 must be an int in [1, 10000]" in text


@pytest.mark.parametrize("option", ["reuse_solvers", "closed_form"])
def test_engine_switches_must_be_bools(option: str) -> None:
    sc = dataclasses.replace(random_scenario(0), mmpc_options={option: 1})
    with pytest.raises(ConfigError, match=rf"mmpc_options.{option} = 1 must be true or false"):
        sc.validate()
    dataclasses.replace(sc, mmpc_options={option: False}).validate()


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

    def spy(problem, method, seed=None, warm_start=None, **options):  # type: ignore[no-untyped-def]
        seen.append(dict(options))
        return real(problem, method, seed=seed, warm_start=warm_start, **options)

    monkeypatch.setattr(model, "solve_mmpc", spy)
    sc = dataclasses.replace(
        random_scenario(1), duration_ms=1_800_000, mmpc_options={"max_nodes": 2}
    )
    assert simulate(sc).success
    assert seen and all({k: v for k, v in o.items() if k != "cache"} == {"max_nodes": 2}
                        for o in seen)  # fmt: skip
    # and each GER its own solver cache (the engine's, not a scenario option)
    from ger_abm.control.exact import SolverCache

    caches = {id(o["cache"]) for o in seen}
    assert all(isinstance(o["cache"], SolverCache) for o in seen)
    assert len(caches) == len(sc.gers)


def test_ga_options_and_warm_start_reach_the_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    """The GA gets its options, and from the second period on the previous plan shifted."""
    import ger_abm.engine.model as model

    calls: list[tuple[dict[str, object], object]] = []
    real = model.solve_mmpc

    def spy(problem, method, seed=None, warm_start=None, **options):  # type: ignore[no-untyped-def]
        calls.append((dict(options), warm_start))
        return real(problem, method, seed=seed, warm_start=warm_start, **options)

    monkeypatch.setattr(model, "solve_mmpc", spy)
    sc = dataclasses.replace(
        random_scenario(2, n=3),
        duration_ms=1_800_000,
        mmpc_method="ga",
        mmpc_options={"pop_size": 8, "n_gen": 3, "polish_iter": 0},
    )
    assert simulate(sc).success
    n = len(sc.gers)
    assert len(calls) == 2 * n
    assert all(o == {"pop_size": 8, "n_gen": 3, "polish_iter": 0} for o, _ in calls)
    assert all(w is None for _, w in calls[:n])
    assert all(w is not None and len(w) == sc.horizon for _, w in calls[n:])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("method", "options", "expected"),
    [
        ("ga", {"pop_size": 2}, "mmpc_options.pop_size = 2 must be a finite int in [4, 10000]"),
        ("ga", {"encoding": "bits"}, "mmpc_options.encoding = 'bits' must be one of"),
        (
            "exact",
            {"max_nodes": 1},
            "mmpc_options.max_nodes = 1 must be a finite int in [2, 100000]",
        ),
        (
            "exact",
            {"max_nodes": True},
            "mmpc_options.max_nodes = True must be an int in [2, 100000]",
        ),
        ("exact", {"gap_abs": 10**400}, "must be a finite number in [0, 1e+12]"),
        ("exact", {"max_nodes": 10**9}, "must be a finite int in [2, 100000]"),
    ],
)
def test_bad_option_values(method: str, options: dict[str, object], expected: str) -> None:
    sc = dataclasses.replace(random_scenario(0), mmpc_method=method, mmpc_options=options)
    with pytest.raises(ConfigError, match=re.escape(expected)):
        sc.validate()


def test_good_ga_options_pass() -> None:
    opts = {"polish_iter": 0, "encoding": "power", "warm_sigma": 0.1, "pop_size": 4}
    dataclasses.replace(random_scenario(0), mmpc_method="ga", mmpc_options=opts).validate()


def test_config_error_survives_being_rebuilt_from_its_args() -> None:
    """SimPy re-raises a process's exception as type(e)(*e.args)."""
    err = ConfigError(["a = 1 must be > 2", "b = 3 must be < 0"], "scenario 'x'")
    again = type(err)(*err.args)
    assert str(again) == str(err) and again.problems == err.problems
