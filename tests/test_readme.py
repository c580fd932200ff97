"""The README's Quick start: two commands in a bash block; they work as written."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "no bash block under 'Quick start'"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_two_commands_and_ci_runs_the_second() -> None:
    cmds = quick_start()
    assert len(cmds) == 2
    ci = (ROOT / ".ci" / "run").read_text()
    assert cmds[1] in ci  # CI runs the README's test command
    assert "pip install" in cmds[0] and "ger-abm run case_4_2 --rrd" in cmds[0]


def test_main_job_runs_as_written() -> None:
    # The install part has been done by whoever runs the tests; run the main job as written,
    # from the repository root, with the installed console script.
    main_job = quick_start()[0].split("&&")[-1].strip()
    argv = shlex.split(main_job)
    assert argv[0] == ".venv/bin/ger-abm"
    argv[0] = str(Path(sys.executable).with_name("ger-abm"))
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads((ROOT / "runs" / "case_4_2" / "summary.json").read_text())
    assert summary["rms_delta_e_with_kwh"] < summary["rms_delta_e_without_kwh"]
    assert (ROOT / "runs" / "case_4_2.rrd").stat().st_size > 0


def test_link_preset_table_matches_the_shipped_presets() -> None:
    import tomllib

    from ger_abm.io.network_toml import PRESETS_FILE

    presets = tomllib.loads(PRESETS_FILE.read_text())["links"]
    rows = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 7 and cells[0].strip("`") in presets:
            rows[cells[0].strip("`")] = cells
    assert set(rows) == set(presets)
    for name, (_, lat, jit, loss, burst, bw, _src) in rows.items():
        p = presets[name]
        assert int(lat) == p["latency_ms"] and float(loss) == p["loss"], name
        kind, scale = jit.split()
        assert kind == p["jitter"] and float(scale) == p["jitter_ms"], name
        assert float(bw.replace(" ", "")) == p["bandwidth_kbps"], name
        b = p.get("burst")
        assert (burst == "-") if b is None else [float(x) for x in burst.split(",")] == [
            b["p_enter"], b["p_exit"], b["loss_bad"]], name  # fmt: skip


def test_message_size_rule_matches_the_links() -> None:
    """The README's message size is the one a link serialises: 40 bytes plus 8 per number,
    a plan of T slots carrying its value and its T slots (40 + 8 (1 + T) bytes)."""
    import numpy as np

    from ger_abm.engine.kernel import Kernel
    from ger_abm.engine.network import HEADER_BYTES, LinkSpec, Message, MessageNetwork

    text = " ".join((ROOT / "README.md").read_text().split())
    m = re.search(r"a message of (\d+) bytes plus 8 per number it carries \(its value; a plan "
                  r"also its T slots: (\d+) \+ 8 \(1 \+ T\) bytes\)", text)  # fmt: skip
    assert m, "the README's message size rule"
    assert int(m.group(1)) == int(m.group(2)) == HEADER_BYTES
    link = LinkSpec(latency_ms=0, jitter="none", bandwidth_kbps=8.0)  # 8 bit/ms: 1 ms a byte
    net = MessageNetwork(Kernel(), [(0, 1)], [link], [np.random.default_rng(0)])
    net.handlers[1] = lambda msg: None
    for t in (1, 24, 96):
        sent = 1_000_000 * t  # the queue empty again
        plan = Message("plan", 0, 1, sent, 0, 0.0, data=np.zeros(t))
        assert net.send(plan) == HEADER_BYTES + 8 * (1 + t)
    assert net.send(Message("pc", 0, 1, 10**9, 0, 0.0)) == HEADER_BYTES + 8
