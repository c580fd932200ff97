"""ger_abm/_native.py: when the compiled build may run (fake package trees, no compiler)."""

from __future__ import annotations

import hashlib
import importlib.machinery
import json
from pathlib import Path

from ger_abm import _native

MODS = ("ger_abm.engine.a", "ger_abm.b")
SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def _tree(tmp_path: Path) -> Path:
    (tmp_path / "engine").mkdir()
    (tmp_path / "engine" / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    (tmp_path / "c.py").write_text("z = 3\n")
    return tmp_path


def _build(root: Path) -> None:
    """What setup.py leaves: an extension module per module and the group's library,
    then the record."""
    (root / "engine" / ("a" + SUFFIX)).write_bytes(b"a built")
    (root / ("b" + SUFFIX)).write_bytes(b"b built")
    (root / ("_compiled__mypyc" + SUFFIX)).write_bytes(b"the group")
    (root / "_native_build.json").write_text(json.dumps(
        {"modules": _native.source_hashes(root, MODS),
         "extensions": _native.extension_hashes(root, MODS)}))  # fmt: skip


def test_sources_and_extensions_are_found_by_module_name(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    assert _native.source_of("ger_abm.engine.a", root) == root / "engine" / "a.py"
    want = hashlib.sha256(b"y = 2\n").hexdigest()
    assert _native.source_hashes(root, MODS)["ger_abm.b"] == want
    assert _native.extension_of("ger_abm.b", root) is None
    _build(root)
    assert _native.extension_of("ger_abm.b", root) == root / ("b" + SUFFIX)
    assert sorted(_native.extension_hashes(root, MODS)) == sorted(
        ["engine/a" + SUFFIX, "b" + SUFFIX, "_compiled__mypyc" + SUFFIX])
    assert _native.built_modules(root) == ["ger_abm.b", "ger_abm.engine.a"]


def test_without_a_build_the_sources_run(tmp_path: Path) -> None:
    assert _native.decide(_tree(tmp_path), {}, MODS) == (False, "no compiled build")


def test_a_current_build_runs_unless_pure_is_asked_for(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    _build(root)
    assert _native.decide(root, {}, MODS) == (True, "compiled")
    assert _native.decide(root, {"GER_ABM_PURE": "0"}, MODS) == (True, "compiled")
    assert _native.decide(root, {"GER_ABM_PURE": "1"}, MODS) == (False, "GER_ABM_PURE is set")


def test_a_source_edited_since_the_build_stops_the_whole_group(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    _build(root)
    (root / "engine" / "a.py").write_text("x = 1  # edited\n")
    ok, why = _native.decide(root, {}, MODS)
    assert not ok and why == "changed since the build: ger_abm.engine.a"


def test_extension_modules_of_another_build_or_a_half_build_do_not_run(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    _build(root)
    (root / ("_compiled__mypyc" + SUFFIX)).write_bytes(b"another build's group")
    assert _native.decide(root, {}, MODS) == (False, "the extension modules are not the ones built")
    _build(root)
    (root / ("b" + SUFFIX)).unlink()  # a build stopped half-way
    assert _native.decide(root, {}, MODS) == (False, "the extension modules are not the ones built")
    _build(root)
    (root / ("c" + SUFFIX)).write_bytes(b"left by a build of more modules")
    assert _native.decide(root, {}, MODS) == (False, "extension modules not in the build: ger_abm.c")
    _build(root)
    assert _native.decide(root, {}, MODS[:1]) == (False, "built for other modules")


def test_a_build_file_that_does_not_read_is_no_build(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    (root / "_native_build.json").write_text("{not json")
    ok, why = _native.decide(root, {}, MODS)
    assert not ok and why == "_native_build.json does not read (JSONDecodeError)"
    (root / "_native_build.json").write_text(json.dumps({"modules": {}}))
    assert _native.decide(root, {}, MODS) == (False, "_native_build.json does not read (KeyError)")


def test_the_finder_loads_the_listed_modules_from_source_only(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    finder = _native._SourceFinder(root, MODS)
    spec = finder.find_spec("ger_abm.engine.a", None)
    assert spec is not None and spec.origin == str(root / "engine" / "a.py")
    assert finder.find_spec("ger_abm.engine.model", None) is None


def test_this_process_runs_the_whole_group_compiled_or_none_of_it() -> None:
    for m in _native.MODULES:
        assert _native.source_of(m).is_file(), m
    assert _native.STATE is not None
    ok, _why = _native.STATE
    assert sorted(_native.loaded()) == (sorted(_native.MODULES) if ok else [])
