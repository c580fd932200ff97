"""Build hook for the optional compiled engine (ger_abm/_native.py): everything else is
in pyproject.toml.  ``GER_ABM_COMPILE=1 pip install -e .`` compiles the modules of
``ger_abm._native.MODULES`` with mypyc (build time about a minute) and records the
hash of each source compiled; without it the package is pure Python."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from setuptools import setup

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "ger_abm"))
import _native  # noqa: E402  (the list of modules and their hashes, without importing ger_abm)

sys.path.pop(0)

ext_modules = []
build_file = HERE / "ger_abm" / _native.BUILD_FILE.name
if os.environ.get("GER_ABM_COMPILE", "") not in ("", "0"):
    from mypyc.build import mypycify

    paths = [str(_native.source_of(m, HERE / "ger_abm").relative_to(HERE)) for m in _native.MODULES]
    ext_modules = mypycify(paths, group_name=_native.GROUP, opt_level="3")
    build_file.write_text(json.dumps({"modules": _native.source_hashes(HERE / "ger_abm")},
                                     indent=1, sort_keys=True) + "\n")  # fmt: skip
elif build_file.exists():
    build_file.unlink()  # a pure build: extension modules left beside the sources do not run

setup(ext_modules=ext_modules)
