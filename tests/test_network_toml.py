"""Reading network scenario files: per-edge links by GER name, presets, timing, clocks."""

from __future__ import annotations

import tomllib

import pytest

from ger_abm.cli import SCENARIO_DIR
from ger_abm.engine.network import BurstSpec, LinkSpec
from ger_abm.errors import ConfigError, Problem
from ger_abm.io.network_toml import PRESETS_FILE, load_network, network_from_dict, read_toml


def test_feeder_lte_links_timing_and_clocks() -> None:
    sc = load_network(SCENARIO_DIR / "feeder_lte.toml")
    base = load_network(SCENARIO_DIR / "ten_ger_day.toml")
    names = [g.name for g in sc.gers]
    by_name = {(names[e.a], names[e.b]): e for e in sc.edges}
    lte = tomllib.loads(PRESETS_FILE.read_text())["links"]["lte"]
    e = by_name[("DER1", "DER2")]
    assert e.link == LinkSpec(latency_ms=lte["latency_ms"], jitter=lte["jitter"],
                              jitter_ms=lte["jitter_ms"], loss=lte["loss"],
                              burst=BurstSpec(**lte["burst"]),
                              bandwidth_kbps=lte["bandwidth_kbps"])  # fmt: skip
    assert by_name[("DER4", "DER5")].link.down == ((36_000_000, 39_600_000),)
    bursty = [k for k, x in by_name.items() if x.link.burst == BurstSpec(0.01, 0.25, 0.6)]
    assert sorted(bursty) == [("DER2", "DER3"), ("DER8", "DER9")]
    assert sc.timing.mmpc_compute.ms == 2000.0 and sc.timing.plan_deadline_ms == 60_000
    assert sc.timing.flc_compute.jitter == "uniform"
    assert max(g.clock_offset_ms for g in sc.gers) == 500
    # The same network and profiles as the day it is built from: only the timing differs.
    assert [(e.a, e.b) for e in sc.edges] == [(e.a, e.b) for e in base.edges]
    for x, y in zip(sc.edges, base.edges, strict=True):
        assert (x.p_ref_kw == y.p_ref_kw).all() and x.p_rn_kw == y.p_rn_kw
    assert "plan_deadline_ms" not in sc.mmpc_options


def test_a_files_own_preset_and_edge_keys_override() -> None:
    raw = read_toml(SCENARIO_DIR / "feeder_lte.toml")
    raw["links"]["lte"] = {"latency_ms": 7, "jitter": "none"}  # replaces the shipped one
    raw["edge"][0]["loss"] = 0.25  # and an edge's own key overrides its preset
    raw["edge"][1]["link"] = {"latency_ms": 3, "bandwidth_kbps": 64.0}  # an inline link
    sc = network_from_dict(raw, "x.toml")
    assert sc.edges[0].link == LinkSpec(latency_ms=7, jitter="none", loss=0.25)
    assert sc.edges[1].link == LinkSpec(latency_ms=3, bandwidth_kbps=64.0)
    assert sc.edges[2].link == LinkSpec(latency_ms=7, jitter="none")


def test_edge_defaults_may_name_a_preset() -> None:
    raw = read_toml(SCENARIO_DIR / "ten_ger_day.toml")
    for key in ("latency_ms", "jitter", "jitter_ms", "loss"):
        del raw["edge_defaults"][key]
    raw["edge_defaults"]["link"] = "fibre"
    sc = network_from_dict(raw, "x.toml")
    assert {e.link.latency_ms for e in sc.edges} == {2}
    assert all(e.link.bandwidth_kbps == 50_000.0 for e in sc.edges)


def test_one_bad_ger_value_is_one_problem_not_one_per_edge_naming_it() -> None:
    """A GER dropped for a bad value still has its name: the [[edge]]s naming it are not
    reported as naming no GER."""
    raw = read_toml(SCENARIO_DIR / "feeder_lte.toml")
    raw["ger"][1]["clock_offset_ms"] = 60.5  # DER2, named by edge[0] and edge[1]
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    assert info.value.records == (Problem("ger[1].clock_offset_ms", 60.5, "must be an integer"),)
    raw["ger"][1]["name"] = 7  # a GER without a name: the edges naming "DER2" name none
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    fields = [q.field for q in info.value.records]
    assert fields[:2] == ["ger[1].clock_offset_ms", "ger[1].name"]
    assert "edge[0].b" in fields and "edge[1].a" in fields


def test_bad_edge_defaults_link_values_are_refused_when_every_edge_names_its_link() -> None:
    raw = read_toml(SCENARIO_DIR / "feeder_lte.toml")  # [[edge]]s only, each with a link
    raw["edge_defaults"].update({"latency_ms": -5, "jitter": "bogus", "loss": 7.0})
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    fields = [q.field for q in info.value.records]
    assert fields == ["edge_defaults.latency_ms", "edge_defaults.jitter", "edge_defaults.loss"]
    raw = read_toml(SCENARIO_DIR / "feeder_lte.toml")
    raw["edge_defaults"]["link"] = {"latency_ms": 5, "burst": {"p_enter": 2.0, "p_exit": 0.1,
                                                               "loss_bad": 0.1}}  # fmt: skip
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    assert info.value.records == (
        Problem("edge_defaults.link.burst.p_enter", 2.0, "must be a probability in [0, 1]"),
    )
    # A good default link, and one by a preset's name, are accepted as before.
    raw["edge_defaults"]["link"] = "fibre"
    raw["edge_defaults"]["latency_ms"] = 3
    assert len(network_from_dict(raw, "x.toml").edges) == 14


def test_ger_positions_are_read_all_or_none() -> None:
    """``[[ger]] position = [x, y]``: every GER's map place, or none; a bad one is named in
    the file's terms."""
    raw = read_toml(SCENARIO_DIR / "ten_ger_day.toml")
    for i, g in enumerate(raw["ger"]):
        g["position"] = [float(i), float(i % 3)]
    sc = network_from_dict(raw, "x.toml")
    assert [g.position for g in sc.gers] == [(float(i), float(i % 3)) for i in range(10)]
    del raw["ger"][4]["position"]
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    assert info.value.records == (
        Problem("ger[0].position", [0.0, 0.0],
                "but ger[4] has none: give every GER a position, or none"),
    )  # fmt: skip
    raw["ger"][4]["position"] = [1.0, "north"]
    raw["ger"][5]["position"] = [1.0, 2.0, 3.0]
    with pytest.raises(ConfigError) as info:
        network_from_dict(raw, "x.toml")
    assert [(q.field, q.why) for q in info.value.records] == [
        ("ger[4].position", "must be [x, y], two finite numbers"),
        ("ger[5].position", "must be [x, y], two finite numbers"),
    ]
    assert all(g.position is None for g in load_network(SCENARIO_DIR / "ten_ger_day.toml").gers)
