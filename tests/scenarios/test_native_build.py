"""The compiled build (ger_abm/_native.py, setup.py) against the sources: compiled with mypyc
in a copy of the package, the ten-GER day and its jittered, lossy variant give the same
hashes of every result field as the pure build; a scenario pickles there as here; a source
edited after the build runs from its source, with a warning."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ger_abm import _native

ROOT = Path(__file__).resolve().parents[2]
CASES = "ten_ger_day,jitter_uniform"


def _have_compiler() -> str | None:
    try:
        import mypyc  # noqa: F401
    except ImportError:
        return "mypyc is not installed (pip install -e '.[dev]')"
    if shutil.which(os.environ.get("CC", "gcc")) is None and shutil.which("cc") is None:
        return "no C compiler"
    return None


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    why = _have_compiler()
    if why:
        pytest.skip(why)
    tree = tmp_path_factory.mktemp("native")
    shutil.copytree(ROOT / "ger_abm", tree / "ger_abm",
                    ignore=shutil.ignore_patterns("*.so", "__pycache__", "_native_build.json"))  # fmt: skip
    for f in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, tree / f)
    env = {**os.environ, "GER_ABM_COMPILE": "1"}
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=900)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((tree / "ger_abm" / "_native_build.json").read_text())
    assert sorted(record["modules"]) == sorted(_native.MODULES)
    assert len(record["extensions"]) == len(_native.MODULES) + 1  # and the group's library
    return tree


def _run(tree: Path, out: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "verify_bitwise.py"), "--cases", CASES,
         "--out", str(out)],
        env={**os.environ, "PYTHONPATH": str(tree), "GER_ABM_PURE": "0", **env},
        capture_output=True, text=True, timeout=900)  # fmt: skip


def test_the_compiled_build_gives_the_sources_results_bit_for_bit(built: Path) -> None:
    fast = _run(built, built / "compiled.json")
    assert fast.returncode == 0, fast.stderr[-3000:]
    assert f"ger_abm from {built / 'ger_abm'}" in fast.stdout
    assert f"compiled modules run: {','.join(_native.MODULES)}\n" in fast.stdout
    pure = _run(built, built / "pure.json", GER_ABM_PURE="1")
    assert pure.returncode == 0, pure.stderr[-3000:]
    assert "build: GER_ABM_PURE is set; compiled modules run: none" in pure.stdout
    assert (built / "compiled.json").read_text() == (built / "pure.json").read_text()


def test_a_source_edited_after_the_build_runs_from_its_source(built: Path) -> None:
    probe = ("import warnings\nwarnings.simplefilter('always')\nimport pickle\n"
             "import ger_abm.engine\nfrom ger_abm import _native\n"
             "from ger_abm.io.network_toml import load_network\n"
             "sc = load_network('ger_abm/scenarios/ten_ger_day.toml')\n"
             "b = pickle.dumps(sc)\nassert pickle.dumps(pickle.loads(b)) == b\n"
             "print('RUN', _native.loaded())\n")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(built), "GER_ABM_PURE": "0"}
    proc = subprocess.run([sys.executable, "-c", probe], env=env, cwd=built,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert "RUN ['ger_abm.engine.kernel'" in proc.stdout, proc.stderr  # (the copy's build)
    kernel = built / "ger_abm" / "engine" / "kernel.py"
    text = kernel.read_text()
    try:
        kernel.write_text(text + "\n# edited after the build\n")
        proc = subprocess.run([sys.executable, "-c", probe], env=env, cwd=built,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
    finally:
        kernel.write_text(text)
    assert proc.returncode == 0, proc.stderr
    assert "RUN []" in proc.stdout
    assert "changed since the build: ger_abm.engine.kernel" in proc.stderr
