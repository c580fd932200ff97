"""Any scenario file, by its kind: ``[case] kind = "mmpc" | "network" | "device"``.

The one place that turns a file (or its parsed, merged tables) into the scenario object of
its kind, for ``ger-abm run`` / ``validate`` and for the points of a sweep.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ger_abm.errors import ConfigError
from ger_abm.io.network_toml import network_from_dict, read_toml

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
KINDS = ("mmpc", "network", "device")


def scenario_kind(raw: dict[str, Any], source: str) -> str:
    """The file's ``case.kind``; a one-line ConfigError if it has none that ger-abm runs."""
    case = raw.get("case", {})
    if not isinstance(case, dict):
        raise ConfigError([f"case = {case!r} must be a table ([case])"], source)
    kind = case.get("kind")
    if kind not in KINDS:
        raise ConfigError([f"case.kind = {kind!r} must be 'mmpc', 'network' or 'device'"], source)
    return str(kind)


def shipped() -> list[Path]:
    """The scenario files that come with ger-abm (package data)."""
    return sorted(SCENARIO_DIR.glob("*.toml"))


def resolve_scenario(name: str) -> str:
    """A scenario argument as a file path: an existing file, else a shipped scenario's name
    as ``ger-abm list`` prints it (``case_4_2`` or ``case_4_2.toml``)."""
    if Path(name).is_file() or "/" in name or "\\" in name:
        return name
    stem = name[:-5] if name.endswith(".toml") else name
    candidate = SCENARIO_DIR / f"{stem}.toml"
    return str(candidate) if candidate.is_file() else name


def scenario_from_dict(raw: dict[str, Any], source: str) -> tuple[str, Any]:
    """(kind, scenario) of a file's merged tables (``read_toml``), validated whole."""
    kind = scenario_kind(raw, source)
    default_name = Path(source).stem
    if kind == "mmpc":
        from ger_abm.io.mmpc_toml import mmpc_case_from_dict

        return kind, mmpc_case_from_dict(raw, source, default_name=default_name)
    if kind == "device":
        from ger_abm.io.device_toml import device_case_from_dict

        return kind, device_case_from_dict(raw, source, default_name=default_name)
    return kind, network_from_dict(raw, source)


def load_scenario(path: str) -> tuple[str, Any]:
    """(kind, scenario) of a scenario file (or a shipped scenario's name)."""
    path = resolve_scenario(path)
    return scenario_from_dict(read_toml(path), path)
