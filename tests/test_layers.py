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


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the ger_abm modules it imports anywhere (top level, in functions, under
    TYPE_CHECKING): ``from pkg import name`` counts as ``pkg.name`` where that is a module."""
    paths = {_module_name(p): p for p in (ROOT / "ger_abm").rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in paths.items():
        deps: set[str] = set()
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name in paths)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                for a in node.names:
                    full = f"{base}.{a.name}"
                    deps.add(full if full in paths else base)
        graph[mod] = {d for d in deps if d in paths and d != mod}
    return graph


def test_no_import_cycle_anywhere_lazy_imports_included() -> None:
    graph = import_graph()
    assert "ger_abm.control.exact" in graph and graph["ger_abm.control.mmpc"]
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = [*stack[stack.index(d) :], d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_solve_worker_imports_the_control_layer_only() -> None:
    """The worker process (ger_abm._solve_worker) loads no engine, Mesa or SimPy: its
    imports are the standard library's, numpy, ger_abm.control, ger_abm.variation and
    ger_abm.fates (which import numpy and ger_abm.control only) and ger_abm._gc (which
    imports the standard library's only)."""
    import sys

    mods = imports(ROOT / "ger_abm" / "_solve_worker.py")
    own = {m for m in mods if m.split(".")[0] == "ger_abm"}
    assert own and all(m in ("ger_abm", "ger_abm._gc", "ger_abm.variation", "ger_abm.fates")
                       or m.startswith("ger_abm.control") for m in own), own  # fmt: skip
    for pure in ("variation.py", "fates.py"):
        var = imports(ROOT / "ger_abm" / pure)
        assert all(m.startswith("ger_abm.control") or m.split(".")[0] in ("numpy", "__future__")
                   or m.split(".")[0] in sys.stdlib_module_names for m in var), var  # fmt: skip
    assert {m.split(".")[0] for m in imports(ROOT / "ger_abm" / "_gc.py")} <= (
        set(sys.stdlib_module_names) | {"__future__"})
    others = {m.split(".")[0] for m in mods} - {"ger_abm", "numpy", "__future__"}
    assert others <= set(sys.stdlib_module_names), others
