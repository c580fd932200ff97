"""Case 4.2 of the paper: ten GERs, FLC + distributed FCS against no sharing.

Usage:
    python scenarios/case_4_2.py [--config scenarios/case_4_2.toml] [--out runs/case_4_2] [--seed N]

Writes ``summary.json``, ``timeseries_with.csv``, ``timeseries_without.csv``, the arrays as
``.npz`` and ``fig13_tracking.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _run_network import main

from viz.tracking import plot_fig13

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    sys.exit(
        main(
            HERE / "case_4_2.toml",
            "runs/case_4_2",
            lambda w, wo, out: plot_fig13(w, wo, out / "fig13_tracking.png"),
        )
    )
