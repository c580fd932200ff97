"""Shared runner of the network scenario scripts (case 4.2, the ten-GER day)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ger_abm.engine import SimulationResult
from ger_abm.errors import ConfigError
from ger_abm.io.network_toml import load_network
from ger_abm.studies.network_case import pair_summary, run_pair, write_timeseries_csv


def main(
    default_config: Path,
    default_out: str,
    figure: Callable[[SimulationResult, SimulationResult, Path], object],
    argv: list[str] | None = None,
) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(default_config))
    ap.add_argument("--out", default=default_out)
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args(argv)
    try:
        scenario = load_network(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seed = scenario.seed if args.seed is None else args.seed
    with_, without = run_pair(scenario, seed=seed)
    data = pair_summary(scenario, with_, without, seed)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    (tmp / "summary.json").write_text(json.dumps(data, indent=2) + "\n")
    write_timeseries_csv(with_, tmp / "timeseries_with.csv")
    write_timeseries_csv(without, tmp / "timeseries_without.csv")
    np.savez_compressed(tmp / "arrays_with.npz", **with_.arrays())
    np.savez_compressed(tmp / "arrays_without.npz", **without.arrays())
    figure(with_, without, tmp)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    print(
        f"{scenario.name}: {with_.t_ms.size} intervals of 3 min, {len(with_.names)} GERs, "
        f"seed {seed}"
    )
    print(
        f"RMS dE_ref with sharing {data['rms_delta_e_with_kwh']:.3f} kWh, without "
        f"{data['rms_delta_e_without_kwh']:.3f} kWh, ratio "
        f"{data['rms_ratio_with_over_without']:.3f}; max |dE_ref| "
        f"{data['max_abs_delta_e_with_kwh']:.2f} / {data['max_abs_delta_e_without_kwh']:.2f} kWh"
    )
    print(
        f"energy residual {data['energy_residual_kwh']:.2e} kWh; events {data['events']}; "
        f"wall {data['wall_s']:.2f} s (both runs); messages {with_.messages}"
    )
    print(f"wrote {out}/")
    return 0
