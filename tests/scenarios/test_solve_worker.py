"""Whole runs with and without the solve worker are the same, bit for bit: every recorded
column, every message, every plan's use, every event; on the scale benchmark's meshed
network (100 GERs, 10 masters), also with lossy links (plans lost: slaves pose problems
other than the ones handed over) and with compute times (masters conclude later)."""

from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ger_abm.engine import GridModel, LinkSpec, NetworkScenario
from ger_abm.engine.timing import Delay
from tests.engine_helpers import assert_same_run, bench_scale_module

ROOT = Path(__file__).resolve().parents[2]


def mesh(n: int = 100, hours: float = 2.0) -> NetworkScenario:
    return bench_scale_module().scale_scenario(n, hours, 1)


def run(sc: NetworkScenario, workers: int) -> tuple[Any, dict[str, float] | None]:
    model = GridModel(sc, solve_workers=workers)
    pool = model.solve_pool
    if pool is not None:  # from the first tick on (the run would start it beside its first)
        pool.start()
        assert pool.wait_ready(60.0)
    res = model.run()
    return res, (dict(pool.stats) if pool is not None else None)


def test_the_meshed_network_with_and_without_the_worker() -> None:
    sc = mesh()
    serial, none = run(sc, 0)
    spec, stats = run(sc, 1)
    assert none is None and stats is not None
    # How many the worker solves first depends on the machine's load (424 of the 800, and
    # 375 solved ahead by the engine while it waited, alone): that some were is what
    # counts here.
    assert stats["taken"] + stats["ahead"] > 0, stats
    assert stats["taken"] + stats["ahead"] + stats["claimed"] + stats["to_qps"] == 800, stats
    assert stats["mismatched"] == 0
    # the variation's 40 blocks: the first the engine's, the others the worker's (it was
    # ready before the run)
    assert stats["dp_blocks"] == 39, stats
    # the links' draws handed over with the variation: every link's first 32 its own, the
    # rest the worker's, asked for 64 at a time (the 2 h carry 13,970 messages; the
    # worker drew 19,200)
    assert stats["fates"] >= 5_000 and stats["fates"] % 64 == 0, stats
    assert_same_run(serial, spec)


def test_a_worker_killed_mid_run_leaves_the_run_the_same() -> None:
    """The worker dies an hour in, with the variation's blocks handed over and problems in
    flight: the engine solves and draws the rest itself, and the run is the serial one."""
    import signal

    from ger_abm.engine.kernel import Priority

    sc = mesh()
    alone = GridModel(sc, solve_workers=0)
    alone.kernel.call_at(3_600_000 + 1, Priority.MESSAGE, lambda: None)  # (the same events)
    serial = alone.run()
    model = GridModel(sc, solve_workers=1)
    pool = model.solve_pool
    assert pool is not None
    pool.start()
    assert pool.wait_ready(60.0)

    def kill() -> None:
        assert pool._proc is not None
        os.kill(pool._proc.pid, signal.SIGKILL)

    model.kernel.call_at(3_600_000 + 1, Priority.MESSAGE, kill)
    res = model.run()
    assert pool.dead and 0 < pool.stats["dp_blocks"] < 39, pool.stats
    assert pool.stats["fates"] > 0, pool.stats  # (then the links drew on their own)
    assert_same_run(serial, res)


def _lossy(sc: NetworkScenario, loss: float) -> NetworkScenario:
    edges = tuple(dataclasses.replace(e, link=LinkSpec(latency_ms=40, jitter="exponential",
                                                       jitter_ms=30.0, loss=loss))
                  for e in sc.edges)  # fmt: skip
    return dataclasses.replace(sc, edges=edges)


@pytest.mark.parametrize("loss", [0.3])
def test_lost_plans_make_other_problems_and_the_runs_stay_the_same(loss: float) -> None:
    sc = _lossy(mesh(), loss)
    serial, _ = run(sc, 0)
    spec, stats = run(sc, 1)
    assert stats is not None and stats["mismatched"] > 0, stats  # posed with an older plan
    assert stats["fates"] > 0, stats  # (the loss draws among them)
    assert serial.plans["missing_used_previous"] + serial.plans["missing_used_own_ref"] > 0
    assert_same_run(serial, spec)


def test_compute_times_and_the_worker() -> None:
    sc = mesh()
    timing = dataclasses.replace(sc.timing, mmpc_compute=Delay(ms=200, jitter="uniform",
                                                               jitter_ms=400.0))  # fmt: skip
    sc = dataclasses.replace(sc, timing=timing)
    serial, _ = run(sc, 0)
    spec, stats = run(sc, 1)
    assert stats is not None and stats["taken"] > 0
    assert_same_run(serial, spec)


def test_the_faults_day_with_and_without_the_worker() -> None:
    """Offline GERs (their problems handed over, never posed), converter limits (problems
    posed with other ratings), solver faults, biased and frozen readings."""
    from ger_abm.io.network_toml import load_network

    sc = load_network(ROOT / "scenarios" / "faults.toml")
    serial, _ = run(sc, 0)
    spec, stats = run(sc, 1)
    assert stats is not None and stats["taken"] > 0
    assert_same_run(serial, spec)


def test_a_model_never_run_starts_no_worker() -> None:
    model = GridModel(mesh(100, 0.25))
    pool = model.solve_pool
    assert pool is not None and pool._proc is None  # started by run(), stopped at its end
    model.run()
    # run() started it (it said its peak when stopped) and stopped it
    assert pool._proc is None and pool.stats["worker_peak_rss_mb"] > 10


def test_a_tick_s_problems_reach_the_worker_posed_by_their_sources_and_keys() -> None:
    """A tick's problems go in one batch, in the order the engine solves them (the worker
    solves them in that order), each as its agent's source and problem key: what the worker
    builds from them is the engine's own problem, bit for bit, and the engine builds
    none of them."""

    class Recorder:
        def __init__(self) -> None:
            self.batches: list[list[tuple[int, Any, Any]]] = []

        def submit(self, items: list[tuple[int, Any, Any]]) -> None:
            self.batches.append(items)

    model = GridModel(mesh(40, 0.25), solve_workers=0)
    rec = Recorder()
    model.solve_pool = rec  # type: ignore[assignment]
    agents = list(range(3, 40))  # 37 of them
    e_read = model.fleet.e_b.copy()
    built = []
    for a in model.ger_agents:
        real = a.mmpc_problem

        def spy(*args: Any, _real: Any = real) -> Any:
            built.append(args)
            return _real(*args)

        a.mmpc_problem = spy  # type: ignore[method-assign]
    model._speculate(agents, 0, e_read, dict.fromkeys(agents, 0))
    assert len(rec.batches) == 1 and [i for i, _, _ in rec.batches[0]] == agents
    assert not built
    slots = np.arange(model.scenario.horizon)
    for i, key, (source, posed) in rec.batches[0]:
        agent = model.ger_agents[i]
        assert key == (0, 0) and source is agent.source
        assert posed == agent.problem_key(slots, float(e_read[i]), {})
        mine = agent.source.problem(slots, float(e_read[i]), {}, {}, None)
        assert pickle.loads(pickle.dumps(source)).problem_of(posed).identical(mine)
