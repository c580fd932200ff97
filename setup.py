"""Build hook for the optional compiled engine (ger_abm/_native.py): everything else is
in pyproject.toml.  ``GER_ABM_COMPILE=1 pip install -e .`` compiles the modules of
``ger_abm._native.MODULES`` with mypyc (about a minute; ``_build/backend.py`` asks for mypy
in the build environment then, and only then) and, once they are built, records the hash
of each source compiled and of each extension module built beside the extension modules
(``ger_abm/_native_build.json``, in the tree for an editable install, in the wheel
otherwise).  Without it the package is pure Python and nothing is written."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "ger_abm"))
import _native  # noqa: E402  (the list of modules and their hashes, without importing ger_abm)

sys.path.pop(0)


class BuildExt(build_ext):
    """build_ext, then the build's record beside what it built (only once it is built:
    a build that fails leaves no record of itself)."""

    def run(self) -> None:
        super().run()
        if not self.extensions:
            return
        kernel = Path(self.get_ext_fullpath(_native.MODULES[0]))
        package = kernel.parents[len(_native.MODULES[0].split(".")) - 2]  # .../ger_abm
        record = {"modules": _native.source_hashes(HERE / "ger_abm"),
                  "extensions": _native.extension_hashes(package)}  # fmt: skip
        (package / _native.BUILD_FILE.name).write_text(json.dumps(record, indent=1,
                                                                 sort_keys=True) + "\n")  # fmt: skip


ext_modules = []
if os.environ.get("GER_ABM_COMPILE", "") not in ("", "0"):
    try:
        from mypyc.build import mypycify
    except ImportError:
        # (asked for the build's requirements, setuptools runs this file before the backend
        # has had mypy installed: only a build needs it)
        building = {"bdist_wheel", "build", "build_ext", "editable_wheel", "install", "develop"}
        if building & set(sys.argv[1:]):
            raise SystemExit("GER_ABM_COMPILE=1 needs mypyc (mypy) in the build environment: "
                             "pip install 'mypy==2.4.1', then build again") from None  # fmt: skip
    else:
        paths = [str(_native.source_of(m, HERE / "ger_abm").relative_to(HERE))
                 for m in _native.MODULES]  # fmt: skip
        ext_modules = mypycify(paths, group_name=_native.GROUP, opt_level="3")

setup(ext_modules=ext_modules, cmdclass={"build_ext": BuildExt})
