"""Small scenarios for the engine's tests."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from ger_abm.engine import (
    EdgeSpec,
    GerSpec,
    GridPortSpec,
    LinkSpec,
    NetworkScenario,
    TrackingInputs,
)
from ger_abm.engine.protocol import FcsTimings


@dataclass(frozen=True)
class FixedPc:
    """A tracking policy that asks for preset P_c values (kW), for protocol tests."""

    p_c: tuple[float, ...]

    def __call__(self, inputs: TrackingInputs) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(self.p_c)[inputs.index]
        return v, v.copy()


def random_scenario(
    seed: int,
    n: int = 6,
    p_edge: float = 0.5,
    loss: float = 0.0,
    tracking: str = "flc",
    duration_ms: int = 3_600_000,
    sigma_kw: float = 10.0,
    master: bool = True,
) -> NetworkScenario:
    """A connected random graph of n GERs, GER 0 the master with a grid port."""
    rng = np.random.default_rng(seed)
    g = nx.gnp_random_graph(n, p_edge, seed=seed)
    g.add_edges_from((i, i + 1) for i in range(n - 1))  # connected
    gers = []
    for i in range(n):
        gers.append(
            GerSpec(
                name=f"G{i}",
                role="master" if (i == 0 and master) else "slave",
                e_init_kwh=float(rng.uniform(15, 35)),
                p_u_var_kw=rng.normal(0, 10, 96),
                sigma_kw=sigma_kw,
                tracking=tracking,
                grid=GridPortSpec(p_ref_kw=np.full(96, 30.0)) if i == 0 else None,
            )
        )
    link = LinkSpec(latency_ms=20, jitter="exponential", jitter_ms=5.0, loss=loss)
    edges = [
        EdgeSpec(a=a, b=b, p_ref_kw=rng.normal(0, 15, 96), link=link) for a, b in sorted(g.edges)
    ]
    return NetworkScenario(
        name=f"random-{seed}",
        gers=tuple(gers),
        edges=tuple(edges),
        duration_ms=duration_ms,
        seed=seed,
        timings=FcsTimings(),
    )


def captured_problems(seed: int, n: int = 12, hours: float = 2.0) -> list[object]:
    """Every MMPC problem a run of :func:`random_scenario` (seed, n GERs, ``hours``) poses,
    in the order the engine solves them (no solve worker: each reaches GerAgent.solve)."""
    from ger_abm.engine import model as engine

    seen: list[object] = []
    solve = engine.GerAgent.solve

    def spy(self, problem, method, options, seed_, since):  # type: ignore[no-untyped-def]
        seen.append(problem)
        return solve(self, problem, method, options, seed_, since)

    engine.GerAgent.solve = spy  # type: ignore[method-assign]
    try:
        engine.GridModel(random_scenario(seed, n=n, duration_ms=int(hours * 3_600_000)),
                         solve_workers=0).run()  # fmt: skip
    finally:
        engine.GerAgent.solve = solve  # type: ignore[method-assign]
    return seen


def assert_same_result(got: object, want: object, skip: tuple[str, ...] = ()) -> None:
    """Two MMPC results (or None) the same, field by field and bit for bit (floats by their
    hex: -0.0 is not 0.0; NaN is NaN), of the same types, but the fields ``skip``; the
    got one's arrays read-only."""
    import dataclasses

    from ger_abm.control.problem import MmpcResult

    assert (got is None) == (want is None)
    if got is None:
        return
    assert type(got) is MmpcResult
    assert set(vars(got)) == {f.name for f in dataclasses.fields(MmpcResult)}
    for f in dataclasses.fields(MmpcResult):
        if f.name in skip:
            continue
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert type(a) is type(b), f.name
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f.name
            assert not a.flags.writeable, f.name
        elif isinstance(b, float):
            assert a.hex() == b.hex() or (np.isnan(a) and np.isnan(b)), f.name
        else:
            assert a == b, f.name


def _same(a: object, b: object, where: str) -> None:
    """``a`` and ``b`` equal to the bit: arrays by dtype, shape and bytes, floats by their
    hex (-0.0 is not 0.0; NaN is NaN), containers element by element."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        assert a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype.kind in "OU":
            assert a.tolist() == b.tolist(), where
        else:
            assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, float):
        assert isinstance(b, float)
        assert a.hex() == b.hex() or (a != a and b != b), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{where}: keys differ"
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), f"{where}: lengths differ"
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def assert_same_run(a: object, b: object) -> None:
    """Two runs' :class:`SimulationResult` the same, every field to the bit (the arrays, the
    ledger, the message log, the counters, the reports), but the wall times
    (``wall_s``, the values of ``timings_s``)."""
    import dataclasses

    assert dataclasses.is_dataclass(a) and type(a) is type(b)
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "wall_s":
            continue
        if f.name == "timings_s":
            x, y = sorted(k for k in x if not k.startswith("mmpc worker")), sorted(
                k for k in y if not k.startswith("mmpc worker"))
        _same(x, y, f.name)
    for name, x in a.arrays().items():  # type: ignore[attr-defined]
        _same(x, b.arrays()[name], f"arrays()[{name!r}]")  # type: ignore[attr-defined]


def bench_scale_module() -> Any:
    """``benchmarks/bench_scale.py`` as a module (the benchmarks are not a package)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_scale.py"
    spec = importlib.util.spec_from_file_location("bench_scale", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
