"""ger_abm/_native.py: when the compiled build may run (fake package trees, no compiler)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ger_abm import _native

MODS = ("ger_abm.engine.a", "ger_abm.b")


def _tree(tmp_path: Path) -> Path:
    (tmp_path / "engine").mkdir()
    (tmp_path / "engine" / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    return tmp_path


def _build(root: Path) -> None:
    (root / "_native_build.json").write_text(json.dumps(
        {"modules": _native.source_hashes(root, MODS)}))


def test_sources_are_found_by_module_name(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    assert _native.source_of("ger_abm.engine.a", root) == root / "engine" / "a.py"
    want = hashlib.sha256(b"y = 2\n").hexdigest()
    assert _native.source_hashes(root, MODS)["ger_abm.b"] == want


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


def test_a_build_file_that_does_not_read_is_no_build(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    (root / "_native_build.json").write_text("{not json")
    ok, why = _native.decide(root, {}, MODS)
    assert not ok and why == "_native_build.json does not read (JSONDecodeError)"
    (root / "_native_build.json").write_text(json.dumps({"other": 1}))
    assert _native.decide(root, {}, MODS) == (False, "_native_build.json does not read (KeyError)")


def test_the_finder_loads_the_listed_modules_from_source_only(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    finder = _native._SourceFinder(root, MODS)
    spec = finder.find_spec("ger_abm.engine.a", None)
    assert spec is not None and spec.origin == str(root / "engine" / "a.py")
    assert finder.find_spec("ger_abm.engine.model", None) is None


def test_every_compiled_module_exists_and_this_checkout_runs_its_sources() -> None:
    for m in _native.MODULES:
        assert _native.source_of(m).is_file(), m
    # the test suite imports the package as built here: say which build that is
    assert _native.STATE is not None
    assert set(_native.loaded()) <= set(_native.MODULES)
