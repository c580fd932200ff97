"""Run ``scenarios/ten_ger_day.toml``: the same as ``ger-abm run scenarios/ten_ger_day.toml [options]``.

Usage:
    python scenarios/ten_ger_day.py [--out DIR] [--rrd FILE] [--seed N] [--until DURATION]
"""

from __future__ import annotations

import sys
from pathlib import Path

from ger_abm.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", str(Path(__file__).with_suffix(".toml")), *sys.argv[1:]]))
