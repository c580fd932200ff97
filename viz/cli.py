"""The ``ger-abm`` command: :func:`ger_abm.cli.main` with this package's figures.

viz imports ger_abm and never the reverse, so the command line that writes figures into a
run's folder lives here: :class:`VizFigures` draws them through :mod:`viz.mmpc`,
:mod:`viz.device` and :mod:`viz.tracking`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ger_abm import cli


class VizFigures:
    """The figures of a run folder (:class:`ger_abm.cli.Figures`)."""

    def mmpc(self, config: Any, runs: list[Any], out: Path) -> None:
        from ger_abm.control import FuzzyTracker
        from viz.mmpc import plot_flc_surface, plot_mmpc_subcase

        for idx in (1, 2, 3):
            sub = [r for r in runs if r.index == idx]
            if not sub:  # a run stopped before this sub-case
                continue
            title = (
                f"{run_label(config, out)}: sub-case {idx}, E_init = "
                f"{sub[0].problem.e_init:.2f} kWh (ours; paper Fig. {7 + idx})"
            )
            plot_mmpc_subcase(
                sub[0].problem,
                [r.result for r in sub],
                out / f"fig{7 + idx:02d}_subcase{idx}.png",
                title,
                config.ports,
            )
        plot_flc_surface(FuzzyTracker(e_bd_kwh=30.0, p_cn_kw=80.0), out / "fig11_flc_surface.png")

    def device(self, runs: list[Any], out: Path) -> None:
        from viz.device import plot_fig14, plot_powers_and_bus

        label = run_label(None, out)
        for r in runs:
            if r.sub.name == "sub1":
                plot_fig14(r, out / "fig14_subcase1.png", label)
            plot_powers_and_bus(r, out / f"fig_{r.sub.name}.png", label)

    def network(self, scenario: Any, result: Any, without: Any | None, out: Path) -> None:
        from viz.tracking import plot_day, plot_fig13, plot_topology, plot_u_bus

        label = run_label(scenario, out)
        plot_day(result, out / "fig_overview.png", label)
        if result.u_bus is not None:
            plot_u_bus(result, out / "fig_u_bus.png", label)
        masters = tuple(i for i, g in enumerate(scenario.gers) if g.role == "master")
        plot_topology(result, out / "fig12_topology.png", masters, label)
        if without is not None:
            # A pair stopped by a signal in its second run: compare what both completed.
            k = min(result.t_ms.size, without.t_ms.size)
            plot_fig13(_first(result, k), _first(without, k), out / "fig13_tracking.png", label)

    def sweep(self, study: Any, agg: list[dict[str, Any]], out: Path) -> None:
        from viz.sweep import plot_study

        plot_study(study, agg, out)


def run_label(scenario: Any, out: Path) -> str:
    """``"<case>, seed <n>"`` for a figure's title: the case and the seed the run used (its
    folder's marker, which holds a ``--seed`` given on the command line), else the
    scenario's; a device case draws nothing at random: ``"<case> (deterministic)"``."""
    import json

    seed = getattr(scenario, "seed", None)
    name = getattr(scenario, "name", None)
    kind = None
    try:
        meta = json.loads((out / cli.MARKER).read_text())
        seed, name, kind = meta.get("seed", seed), meta.get("case") or name, meta.get("kind")
    except (OSError, ValueError, AttributeError):
        pass
    name = name or "run"
    if kind == "device":
        return f"{name} (deterministic)"
    return f"{name}, seed {seed}" if seed is not None else str(name)


def _first(res: Any, k: int) -> Any:
    """A SimulationResult cut to its first k intervals (itself when it has no more)."""
    import dataclasses

    if res.t_ms.size <= k:
        return res
    cut = {name: a[:k] for name, a in res.arrays().items() if a is not None}
    return dataclasses.replace(res, **cut)


def main(argv: Sequence[str] | None = None) -> int:
    """``ger-abm``: run, list and validate scenarios, with figures."""
    return cli.main(argv, figures=VizFigures())


if __name__ == "__main__":
    sys.exit(main())
