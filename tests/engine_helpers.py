"""Small scenarios for the engine's tests."""

from __future__ import annotations

from dataclasses import dataclass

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
