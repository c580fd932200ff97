"""The ``ger-abm`` command line: run, list and validate scenarios.

    ger-abm run SCENARIO [--out DIR] [--force] [--rrd FILE] [--seed N] [--until DURATION]
                         [--spawn] [--connect URL] [--progress/--no-progress] [--status FILE]
    ger-abm list
    ger-abm validate SCENARIO

Exit codes: 0 done; 1 the environment or the run failed (a write, a solver); 2 bad input
(one line naming the field and the value, before any work); 130 / 143 stopped by SIGINT /
SIGTERM, with the results up to then written and marked ``partial``.

A run never deletes or overwrites what it did not create.  It builds its output folder
under a temporary name beside the target, with a marker file (:data:`MARKER`, the run's
metadata), and moves it into place when complete.  The target may be absent or an empty
folder; a non-empty one only with ``--force`` and only when it carries the marker (an
earlier run's folder, replaced whole); never the working directory or a folder holding it,
``/``, the home folder, a file or the scenario's folder.  ``--rrd`` is written through a
temporary file and a rename, and replaces an existing file only when that is a recording
(or with ``--force``).

This is ger_abm's top layer, and it draws no figures itself: :mod:`viz` imports ger_abm,
never the reverse.  The ``ger-abm`` command is :func:`viz.cli.main`, which passes this
module's :func:`main` a :class:`Figures` that draws them; ``python -m ger_abm.cli`` runs
the same commands without figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import Any, Protocol

import numpy as np

from ger_abm.errors import ConfigError, GerAbmError
from ger_abm.io.network_toml import read_toml
from ger_abm.io.scenarios import SCENARIO_DIR, load_scenario, resolve_scenario, shipped
from ger_abm.sweep.store import current_umask

__all__ = ["MARKER", "SCENARIO_DIR", "Figures", "NoFigures", "main", "parse_duration"]
#: The file in every output folder that says ger-abm wrote it (JSON: the run's metadata).
MARKER = ".ger-abm-run"
#: Exit codes of a run stopped by a signal (128 + the signal's number).
SIGNAL_EXIT: dict[int, int] = {int(signal.SIGINT): 130, int(signal.SIGTERM): 143}
_UNITS_MS = {"ms": 1, "s": 1_000, "min": 60_000, "h": 3_600_000, "d": 86_400_000}


def parse_duration(text: str) -> int:
    """``"90s"``, ``"15min"``, ``"5h"``, ``"1d"``, ``"300000ms"`` -> ms."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]+)?)\s*(ms|s|min|h|d)\s*", text)
    if not m:
        raise ConfigError([f"--until = {text!r} must be a number with a unit: ms, s, min, h or d"])
    return round(float(m.group(1)) * _UNITS_MS[m.group(2)])


class Figures(Protocol):
    """Draws a run's figures into its (temporary) output folder."""

    def mmpc(self, config: Any, runs: list[Any], out: Path) -> None:
        """Case 4.1: Fig. 8-10 per sub-case and the FLC surface (Fig. 11)."""

    def device(self, runs: list[Any], out: Path) -> None:
        """Case 4.3: Fig. 14 and each sub-case's powers and bus voltage."""

    def network(self, scenario: Any, result: Any, without: Any | None, out: Path) -> None:
        """A network run: overview, topology (Fig. 12), u_bus, and Fig. 13 with ``without``."""

    def sweep(self, study: Any, agg: list[dict[str, Any]], out: Path) -> None:
        """A sweep's figures: each of the study's metrics against its parameter, the mean
        and the 95 % band over seeds (``agg``: :func:`ger_abm.sweep.store.aggregate`)."""


class NoFigures:
    """The default: a run writes its data and no figures."""

    def mmpc(self, config: Any, runs: list[Any], out: Path) -> None:
        pass

    def device(self, runs: list[Any], out: Path) -> None:
        pass

    def network(self, scenario: Any, result: Any, without: Any | None, out: Path) -> None:
        pass

    def sweep(self, study: Any, agg: list[dict[str, Any]], out: Path) -> None:
        pass


# ------------------------------------------------------------------------------ commands


def cmd_list(_: argparse.Namespace) -> int:
    rows = []
    for path in shipped():
        try:
            raw = read_toml(path)
            case = raw.get("case", {})
            rows.append((path.name, str(case.get("kind", "?")), str(case.get("title", ""))))
        except ConfigError as exc:
            rows.append((path.name, "invalid", str(exc)))
    width = max((len(r[0]) for r in rows), default=10)
    print(f"{'scenario':<{width}}  {'kind':<8}  title")
    for name, kind, title in rows:
        name = name.removesuffix(".toml")
        print(f"{name:<{width}}  {kind:<8}  {title}")
    print(f"(in {SCENARIO_DIR}; run or validate one by its name, e.g. 'ger-abm run case_4_2')")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    args.scenario = resolve_scenario(args.scenario)
    kind, sc = load_scenario(args.scenario)
    if kind == "device":
        print(f"ok: {args.scenario}: device case {sc.name!r}, {len(sc.spec.converters)} "
              f"converters, {len(sc.subcases)} sub-cases")  # fmt: skip
    elif kind == "mmpc":
        print(f"ok: {args.scenario}: MMPC case {sc.name!r}, {len(sc.ports)} R-ports, "
              f"{np.asarray(sc.base['p_ref']).shape[1]} intervals, methods {list(sc.methods)}")  # fmt: skip
    else:
        print(f"ok: {args.scenario}: network {sc.name!r}, {len(sc.gers)} GERs, {len(sc.edges)} "
              f"edges, {sc.duration_ms / 3.6e6:g} h"
              + (", device model on" if sc.device is not None else ""))  # fmt: skip
    return 0


class _Progress:
    """A progress bar in simulated time, on stderr."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, now_ms: int, until_ms: int) -> None:
        if not self.enabled:
            return
        frac = now_ms / until_ms if until_ms else 1.0
        bar = "#" * int(30 * frac)
        wall = time.perf_counter() - self.t0
        sys.stderr.write(f"\r[{bar:<30}] {now_ms / 3.6e6:6.2f} / {until_ms / 3.6e6:.2f} h "
                         f"simulated, {wall:5.1f} s")  # fmt: skip
        if now_ms >= until_ms:
            sys.stderr.write("\n")
        sys.stderr.flush()


class _Status:
    """``--status FILE``: the simulated time reached, rewritten (by a rename, so a reader
    never sees half of it) every 15 simulated minutes, for scripts that watch a run:
    ``{"phase": "with" | "without", "sim_ms": ..., "until_ms": ..., "pid": ...}``."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.phase = "with"

    def __call__(self, now_ms: int, until_ms: int) -> None:
        if self.path is None:
            return
        data = {"phase": self.phase, "sim_ms": int(now_ms), "until_ms": int(until_ms),
                "pid": os.getpid()}  # fmt: skip
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(data) + "\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            _warn(f"--status {self.path}: {exc.strerror or exc}; no more status")
            self.path = None


class _Abort(BaseException):
    """A second signal: stop at once, write nothing."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _Stop:
    """SIGINT and SIGTERM during a run: the handler only notes the signal; the run stops at
    its next 3-min boundary (``should_stop``) or between sub-cases.  A second signal aborts
    at once (:class:`_Abort`)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            raise _Abort(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else "-"

    @contextmanager
    def installed(self) -> Iterator[None]:
        """The handlers, for the duration of the block; the old ones are put back."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        old = {s: signal.signal(s, self._handler) for s in SIGNAL_EXIT}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)


@dataclass
class _Outcome:
    """What a run wrote into its temporary folder."""

    lines: list[str] = field(default_factory=list)  # stdout lines of a run that finished
    partial: bool = False
    stopped_at_ms: int | None = None
    where: str = ""  # where a signal stopped it, for the one line
    empty: bool = False  # stopped before anything completed: nothing to write
    results: list[Any] = field(default_factory=list)  # the network runs, for a viewer


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)


def _run_mmpc(config: Any, tmp: Path, seed: int, figures: Figures, stop: _Stop) -> _Outcome:
    from ger_abm.studies.mmpc_case import (
        run_mmpc_case,
        summary_json,
        write_plans_csv,
        write_summary,
    )

    runs = run_mmpc_case(config, seed, should_stop=stop)
    planned = 3 * len(config.methods)
    if not runs:
        return _Outcome(partial=True, empty=True, where="before the first sub-case was solved")
    partial = len(runs) < planned
    data = summary_json(config, runs, seed)
    write_summary(data, tmp / "summary.json")
    write_plans_csv(runs, config.ports, tmp / "plans.csv")
    figures.mmpc(config, runs, tmp)
    where = f"after {len(runs)} of {planned} sub-case solves" if partial else ""
    return _Outcome(lines=_mmpc_lines(config, data), partial=partial, where=where)


def _mmpc_lines(config: Any, data: dict[str, Any]) -> list[str]:
    def f(x: object) -> str:
        return "-" if x is None else str(x)

    def ucs(values: list[float]) -> str:  # one column per R-port
        return " ".join(f"{v:>8.4f}" for v in values) + " " * 9 * (len(config.ports) - len(values))

    uc_head = " ".join(f"{'UC_' + str(n):>8}" for n in config.ports)
    lines = [f"{config.title}  (seed {data['seed']}; t_a, t_b 1-based)"]
    lines.append(f"{'sub':>3} {'method':>6} {'E_init':>7} {uc_head} {'dE_sh':>7} "
          f"{'t_a':>4} {'t_b':>4} {'time_s':>7}")  # fmt: skip
    for r in data["subcases"]:
        lines.append(f"{r['subcase']:>3} {r['method']:>6} {r['e_init_kwh']:>7.2f} {ucs(r['uc'])} "
              f"{r['delta_e_sh_kwh']:>7.3f} {f(r['t_a']):>4} {f(r['t_b']):>4} "
              f"{r['solve_time_s']:>7.3f}")  # fmt: skip
    for i, r in enumerate(data["paper"], start=1):
        lines.append(f"{i:>3} {'paper':>6} {r['e_init_kwh']:>7.2f} {ucs(r.get('uc', []))} "
              f"{r['delta_e_sh_kwh']:>7.3f} {f(r.get('t_a')):>4} {f(r.get('t_b')):>4}")  # fmt: skip
    return lines


def _run_device(case: Any, tmp: Path, figures: Figures, rrd: bool, stop: _Stop) -> _Outcome:
    import csv

    from ger_abm.io.recording import write_device_recording
    from ger_abm.studies import device_case

    runs = []
    for sub in case.subcases:
        if stop():
            break
        runs.append(device_case.run_subcase(case, sub))
    partial = len(runs) < len(case.subcases)
    if not runs:
        return _Outcome(partial=True, empty=True, where="before the first sub-case finished")
    data = device_case.summary_json(case, runs)
    (tmp / "summary.json").write_text(json.dumps(data, indent=2) + "\n")
    for r in runs:
        with (tmp / f"{r.sub.name}_1ms.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            names = list(r.p_conv_kw)
            w.writerow(["t_ms", "u_bus_v", "p_b_kw", "p_u_kw", *[f"p_{c}_kw" for c in names],
                        *[f"u_{n}_v" for n in r.port_v]])  # fmt: skip
            for k in range(r.t_ms.size):
                w.writerow([int(r.t_ms[k]), r.u_bus_v[k], r.p_b_kw[k], r.p_u_kw[k],
                            *[r.p_conv_kw[c][k] for c in names], *[v[k] for v in r.port_v.values()]])  # fmt: skip
    figures.device(runs, tmp)
    if rrd:
        write_device_recording(runs, tmp / "recording.rrd")
    lines = [f"{case.title}"]
    for s in data["subcases"]:
        lines.append(f"  {s['name']:>9}: max |u_bus - 600 V| {s['u_bus_max_deviation_pct']:.2f} % "
              f"[<= 5 %], back within 1 % in {s['u_bus_settling_ms']} ms [<= 100 ms]; energy "
              f"residual {s['energy_kwh']['residual']:.1e} kWh" + (f"; {'; '.join(s['log'])}" if s['log'] else ""))  # fmt: skip
    done = ", ".join(r.sub.name for r in runs)
    return _Outcome(lines=lines, partial=partial,
                    where=f"after {len(runs)} of {len(case.subcases)} sub-cases ({done})")  # fmt: skip


def _run_network(sc: Any, raw: dict[str, Any], tmp: Path, args: argparse.Namespace, seed: int,
                 figures: Figures, stop: _Stop, status: _Status) -> _Outcome:  # fmt: skip
    import dataclasses

    from ger_abm.engine import GridModel
    from ger_abm.io.recording import write_recording
    from ger_abm.studies import network_case as nc

    if args.until is not None:
        sc = dataclasses.replace(sc, duration_ms=parse_duration(args.until))
        sc.validate()
    bar = _Progress(args.progress if args.progress is not None else sys.stderr.isatty())

    def tick(now_ms: int, until_ms: int) -> None:
        bar(now_ms, until_ms)
        status(now_ms, until_ms)

    watch = tick if bar.enabled or status.path is not None else None
    workers = None if args.solve_workers == "auto" else int(args.solve_workers)
    res = GridModel(sc, seed=seed, solve_workers=workers).run(progress=watch, should_stop=stop)
    if res.t_ms.size == 0:
        return _Outcome(partial=True, empty=True, where="before the first 3-min interval completed")
    off = None
    compare = bool(raw.get("case", {}).get("compare_without", False))
    if compare and not stop():
        status.phase = "without"
        off = GridModel(nc.without_sharing(sc), seed=seed, solve_workers=workers).run(
            progress=watch, should_stop=stop)
        if off.t_ms.size == 0:
            off = None  # stopped as it started: as if it never had
    nc.write_timeseries_csv(res, tmp / "timeseries.csv")
    nc.write_timeseries_parquet(res, tmp / "timeseries.parquet", case=sc.name, seed=seed)
    np.savez_compressed(tmp / "arrays.npz", **nc.npz_arrays(res))  # type: ignore[arg-type]
    if res.u_bus is not None:
        np.savez_compressed(tmp / "u_bus.npz", **res.u_bus)  # type: ignore[arg-type]
    data = nc.scenario_summary(sc, res, off, seed, compare)
    pf_table = raw.get("power_flow", {})
    if "simbench" in raw and pf_table.get("enabled", True):  # the feeder's check (data extra)
        from ger_abm.io.power_flow import run_check

        data["power_flow"] = run_check(raw, res, tmp, sc.name)
    if compare and off is not None:
        nc.write_timeseries_csv(off, tmp / "timeseries_without.csv")
        nc.write_timeseries_parquet(off, tmp / "timeseries_without.parquet", case=sc.name, seed=seed)
        np.savez_compressed(tmp / "arrays_without.npz", **nc.npz_arrays(off))  # type: ignore[arg-type]
    if args.rrd:
        write_recording(res, tmp / "recording.rrd")
    figures.network(sc, res, off, tmp)
    (tmp / "summary.json").write_text(json.dumps(data, indent=2) + "\n")
    lines = [f"{sc.name}: {res.t_ms.size} intervals of 3 min, {len(res.names)} GERs, seed {seed}; "
             f"{res.events:,} events in {res.wall_s:.2f} s; energy residual "
             f"{data['energy_residual_kwh']:.2e} kWh"]  # fmt: skip
    lines.extend(_fault_lines(res))
    if "u_bus_max_deviation_pct" in data:
        lines.append(f"device model: max |u_bus - rated| {data['u_bus_max_deviation_pct']:.2f} % "
              f"({data['u_bus_worst_ger']} at {data['u_bus_worst_at_ms'] / 1000:g} s) [<= 5 %]; "
              f"{100 * data['u_bus_share_of_seconds_outside_1pct']:.3f} % of GER-seconds "
              "outside 1 %")  # fmt: skip
    if "power_flow" in data and "vm_min_pu" in data["power_flow"]:
        pf = data["power_flow"]
        lines.append(f"power flow at {pf['steps']} steps of 15 min: MV bus voltages "
                     f"{pf['vm_min_pu']:.4f}-{pf['vm_max_pu']:.4f} p.u. (SimBench limits "
                     f"{pf['bus_limits_pu'][0]}-{pf['bus_limits_pu'][1]}; {pf['steps_outside_bus_limits']} "
                     f"steps outside), worst line loading {pf['worst_line_loading_pct']:.1f} % "
                     f"({pf['worst_line']}), {pf['not_converged']} steps not converged")  # fmt: skip
        if "reference" in pf:
            ref = pf["reference"]
            lines.append(f"  without GERs (SimBench's own values): {ref['vm_min_pu']:.4f}-"
                         f"{ref['vm_max_pu']:.4f} p.u., {ref['steps_outside_bus_limits']} steps "
                         f"outside, worst line loading {ref['worst_line_loading_pct']:.1f} %")  # fmt: skip
    if "rms_delta_e_with_kwh" in data:
        lines.append(f"RMS dE_ref with sharing {data['rms_delta_e_with_kwh']:.3f} kWh, without "
              f"{data['rms_delta_e_without_kwh']:.3f} kWh (ratio "
              f"{data['rms_ratio_with_over_without']:.3f})")  # fmt: skip
    failures = data.get("mmpc_failure_count", 0)
    failures -= sum(1 for f in data.get("mmpc_failures", []) if "fault" in f)  # the faults'
    if failures:
        _warn(f"{failures} MMPC solve(s) did not succeed; the GER kept the plan in force "
              "(summary.json: success false, mmpc_failures)")  # fmt: skip
    partial = bool(data["partial"])
    stopped = data.get("stopped_at_ms")
    stop_h = (stopped or 0) / 3.6e6
    if off is not None and off.partial:
        where = (f"at {stop_h:.2f} h simulated in the run without sharing (the run "
                 "with sharing is whole)")  # fmt: skip
    elif compare and off is None and res.partial:
        where = f"at {stop_h:.2f} h simulated, before the run without sharing"
    elif partial:
        where = f"at {stop_h:.2f} h simulated"
    else:
        where = "after the run had finished; the results are whole"
    return _Outcome(lines=lines, partial=partial, stopped_at_ms=stopped, where=where,
                    results=[res])  # fmt: skip


def _fault_lines(res: Any) -> list[str]:
    """The faults' and the invariants' lines of a network run's report."""
    lines = []
    if res.faults:
        began = sum(1 for f in res.faults if f["began"])
        failed = sum(1 for f in res.mmpc_failures if "fault" in f)
        lines.append(f"faults: {began} of {len(res.faults)} began; {failed} MMPC solves failed "
                     "under solver faults (summary.json: faults, events)")  # fmt: skip
    inv = res.invariants or {}
    if inv:
        bad = sum(int(c.get("violations", 0)) for c in inv.values())
        b = inv["buffer_bounds"]
        line = (f"invariants: {bad} violations; ledger within {inv['ledger']['worst_kwh']:.1e} "
                f"kWh; edges at most {100 * inv['edge_rating']['worst_ratio']:.0f} % of their "
                f"capacity; {b['protections']} protection episodes ({b['curtailed_kwh']:.1f} "
                "kWh curtailed)")  # fmt: skip
        if "u_bus_band" in inv:
            line += f"; {inv['u_bus_band']['trips']} trips"
        lines.append(line)
        if bad:
            _warn(f"{bad} invariant violations (summary.json: invariants, events)")
    return lines


# ------------------------------------------------------------------ where a run may write


def _refuse(text: str) -> ConfigError:
    return ConfigError([text])


def _is_ours(folder: Path) -> bool:
    """The folder carries ger-abm's marker (an earlier run wrote it)."""
    try:
        meta = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("tool") == "ger-abm"


def _is_recording(path: Path) -> bool:
    """An existing ``.rrd`` file that is empty or starts as rerun recordings do."""
    if path.suffix != ".rrd":
        return False
    with path.open("rb") as fh:
        head = fh.read(3)
    return head in (b"", b"RRF")


def check_out(out: Path, scenario: Path, force: bool) -> bool:
    """May the run put its folder at ``out``?  True: replace an earlier run's folder there
    (``--force``); False: ``out`` is absent or an empty folder.  Raises ConfigError (one
    line) for a folder the run must not replace."""
    where = f"--out {out}"
    if out.is_symlink():
        raise _refuse(f"{where} is a symbolic link; give the folder itself")
    o = out.resolve()
    cwd = Path.cwd().resolve()
    if o == Path(o.anchor):
        raise _refuse(f"{where} is the root folder; give a folder of its own for the run")
    if o == cwd or o in cwd.parents:
        raise _refuse(f"{where} is the working directory or holds it; give a folder of its own, "
                      "e.g. runs/<name>")  # fmt: skip
    try:
        home = Path.home().resolve()
    except (RuntimeError, KeyError):
        home = None
    if home is not None and (o == home or o in home.parents):
        raise _refuse(f"{where} is the home folder or holds it; give a folder of its own")
    sc = scenario.resolve()
    if o in sc.parents:
        raise _refuse(f"{where} holds the scenario file {scenario}; give a folder of its own")
    if out.exists() and not out.is_dir():
        raise _refuse(f"{where} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise _refuse(f"{where} exists and is not empty; pass --force to replace an "
                          "earlier ger-abm run's folder there")  # fmt: skip
        if not _is_ours(out):
            raise _refuse(f"{where} was not written by ger-abm (it has no {MARKER}); it is "
                          "not replaced, even with --force")  # fmt: skip
        return True
    return False


def check_rrd(rrd: Path, out: Path, force: bool) -> None:
    """May the run write its recording to ``rrd``?  Raises ConfigError (one line) if not."""
    where = f"--rrd {rrd}"
    if rrd.is_dir():
        raise _refuse(f"{where} is a folder; give a file name, e.g. {rrd / 'run.rrd'}")
    r, o = rrd.resolve(), out.resolve()
    if o in r.parents:
        raise _refuse(f"{where} is inside the run's folder {out}, which the run writes whole "
                      f"(it holds {out / 'recording.rrd'} already)")  # fmt: skip
    if rrd.exists() or rrd.is_symlink():
        if not rrd.is_file():
            raise _refuse(f"{where} exists and is not a file")
        if not force and not _is_recording(rrd):
            raise _refuse(f"{where} exists and is not a rerun recording; pass --force to "
                          "replace it")  # fmt: skip


def _write_marker(folder: Path, meta: dict[str, Any]) -> None:
    (folder / MARKER).write_text(json.dumps(meta, indent=2) + "\n")


def _stage_copy(src: Path, dst: Path) -> Path:
    """``src`` as a temporary file beside ``dst``, which the caller renames into place: a
    second link to the same file where both are on one file system (a recording is never
    written again once closed, and a 10,000-GER day's is 2.9 GB), else a copy."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(16):  # a fresh name each time: a link never replaces what is there
        tmp = dst.parent / f".{dst.name}.partial.{secrets.token_hex(6)}"
        try:
            os.link(src, tmp)
            return tmp
        except FileExistsError:
            continue
        except OSError:  # another file system, or one without links: a copy
            break
    fd, name = tempfile.mkstemp(prefix=f".{dst.name}.partial.", dir=dst.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        shutil.copyfile(src, tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def _move_into_place(tmp: Path, out: Path, replace: bool) -> None:
    """Rename the finished folder to ``out``; with ``replace``, the earlier run's folder is
    renamed aside first and removed only once the new one is in place."""
    if not replace:
        if out.is_dir():
            out.rmdir()  # empty (checked); fails, as it should, if something came meanwhile
        os.rename(tmp, out)
        return
    old = out.with_name(f".{out.name}.old.{os.getpid()}.{tmp.name.rsplit('.', 1)[-1]}")
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        os.rename(old, out)
        raise
    try:
        shutil.rmtree(old)
    except OSError as exc:
        _warn(f"the replaced folder was left at {old}: {exc.strerror or exc}")


def _viewers(args: argparse.Namespace, stop: _Stop) -> list[tuple[str, str]]:
    """Reach the viewers of --spawn and --connect, each within a time-out: (flag, URL) of
    those that answer; a warning line for each that does not."""
    from ger_abm.io.recording import ViewerUnavailable, reach_viewer, spawn_viewer

    found = []
    if args.spawn:
        try:
            found.append(("--spawn", spawn_viewer(give_up=stop)))
        except ViewerUnavailable as exc:
            _warn(f"--spawn: {exc}; running on without the live viewer (open the files later)")
    if args.connect:
        try:
            found.append(("--connect", reach_viewer(args.connect)))
        except ViewerUnavailable as exc:
            _warn(f"--connect {args.connect}: {exc}; running on without the live stream "
                  "(the files are still written)")  # fmt: skip
    return found


def _stream(viewers: list[tuple[str, str]], results: list[Any]) -> None:
    from ger_abm.io.recording import ViewerUnavailable, stream_recording

    for flag, url in viewers:
        for res in results:
            try:
                stream_recording(res, url)
            except ViewerUnavailable as exc:
                _warn(f"{flag} {url}: {exc}; the files are written")
                break


def _meta(args: argparse.Namespace, sc: Any, kind: str, seed: int) -> dict[str, Any]:
    from ger_abm import __version__

    return {
        "tool": "ger-abm",
        "version": __version__,
        "command": ["ger-abm", *args.argv],
        "scenario": str(Path(args.scenario).resolve()),
        "case": getattr(sc, "name", ""),
        "kind": kind,
        "seed": seed,
        "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def cmd_run(args: argparse.Namespace) -> int:
    args.scenario = resolve_scenario(args.scenario)
    raw = read_toml(args.scenario)
    kind, sc = load_scenario(args.scenario)
    if args.until is not None:
        until = parse_duration(args.until)  # bad input before any work
        if kind == "network" and until > sc.duration_ms and until % 180_000 == 0:
            # profiles from files must cover the longer run too: read it again with it
            from ger_abm.io.network_toml import network_from_dict

            longer = {**raw, "run": {**raw.get("run", {}), "duration_min": until // 60_000}}
            try:
                network_from_dict(longer, args.scenario)
            except ConfigError as exc:
                raise ConfigError([f"--until = {args.until!r}: {exc}"]) from None
    seed = getattr(sc, "seed", 0) if args.seed is None else args.seed
    if seed < 0:
        raise ConfigError([f"--seed = {seed} must be >= 0"])
    out = Path(args.out or f"runs/{sc.name}")
    if kind == "device" and (args.until or args.spawn or args.connect):
        raise ConfigError(
            ["--until/--spawn/--connect are for network scenarios; a device case runs its "
             "sub-cases whole and writes its recording with --rrd"]
        )  # fmt: skip
    if kind == "mmpc" and (args.rrd or args.spawn or args.connect):
        raise ConfigError(["--rrd/--spawn/--connect: an MMPC case has no time series to record"])
    replace = check_out(out, Path(args.scenario), args.force)
    rrd = Path(args.rrd) if args.rrd else None
    if rrd is not None:
        check_rrd(rrd, out, args.force)
    status = _Status(Path(args.status) if args.status else None)
    if status.path is not None and status.path.is_dir():
        raise ConfigError([f"--status {status.path} is a folder; give a file name"])
    if kind == "network":
        from ger_abm.io.recording import parse_viewer_url
        from ger_abm.studies.network_case import csv_columns

        try:
            csv_columns(tuple(g.name for g in sc.gers), tuple((e.a, e.b) for e in sc.edges))
        except ValueError as exc:
            raise ConfigError([str(exc)], args.scenario) from None
        if args.connect:
            try:
                parse_viewer_url(args.connect)
            except ValueError as exc:
                raise ConfigError([f"--connect = {exc}"]) from None
    stop = _Stop()
    meta = _meta(args, sc, kind, seed)
    figures: Figures = args.figures
    with stop.installed():
        viewers = _viewers(args, stop) if kind == "network" else []
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial.", dir=out.parent))
        staged: Path | None = None
        try:
            tmp.chmod(0o777 & ~current_umask())  # mkdtemp's 0700 is for while it is being built
            _write_marker(tmp, {**meta, "partial": None})
            if kind == "mmpc":
                outcome = _run_mmpc(sc, tmp, seed, figures, stop)
            elif kind == "device":
                outcome = _run_device(sc, tmp, figures, rrd is not None, stop)
            else:
                outcome = _run_network(sc, raw, tmp, args, seed, figures, stop, status)
            if outcome.empty:
                shutil.rmtree(tmp)
                print(f"interrupted by {stop.name} {outcome.where}: nothing written",
                      file=sys.stderr)  # fmt: skip
                return SIGNAL_EXIT.get(stop.signum or 2, 130)
            _write_marker(tmp, {
                **meta, "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "partial": outcome.partial,
                **({"stopped_at_ms": outcome.stopped_at_ms} if outcome.partial and outcome.stopped_at_ms is not None else {}),
            })  # fmt: skip
            if rrd is not None:
                staged = _stage_copy(tmp / "recording.rrd", rrd)
            if check_out(out, Path(args.scenario), args.force) != replace:
                raise _refuse(f"--out {out} changed during the run; not replacing it")
            _move_into_place(tmp, out, replace)
            if staged is not None:
                os.replace(staged, rrd)  # type: ignore[arg-type]
                staged = None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if staged is not None:
                staged.unlink(missing_ok=True)
            raise
        if stop():
            also = f" and {rrd}" if rrd is not None else ""
            state = "partial" if outcome.partial else "whole"
            print(f"interrupted by {stop.name} {outcome.where}: wrote the {state} results to "
                  f"{out}/{also}", file=sys.stderr)  # fmt: skip
            return SIGNAL_EXIT.get(stop.signum or 2, 130)
        _stream(viewers, outcome.results)
    for line in outcome.lines:
        print(line)
    if rrd is not None:
        print(f"recording: {rrd} (open with: rerun {rrd})")
    print(f"wrote {out}/")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``ger-abm sweep STUDY``: every (point, seed) of a study on Dask; see ger_abm.sweep."""
    from ger_abm.sweep import load_study
    from ger_abm.sweep.runner import run_sweep
    from ger_abm.sweep.store import LOCK, SweepDir, aggregate, markdown, non_numeric, write_summary

    study = load_study(args.study)
    if args.workers is not None and args.workers < 1:
        raise ConfigError([f"--workers = {args.workers} must be >= 1"])
    if args.scheduler is not None and not re.fullmatch(r"(tcp|tls|inproc|ucx)://\S+", args.scheduler):
        raise ConfigError([f"--scheduler = {args.scheduler!r} must be a Dask scheduler address, "
                           "e.g. tcp://127.0.0.1:8786"])  # fmt: skip
    sdir = SweepDir(Path(args.out or f"sweeps/{study.name}"))
    figures: Figures = args.figures
    if args.summary:
        meta = sdir.meta()
        if meta is None:
            raise ConfigError([f"--out {sdir.root} holds no sweep (no .ger-abm-sweep)"])
        if meta.get("fingerprint") != study.fingerprint():
            raise ConfigError([f"--out {sdir.root} holds a sweep of another study or grid "
                               f"({meta.get('study')!r})"])  # fmt: skip
        table = sdir.read_table()
        print(markdown(study, aggregate(study, table)), end="")
        _sweep_status_lines(study, sdir, table.num_rows)
        return 0
    if (sdir.root / LOCK).exists():
        sdir.lock()  # refused while another sweep holds the folder
        sdir.unlock()
    sdir.prepare(study, resume=args.resume, force=args.force)
    sdir.lock()
    stop = _Stop()
    progress = args.progress if args.progress is not None else sys.stderr.isatty()
    try:
        with stop.installed():
            report = run_sweep(study, sdir, scheduler=args.scheduler, n_workers=args.workers,
                               progress=progress, should_stop=stop)  # fmt: skip
            table = sdir.write_results()
            agg = aggregate(study, table)
            write_summary(sdir, study, agg)
            figures.sweep(study, agg, sdir.root)
    except _Abort as exc:
        print(f"interrupted again by {signal.Signals(exc.signum).name}: stopped at once; "
              f"{len(sdir.finished())} finished rows kept in {sdir.tasks}/; ger-abm sweep "
              f"{args.study} --out {sdir.root} --resume runs the rest", file=sys.stderr)  # fmt: skip
        return SIGNAL_EXIT.get(exc.signum, 130)
    finally:
        sdir.unlock()
    print(markdown(study, agg), end="")
    for m in non_numeric(table, study.metrics):
        _warn(f"study.metrics: {m!r} has no number in any row; its mean is '-'")
    missing = [m for m in study.metrics if m not in table.column_names]
    if missing and table.num_rows:
        import difflib

        for m in missing:
            near = difflib.get_close_matches(m, table.column_names, n=3)
            _warn(f"study.metrics: {m!r} is in no task's summary"
                  + (f" (did you mean {', '.join(near)}?)" if near else ""))  # fmt: skip
    where = (f" on {report.workers} workers ({report.scheduler})" if report.scheduler
             else " (nothing left to run)")  # fmt: skip
    print(f"{len(report.done)} tasks run, {len(report.skipped)} finished before, "
          f"{len(report.failed)} failed, in {report.wall_s:.1f} s{where}")  # fmt: skip
    for key, err in report.failed:
        print(f"failed: {key}: {err}", file=sys.stderr)
    print(f"wrote {sdir.root}/ (results.parquet, summary.md, tasks/, points/)")
    if report.stopped:
        print(f"interrupted by {stop.name}: {len(report.done)} tasks written; "
              f"ger-abm sweep {args.study} --out {sdir.root} --resume runs the rest",
              file=sys.stderr)  # fmt: skip
        return SIGNAL_EXIT.get(stop.signum or 2, 130)
    return 1 if report.failed else 0


def _sweep_status_lines(study: Any, sdir: Any, rows: int) -> None:
    total = len(study.points) * len(study.seeds)
    failed = sdir.failures()
    print(f"{rows} of {total} tasks finished, {len(failed)} failed ({sdir.root})")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ger-abm", description="Grid energy router simulator")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario")
    run.add_argument("scenario")
    run.add_argument("--out", help="output folder (default runs/<name>); absent or empty, "
                     "or with --force an earlier run's folder")  # fmt: skip
    run.add_argument("--force", action="store_true",
                     help="replace an earlier ger-abm run's folder at --out (one with "
                     f"{MARKER}), and an --rrd file that is not a recording")  # fmt: skip
    run.add_argument("--rrd", help="also write a rerun recording to this file")
    run.add_argument("--seed", type=int, help="the run's seed (default: the scenario's)")
    run.add_argument("--until", help="simulated duration, e.g. 90min, 5h, 1d")
    run.add_argument("--spawn", action="store_true",
                     help="stream to a new rerun viewer (skipped, with a warning, if none "
                     "starts within 8 s)")  # fmt: skip
    run.add_argument("--connect", help="stream to a running rerun viewer (gRPC URL, e.g. "
                     "rerun+http://127.0.0.1:9876/proxy; skipped, with a warning, if it "
                     "does not answer within 3 s)")  # fmt: skip
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar in simulated time (default: when stderr is a TTY)")  # fmt: skip
    run.add_argument("--status", metavar="FILE",
                     help="rewrite FILE with the simulated time reached (JSON) every 15 "
                     "simulated minutes, for scripts that watch a run")  # fmt: skip
    run.add_argument("--solve-workers", choices=("auto", "0", "1"), default="auto",
                     help="a second process solving the MMPC ahead of the agents (the same "
                     "results, bit for bit); auto: from 100 GERs on, with two CPUs")  # fmt: skip
    run.set_defaults(func=cmd_run)
    lst = sub.add_parser("list", help="list the shipped scenarios")
    lst.set_defaults(func=cmd_list)
    val = sub.add_parser("validate", help="check a scenario file without running it")
    val.add_argument("scenario")
    val.set_defaults(func=cmd_validate)
    sw = sub.add_parser("sweep", help="run a study: a grid of scenarios over seeds, on Dask")
    sw.add_argument("study", help="a study file (see ger_abm/sweep/study.py)")
    sw.add_argument("--out", help="the sweep's folder (default sweeps/<study name>)")
    sw.add_argument("--resume", action="store_true",
                    help="continue the sweep in --out: skip the tasks it finished")  # fmt: skip
    sw.add_argument("--force", action="store_true",
                    help="replace an earlier sweep's folder at --out")  # fmt: skip
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="an existing Dask scheduler (tcp://host:8786) instead of a "
                    "LocalCluster on this machine")  # fmt: skip
    sw.add_argument("--workers", type=int,
                    help="the LocalCluster's worker processes (default: the machine's cores)")
    sw.add_argument("--summary", action="store_true",
                    help="print the table over seeds of the sweep in --out; run nothing")  # fmt: skip
    sw.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="progress bar over tasks (default: when stderr is a TTY)")  # fmt: skip
    sw.set_defaults(func=cmd_sweep)
    return ap


def main(argv: Sequence[str] | None = None, figures: Figures | None = None) -> int:
    """Run the command line; ``figures`` draws each run's figures (none by default)."""
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    args.figures = figures if figures is not None else NoFigures()
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"error: {exc}".replace("\n", " "), file=sys.stderr)
        return 2
    except GerAbmError as exc:
        print(f"error: {exc}".replace("\n", " "), file=sys.stderr)
        return 1
    except OSError as exc:
        what = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {what}{exc.strerror or exc}; nothing written", file=sys.stderr)
        return 1
    except _Abort as exc:
        print(f"interrupted again by {signal.Signals(exc.signum).name}: stopped at once; "
              "nothing written", file=sys.stderr)  # fmt: skip
        return SIGNAL_EXIT.get(exc.signum, 130)
    except KeyboardInterrupt:
        print("interrupted before the run started: nothing written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
