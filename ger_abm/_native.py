"""The engine's optional compiled build: which modules mypyc compiles, and whether this
process runs them.

``GER_ABM_COMPILE=1 pip install -e .`` (or a non-editable install) compiles
:data:`MODULES` with mypyc (``setup.py``) into extension modules beside their sources, one
shared library for the group (``ger_abm/_compiled__mypyc*.so``), and writes
:data:`BUILD_FILE` once they are built: each source's SHA-256 as compiled and each
extension module's as built.  Python would import an extension module before its source,
so that a source edited since the build would not run; here the compiled modules run only
while every source is the one they were compiled from and every extension module the one
built from it (a build that failed or stopped half-way, or one of other modules, does not
run).  Otherwise (a source changed, the build file missing or unreadable, another
build's extension modules, or ``GER_ABM_PURE=1``) a finder on ``sys.meta_path`` loads all of them from their sources: a
compiled module calls the others of its group directly, so the group runs whole or not
at all.  :func:`check` decides, once, when ``ger_abm`` is imported, before any of them.

The results are the same bit for bit (``tests/scenarios/test_native_build.py`` compiles the
build and compares the ten-GER day's every field); only the time differs
(``benchmarks/bench_scale.py`` says which build it measured).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType

#: the modules the compiled build compiles: the message path, the ports, the fleet's
#: integration, the plans in force, the recorder, the solve worker's engine side, the
#: clocks and the FCS list forms (what a 1,000-GER day spends most of its Python in).  Not
#: ``engine/model.py``: mypyc 2.4.1's build of it fails at run time (SystemError in
#: dictobject.c, binding a method of GridModel, a subclass of Mesa's Model); not
#: ``engine/invariants.py`` (it subclasses a builtin type); not ``_solve_worker.py`` (it
#: runs as ``python -m``, which an extension module cannot)
MODULES = (
    "ger_abm.engine.kernel",
    "ger_abm.engine.network",
    "ger_abm.engine.protocol",
    "ger_abm.engine.ports",
    "ger_abm.engine.fleet",
    "ger_abm.engine.plans",
    "ger_abm.engine.recorder",
    "ger_abm.engine.solve_pool",
    "ger_abm.engine.rounds",
)
#: the group's shared library, ``ger_abm/_compiled__mypyc*.so``
GROUP = "ger_abm._compiled"
ROOT = Path(__file__).resolve().parent
#: written by ``setup.py`` when it compiles: ``{"modules": {name: sha256 of its source}}``
BUILD_FILE = ROOT / "_native_build.json"


def source_of(name: str, root: Path = ROOT) -> Path:
    """The source file of one of :data:`MODULES` under the package directory ``root``."""
    return root.joinpath(*name.split(".")[1:]).with_suffix(".py")


def extension_of(name: str, root: Path = ROOT) -> Path | None:
    """The extension module beside a module's source (any of this Python's suffixes:
    ``.cpython-311-x86_64-linux-gnu.so``, ``.pyd``, ...), or None."""
    base = source_of(name, root).with_suffix("")
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = base.with_name(base.name + suffix)
        if p.is_file():
            return p
    return None


def source_hashes(root: Path = ROOT, modules: Sequence[str] = MODULES) -> dict[str, str]:
    """SHA-256 of each module's source, by name."""
    return {m: hashlib.sha256(source_of(m, root).read_bytes()).hexdigest() for m in modules}


def extension_hashes(root: Path = ROOT, modules: Sequence[str] = MODULES) -> dict[str, str]:
    """SHA-256 of each module's extension module and of the group's library, by path
    relative to ``root`` (a module without one is left out)."""
    files = [extension_of(m, root) for m in (*modules, GROUP + "__mypyc")]
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files if p is not None}  # fmt: skip


def built_modules(root: Path = ROOT) -> list[str]:
    """The package's modules under ``root`` that have an extension module beside their
    source (whatever build left it)."""
    out = []
    for src in root.rglob("*.py"):
        name = ".".join(("ger_abm", *src.relative_to(root).with_suffix("").parts))
        if extension_of(name, root) is not None:
            out.append(name)
    return sorted(out)


def decide(root: Path = ROOT, environ: Mapping[str, str] = os.environ,
           modules: Sequence[str] = MODULES) -> tuple[bool, str]:  # fmt: skip
    """Whether the compiled modules under ``root`` may run, and why (or why not): the
    build file's sources are today's, its extension modules (and the group's library) are
    the ones beside them, bit for bit, and no other module has one."""
    if environ.get("GER_ABM_PURE", "") not in ("", "0"):
        return False, "GER_ABM_PURE is set"
    build = root / BUILD_FILE.name
    if not build.is_file():
        return False, "no compiled build"
    try:
        record = json.loads(build.read_text())
        built, exts = dict(record["modules"]), dict(record["extensions"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return False, f"{build.name} does not read ({type(exc).__name__})"
    if set(built) != set(modules):
        return False, "built for other modules"
    try:
        now = source_hashes(root, modules)
        there = extension_hashes(root, modules)
    except OSError as exc:
        return False, f"a source does not read ({type(exc).__name__})"
    changed = sorted(m for m in modules if built.get(m) != now[m])
    if changed:
        return False, f"changed since the build: {', '.join(changed)}"
    if there != exts or len(exts) != len(modules) + 1:
        return False, "the extension modules are not the ones built"
    stray = sorted(set(built_modules(root)) - set(modules))
    if stray:
        return False, f"extension modules not in the build: {', '.join(stray)}"
    return True, "compiled"


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds :data:`MODULES` as their sources (ahead of their extension modules)."""

    def __init__(self, root: Path, modules: Sequence[str]) -> None:
        self.root, self.modules = root, frozenset(modules)

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:  # fmt: skip
        if fullname not in self.modules:
            return None
        return importlib.util.spec_from_file_location(fullname, source_of(fullname, self.root))


#: (compiled modules may run, why), set by :func:`check`
STATE: tuple[bool, str] | None = None


def check() -> tuple[bool, str]:
    """Decide once whether this process runs the compiled modules; where it does not but
    they are there, load their sources instead (a changed source: with a warning)."""
    global STATE
    if STATE is not None:
        return STATE
    ok, why = decide()
    if not ok:
        try:
            forced = sorted(set(built_modules()) | set(MODULES))
        except OSError:
            forced = list(MODULES)
        if any(extension_of(m) is not None for m in forced):
            sys.meta_path.insert(0, _SourceFinder(ROOT, forced))
            if why not in ("no compiled build", "GER_ABM_PURE is set"):
                warnings.warn(f"ger_abm: running the engine from its sources, not its compiled "
                              f"build ({why}); rebuild it with GER_ABM_COMPILE=1 pip install "
                              f"-e .", RuntimeWarning, stacklevel=3)  # fmt: skip
    STATE = (ok, why)
    return STATE


def loaded() -> list[str]:
    """Which of :data:`MODULES` this process has imported compiled."""
    out = []
    for m in MODULES:
        mod = sys.modules.get(m)
        if mod is not None and str(getattr(mod, "__file__", "")).endswith(".so"):
            out.append(m)
    return out
