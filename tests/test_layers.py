"""Layers import one way: control <- engine <- io/studies <- cli <- viz (viz.cli is the command)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def modules(sub: str) -> list[Path]:
    return sorted((ROOT / "ger_abm" / sub).rglob("*.py")) if sub else []


def test_control_is_pure() -> None:
    for path in modules("control"):
        bad = {m for m in imports(path) if m.split(".")[0] in ("simpy", "mesa", "rerun", "viz")}
        bad |= {m for m in imports(path) if m.startswith("ger_abm.") and not m.startswith(
            ("ger_abm.control", "ger_abm.errors"))}  # fmt: skip
        assert not bad, f"{path.name} imports {bad}"


def test_engine_does_not_import_io_cli_or_viz() -> None:
    for path in modules("engine"):
        bad = {
            m
            for m in imports(path)
            if m.startswith(("ger_abm.io", "ger_abm.cli", "ger_abm.studies", "viz", "rerun"))
        }
        assert not bad, f"{path.name} imports {bad}"


def test_nothing_in_ger_abm_imports_viz() -> None:
    """viz imports ger_abm, never the reverse: the figures reach the CLI from viz.cli."""
    for path in sorted((ROOT / "ger_abm").rglob("*.py")):
        assert not {m for m in imports(path) if m.split(".")[0] == "viz"}, path
