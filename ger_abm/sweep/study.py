"""A study file: a base scenario, a grid of parameters, seeds, metrics and figures.

    [study]
    name = "latency"                       # default: the file's stem
    title = "One-way latency against the benefit of sharing"
    base = "case_4_2"                      # a scenario file (relative to this one) or a
                                           # shipped scenario's name
    seeds = 10                             # seeds 0..9, or a list: [3, 7, 11]
    combine = "cross"                      # "cross": every combination of the grid's
                                           # values; "zip": the lists side by side
    metrics = ["rms_delta_e_with_kwh", "network.fcs_exchanges.complete_share"]
                                           # dotted paths into the run's summary.json

    [set]                                  # the same for every point (optional)
    "run.duration_min" = 60

    [grid]                                 # parameters by their dotted path in the scenario
    "edge_defaults.latency_ms" = [0, 10, 100, 1000]

    [[figure]]
    x = "edge_defaults.latency_ms"         # a grid parameter
    y = ["rms_delta_e_with_kwh"]           # metrics, a line each (mean and 95 % band)
    reference = "rms_delta_e_without_kwh"  # optional: a metric drawn dashed, as the baseline
    log_x = "auto"                         # true, false or "auto" (when x spans >= 2 decades)
    title = "..."

A dotted path names a scenario field as its file does: ``table.key``, ``table.sub.key``, a
GER of ``[[ger]]`` by its name or index (``ger[DER4].clock_offset_ms``, ``ger[3]...``), an
``[[edge]]`` by its index (``edge[2].link.loss``).  Missing tables are created; a missing
``[[ger]]`` or ``[[edge]]`` entry is an error.

Every point's scenario is built and validated before the first run starts; a problem is
reported in the study's own terms: ``grid."edge_defaults.loss"[2] = 1.5 (point 2):
edge_defaults.loss = 1.5 must be in [0, 1]``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ger_abm.errors import ConfigError, Problem, Problems
from ger_abm.io.network_toml import read_toml
from ger_abm.io.scenarios import resolve_scenario, scenario_from_dict

_STUDY_KEYS = {"name", "title", "base", "seeds", "combine", "metrics", "description"}
_FIGURE_KEYS = {"x", "y", "reference", "log_x", "title", "file", "y_label"}
_TOP_KEYS = {"study", "set", "grid", "figure"}
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[([^\]]+)\])?$")
#: The most tasks a study may have (points x seeds).
MAX_TASKS = 100_000


@dataclass(frozen=True)
class FigureSpec:
    """One figure of a study: metrics against a grid parameter."""

    x: str
    y: tuple[str, ...]
    reference: str | None = None
    log_x: bool | str = "auto"
    title: str = ""
    file: str = ""
    y_label: str = ""


@dataclass(frozen=True)
class Point:
    """One point of the grid: its index, its parameter values, its scenario's tables."""

    index: int
    params: dict[str, Any]
    raw: dict[str, Any]
    kind: str

    @property
    def label(self) -> str:
        return f"p{self.index:03d}"


@dataclass(frozen=True)
class Task:
    """One run: a point and a seed."""

    point: int
    seed: int

    @property
    def key(self) -> str:
        return f"p{self.point:03d}-s{self.seed:04d}"


@dataclass
class Study:
    """A validated study (see the module's docstring)."""

    name: str
    title: str
    source: Path
    base: Path
    seeds: tuple[int, ...]
    combine: str
    metrics: tuple[str, ...]
    grid: dict[str, list[Any]]
    fixed: dict[str, Any]
    figures: tuple[FigureSpec, ...]
    points: list[Point] = field(default_factory=list)
    kind: str = "network"

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(self.grid)

    def tasks(self) -> list[Task]:
        """Every (point, seed), point by point."""
        return [Task(p.index, s) for p in self.points for s in self.seeds]

    def fingerprint(self) -> str:
        """A hash of what the tasks compute (the points' scenarios and the seeds): a
        ``--resume`` continues only a sweep with the same one."""
        blob = json.dumps(
            {"points": [p.raw for p in self.points], "seeds": list(self.seeds)},
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def parse_path(path: str) -> list[tuple[str, str | None]]:
    """``"ger[DER4].clock_offset_ms"`` -> ``[("ger", "DER4"), ("clock_offset_ms", None)]``.
    Raises ValueError with the reason."""
    if not isinstance(path, str) or not path:
        raise ValueError("must be a dotted path such as edge_defaults.latency_ms")
    out = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise ValueError(f"has a part {seg!r} that is not a name or name[index]")
        out.append((m.group(1), m.group(2)))
    return out


def set_path(raw: dict[str, Any], path: str, value: Any) -> None:
    """Set ``path`` (see :func:`parse_path`) in the scenario tables ``raw``, in place."""
    parts = parse_path(path)
    node: Any = raw
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is None:
            if last:
                node[name] = copy.deepcopy(value)
                return
            nxt = node.get(name)
            if nxt is None:
                nxt = node[name] = {}
            if not isinstance(nxt, dict):
                raise ValueError(f"{name} is {type(nxt).__name__}, not a table")
            node = nxt
            continue
        entries = node.get(name)
        if not isinstance(entries, list):
            raise ValueError(f"the scenario has no [[{name}]] entries")
        entry = _entry(entries, name, index)
        if last:
            raise ValueError(f"names a whole [[{name}]] entry; name one of its fields")
        node = entry


def _entry(entries: list[Any], name: str, index: str) -> dict[str, Any]:
    if re.fullmatch(r"[0-9]+", index):
        k = int(index)
        if k >= len(entries):
            raise ValueError(f"{name}[{k}]: the scenario has {len(entries)} [[{name}]] entries")
        entry = entries[k]
    else:
        found = [e for e in entries if isinstance(e, dict) and e.get("name") == index]
        if not found:
            raise ValueError(f"no [[{name}]] entry is named {index!r}")
        entry = found[0]
    if not isinstance(entry, dict):
        raise ValueError(f"{name}[{index}] is not a table")
    return entry


def get_path(data: dict[str, Any], path: str) -> Any:
    """The value at a dotted path of a (flat or nested) summary, or None."""
    if path in data:
        return data[path]
    node: Any = data
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def load_study(path: str | Path) -> Study:
    """Read and validate a study file and every point's scenario; a ConfigError (one line,
    the study's own field names) otherwise."""
    path = Path(path)
    raw = read_toml(path)
    src = str(path)
    p = Problems(src)
    for key in raw:
        if key not in _TOP_KEYS:
            p.add(key, raw[key], f"is not a table of a study (one of {sorted(_TOP_KEYS)})")
    st = raw.get("study")
    if not isinstance(st, dict):
        raise ConfigError([Problem("study", st, "must be a table ([study]) with base and seeds")],
                          src)  # fmt: skip
    for key in st:
        if key not in _STUDY_KEYS:
            p.add(f"study.{key}", st[key], f"is not a field of [study] ({sorted(_STUDY_KEYS)})")
    name = st.get("name", path.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        p.add("study.name", name, "must be a name of letters, digits, '_', '-' or '.'")
    title = st.get("title", "")
    if not isinstance(title, str):
        p.add("study.title", title, "must be a string")
        title = ""
    base_name = st.get("base")
    base: Path | None = None
    if not isinstance(base_name, str) or not base_name:
        p.add("study.base", base_name, "must name a scenario file or a shipped scenario")
    else:
        rel = (path.parent / base_name) if not Path(base_name).is_absolute() else Path(base_name)
        base = rel if rel.is_file() else Path(resolve_scenario(base_name))
        if not base.is_file():
            p.add("study.base", base_name, f"is neither a file beside {path.name} nor a "
                  "shipped scenario (ger-abm list)")  # fmt: skip
            base = None
    seeds_v = st.get("seeds", 1)
    seeds: tuple[int, ...] = ()
    if isinstance(seeds_v, int) and not isinstance(seeds_v, bool) and 1 <= seeds_v <= MAX_TASKS:
        seeds = tuple(range(seeds_v))
    elif (isinstance(seeds_v, list) and seeds_v
          and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds_v)
          and len(set(seeds_v)) == len(seeds_v)):  # fmt: skip
        seeds = tuple(seeds_v)
    else:
        p.add("study.seeds", seeds_v, f"must be a count in [1, {MAX_TASKS:,}] or a list of "
              "distinct seeds >= 0")  # fmt: skip
    combine = st.get("combine", "cross")
    if combine not in ("cross", "zip"):
        p.add("study.combine", combine, "must be 'cross' or 'zip'")
    metrics_v = st.get("metrics", [])
    if not (isinstance(metrics_v, list) and all(isinstance(m, str) and m for m in metrics_v)):
        p.add("study.metrics", metrics_v, "must be a list of dotted paths into summary.json")
        metrics_v = []
    grid_v = raw.get("grid", {})
    grid: dict[str, list[Any]] = {}
    if not isinstance(grid_v, dict) or not grid_v:
        p.add("grid", grid_v, "must be a table of at least one parameter: \"path\" = [values]")
    else:
        for key, values in grid_v.items():
            where = f'grid."{key}"'
            try:
                parse_path(key)
            except ValueError as exc:
                p.add(where, key, str(exc))
                continue
            if not isinstance(values, list) or not values:
                p.add(where, values, "must be a non-empty list of values")
                continue
            grid[key] = values
    fixed_v = raw.get("set", {})
    fixed: dict[str, Any] = {}
    if not isinstance(fixed_v, dict):
        p.add("set", fixed_v, "must be a table: \"path\" = value")
    else:
        for key, value in fixed_v.items():
            try:
                parse_path(key)
            except ValueError as exc:
                p.add(f'set."{key}"', key, str(exc))
                continue
            if key in grid:
                p.add(f'set."{key}"', value, "is also in [grid]; give it in one of them")
            fixed[key] = value
    if combine == "zip" and len({len(v) for v in grid.values()}) > 1:
        lengths = {k: len(v) for k, v in grid.items()}
        p.add("grid", lengths, "with study.combine = 'zip' every list must have the same length")
    figures = _figures(p, raw.get("figure", []), grid, metrics_v)
    if grid and seeds and not p.items:
        n_points = (len(next(iter(grid.values()))) if combine == "zip"
                    else math.prod(len(v) for v in grid.values()))  # fmt: skip
        if n_points * len(seeds) > MAX_TASKS:
            p.add("grid", f"{n_points:,} points x {len(seeds)} seeds",
                  f"is more than {MAX_TASKS:,} tasks")
    p.raise_if_any()
    assert base is not None
    study = Study(name=name, title=title, source=path.resolve(), base=base.resolve(),
                  seeds=seeds, combine=combine, metrics=tuple(metrics_v), grid=grid,
                  fixed=fixed, figures=figures)  # fmt: skip
    _build_points(study, p)
    if study.kind == "device" and len(seeds) > 1:
        p.add("study.seeds", seeds_v, "must be 1 for a device case (it draws nothing random: "
              "every seed would run the same task)")  # fmt: skip
    p.raise_if_any()
    return study


def _figures(p: Problems, value: Any, grid: dict[str, list[Any]],
             metrics: list[str]) -> tuple[FigureSpec, ...]:  # fmt: skip
    if not isinstance(value, list):
        p.add("figure", value, "must be an array of tables ([[figure]])")
        return ()
    out: list[FigureSpec] = []
    for i, f in enumerate(value):
        where = f"figure[{i}]"
        if not isinstance(f, dict):
            p.add(where, f, "must be a table")
            continue
        for key in f:
            if key not in _FIGURE_KEYS:
                p.add(f"{where}.{key}", f[key], f"is not a field of [[figure]] ({sorted(_FIGURE_KEYS)})")
        x = f.get("x")
        if not isinstance(x, str) or x not in grid:
            p.add(f"{where}.x", x, f"must be one of the grid's parameters {sorted(grid)}")
        elif not all(_is_number(v) or isinstance(v, bool) for v in grid[x]):
            p.add(f"{where}.x", x, "must be a parameter whose values are numbers (the "
                  "others make a line each)")  # fmt: skip
        y = f.get("y")
        ys = [y] if isinstance(y, str) else y
        if not (isinstance(ys, list) and ys and all(isinstance(m, str) and m for m in ys)):
            p.add(f"{where}.y", y, "must be a metric or a list of metrics")
            ys = []
        ref = f.get("reference")
        if ref is not None and not (isinstance(ref, str) and ref):
            p.add(f"{where}.reference", ref, "must be a metric")
        if metrics:
            for m in ys:
                if m not in metrics:
                    p.add(f"{where}.y", m, "must be one of study.metrics")
            if isinstance(ref, str) and ref not in metrics:
                p.add(f"{where}.reference", ref, "must be one of study.metrics")
        log_x = f.get("log_x", "auto")
        if log_x not in (True, False, "auto"):
            p.add(f"{where}.log_x", log_x, "must be true, false or 'auto'")
        elif log_x is True and isinstance(x, str) and x in grid and any(
            _is_number(v) and v < 0 for v in grid[x]
        ):
            p.add(f"{where}.log_x", log_x, f"cannot be true: {x} has negative values")
        for key in ("title", "file", "y_label"):
            if not isinstance(f.get(key, ""), str):
                p.add(f"{where}.{key}", f.get(key), "must be a string")
        file = f.get("file", "")
        if isinstance(file, str) and file and not re.fullmatch(r"[A-Za-z0-9_.-]+\.(png|svg|pdf)", file):
            p.add(f"{where}.file", file, "must be a file name ending .png, .svg or .pdf")
        name = str(file or f"figure_{i}.png")
        if name in [o.file for o in out]:
            p.add(f"{where}.file", name, "is another figure's file too")
        out.append(FigureSpec(x=str(x), y=tuple(str(m) for m in ys),
                              reference=ref if isinstance(ref, str) else None,
                              log_x=log_x if log_x in (True, False, "auto") else "auto",
                              title=str(f.get("title", "")), file=str(file or f"figure_{i}.png"),
                              y_label=str(f.get("y_label", ""))))  # fmt: skip
    return tuple(out)


def combinations(grid: dict[str, list[Any]], combine: str) -> list[dict[str, Any]]:
    """The grid's points as {path: value}, the first parameter varying slowest."""
    keys = list(grid)
    if combine == "zip":
        return [dict(zip(keys, vals, strict=True)) for vals in zip(*grid.values(), strict=True)]
    return [dict(zip(keys, vals, strict=True)) for vals in itertools.product(*grid.values())]


def canonical(path: str, raw: dict[str, Any]) -> tuple[str | int, ...]:
    """A dotted path as the field it names in ``raw``: ``ger[DER2].x`` and ``ger[1].x``
    are both ``("ger", 1, "x")`` when DER2 is the second GER."""
    out: list[str | int] = []
    node: Any = raw
    for name, index in parse_path(path):
        out.append(name)
        nxt = node.get(name) if isinstance(node, dict) else None
        if index is None:
            node = nxt
            continue
        k: str | int = index
        if isinstance(nxt, list):
            if index.isdigit():
                k = int(index)
            else:
                k = next((i for i, e in enumerate(nxt)
                          if isinstance(e, dict) and e.get("name") == index), index)  # fmt: skip
        out.append(k)
        node = nxt[k] if isinstance(nxt, list) and isinstance(k, int) and k < len(nxt) else None
    return tuple(out)


def _overlaps(a: tuple[str | int, ...], b: tuple[str | int, ...]) -> bool:
    n = min(len(a), len(b))
    return a[:n] == b[:n]


def _check_paths(study: Study, base_raw: dict[str, Any], p: Problems) -> dict[str, tuple[str | int, ...]]:
    """Each grid and set key's field.  Keys are applied in order, [set] first: a key may
    set a field inside a table an earlier key gave (``[set] edge_defaults = {...}``, then
    ``[grid] "edge_defaults.link"``), but one that names the same field as an earlier key,
    or a table holding it, is refused (it would silently replace that value); so is
    ``case.extends`` (a point's file is written whole)."""
    keys = [(f'set."{k}"', k) for k in study.fixed] + [(f'grid."{k}"', k) for k in study.grid]
    canon: dict[str, tuple[str | int, ...]] = {}
    for where, key in keys:
        c = canonical(key, base_raw)
        if c[:2] == ("case", "extends") or c == ("case",):
            p.add(where, key, "cannot be set by a study (each point's file is written whole)")
        for other_where, other in keys:
            if other == key:
                break
            o = canon[other]
            if len(c) <= len(o) and o[: len(c)] == c:  # it would replace the earlier value
                p.add(where, key, f"names the same field as {other_where}, or a table that "
                      "holds it, which it would replace; give it once (a later key may set "
                      "a field inside an earlier table)")  # fmt: skip
        canon[key] = c
    return canon


def _build_points(study: Study, p: Problems) -> None:
    """Every point's scenario tables, built and validated; problems in the study's terms."""
    base_raw = read_toml(study.base)
    base_src = str(study.base)
    canon = _check_paths(study, base_raw, p)
    if p.items:
        return
    for key, value in study.fixed.items():
        try:
            set_path(base_raw, key, value)
        except ValueError as exc:
            p.add(f'set."{key}"', value, str(exc))
    if p.items:
        return
    for i, params in enumerate(combinations(study.grid, study.combine)):
        raw = copy.deepcopy(base_raw)
        bad = False
        for key, value in params.items():
            try:
                set_path(raw, key, value)
            except ValueError as exc:
                p.add(f'grid."{key}"', value, str(exc))
                bad = True
        if bad:
            continue
        try:
            kind, _ = scenario_from_dict(raw, base_src)
        except ConfigError as exc:
            for rec in exc.records:
                where = _which_parameter(rec.field, raw, canon, study)
                if where.startswith("grid."):
                    key = where.split('"')[1]
                    head = f"{where}{_position(study.grid[key], params[key])} = {_show(params[key])}"
                elif where:
                    head = f"{where} = {_show(study.fixed[where.split(chr(34))[1]])}"
                else:
                    head = f"study.base = {study.base.name}"
                p.extend([Problem.text(f"{head} (point {i}): {rec.line()}")])
            continue
        study.points.append(Point(i, params, raw, kind))
    kinds = {pt.kind for pt in study.points}
    if kinds:
        study.kind = kinds.pop()


def _show(value: Any) -> str:
    return json.dumps(value, default=str)


def _which_parameter(fieldname: str, raw: dict[str, Any],
                     canon: dict[str, tuple[str | int, ...]], study: Study) -> str:  # fmt: skip
    """The grid or set key whose field a scenario problem's field falls under (the
    longest), or ""."""
    try:
        f = canonical(fieldname.split(" ", 1)[0], raw)
    except ValueError:
        return ""
    best, best_len = "", -1
    for key, c in canon.items():
        if _overlaps(f, c) and len(c) > best_len:
            where = "grid" if key in study.grid else "set"
            best, best_len = f'{where}."{key}"', len(c)
    return best


def _position(values: list[Any], value: Any) -> str:
    """``[i]``: where ``value`` is in a grid parameter's list."""
    for i, v in enumerate(values):
        if v == value and type(v) is type(value):
            return f"[{i}]"
    return ""
