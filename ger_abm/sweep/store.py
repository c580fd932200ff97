"""A sweep's folder: the study, every point's scenario, one Parquet file per finished task.

    DIR/.ger-abm-sweep        the sweep's metadata (JSON): tool, version, study, fingerprint
    DIR/study.toml            the study file, as given
    DIR/points/p000.toml      each point's whole scenario (``ger-abm run`` runs it as is)
    DIR/tasks/p000-s0000.parquet   one row per finished task, written as it finishes
    DIR/failed/p000-s0000.json     a task that failed: its error (removed if a rerun succeeds)
    DIR/results.parquet       every row in one file, (point, seed) order (at the end)
    DIR/summary.md, summary.csv    the table over seeds: mean and 95 % confidence interval
    DIR/<figure>.png          the study's figures

A task's file is written to a temporary name and renamed, so a file that exists is whole;
``--resume`` skips the tasks whose file exists.  The dataset reads in one line:
``pandas.read_parquet(DIR / "results.parquet")``, or :func:`read_rows` while it runs.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm.errors import ConfigError
from ger_abm.sweep.study import Study, Task, get_path

MARKER = ".ger-abm-sweep"
LOCK = ".ger-abm-sweep.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _atomic_write(path: Path, write: Any) -> None:
    """``write(tmp_path)``, then rename onto ``path``."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp's 0600 is for while it is written
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def current_umask() -> int:
    """The process's umask (read by setting it and setting it back): the permissions a
    file written under a temporary name gets once renamed, as ``open`` would give it."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _param_value(v: Any) -> Any:
    """A grid value as a column value: scalars as they are, tables and lists as JSON."""
    return json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else v


def _column_value(study: Study, key: str, v: Any) -> Any:
    """A parameter's value in its column: a float where its grid list holds any float (so
    that the column has one type in every task's file)."""
    values = study.grid.get(key, [])
    if (isinstance(v, int) and not isinstance(v, bool)
            and any(isinstance(x, float) for x in values)):  # fmt: skip
        return float(v)
    return _param_value(v)


class SweepDir:
    """The folder of one sweep (see the module's docstring)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.tasks = self.root / "tasks"
        self.failed = self.root / "failed"
        self.points = self.root / "points"

    # ------------------------------------------------------------------ setting up

    def meta(self) -> dict[str, Any] | None:
        try:
            data = json.loads((self.root / MARKER).read_text())
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) and data.get("tool") == "ger-abm" else None

    def prepare(self, study: Study, resume: bool, force: bool) -> None:
        """Make the folder ready: new (absent or empty), resumed (a sweep of the same
        study), or replaced (``force``: an earlier sweep's folder, moved aside and removed
        once the new one is set up).  A one-line ConfigError for anything else; nothing of
        the user's is deleted."""
        from ger_abm import __version__

        where = f"--out {self.root}"
        if self.root.is_symlink():
            raise ConfigError([f"{where} is a symbolic link; give the folder itself"])
        if self.root.exists() and not self.root.is_dir():
            raise ConfigError([f"{where} is a file, not a folder"])
        o, cwd = self.root.resolve(), Path.cwd().resolve()
        if o == cwd or o in cwd.parents or o == Path(o.anchor):
            raise ConfigError([f"{where} is the working directory or holds it; give a folder "
                               "of its own, e.g. sweeps/<study>"])  # fmt: skip
        if o == study.source.parent or o in study.source.parents:
            raise ConfigError([f"{where} holds the study file; give a folder of its own"])
        meta = self.meta()
        nonempty = self.root.is_dir() and any(self.root.iterdir())
        aside: Path | None = None
        if resume:
            if meta is None:
                raise ConfigError([f"{where} holds no sweep to resume (no {MARKER})"])
            if meta.get("version") != __version__:
                raise ConfigError([f"{where} holds a sweep of ger-abm {meta.get('version')}, "
                                   f"this is {__version__}: its rows would mix two versions; "
                                   "--force starts it again"])  # fmt: skip
            if meta.get("fingerprint") != study.fingerprint():
                raise ConfigError([f"{where} holds a sweep of another study or grid "
                                   f"({meta.get('study')!r}, fingerprint "
                                   f"{meta.get('fingerprint')}); --resume continues only the "
                                   "same one"])  # fmt: skip
        elif nonempty:
            if meta is None:
                raise ConfigError([f"{where} exists, is not empty and was not written by "
                                   f"ger-abm (no {MARKER}); it is not replaced"])  # fmt: skip
            if not force:
                raise ConfigError([f"{where} holds an earlier sweep; pass --resume to finish "
                                   "it or --force to replace it"])  # fmt: skip
            aside = self.root.with_name(f".{self.root.name}.old.{os.getpid()}")
            os.rename(self.root, aside)
        for d in (self.root, self.tasks, self.failed, self.points):
            d.mkdir(parents=True, exist_ok=True)
        if not resume:
            info = {"tool": "ger-abm", "version": __version__, "study": study.name,
                    "fingerprint": study.fingerprint(), "source": str(study.source),
                    "base": str(study.base), "points": len(study.points),
                    "seeds": list(study.seeds),
                    "started_utc": datetime.now(UTC).isoformat(timespec="seconds")}  # fmt: skip
            _atomic_write(self.root / MARKER, lambda p: p.write_text(json.dumps(info, indent=2)))
            shutil.copyfile(study.source, self.root / "study.toml")
        self.write_points(study)
        if aside is not None:  # the earlier sweep's folder goes once the new one is set up
            shutil.rmtree(aside, ignore_errors=True)

    def lock(self) -> None:
        """Claim the folder for this process (``.ger-abm-sweep.lock``, its pid): a second
        sweep on the same folder is refused while this one runs.  A lock whose process is
        gone is taken over."""
        path = self.root / LOCK
        for _ in range(2):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and _alive(pid):
                    raise ConfigError([f"--out {self.root} is in use by another sweep "
                                       f"(process {pid}, {path})"]) from None  # fmt: skip
                path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(f"{os.getpid()}\n")
            return
        raise ConfigError([f"--out {self.root}: cannot take {path}"])

    def unlock(self) -> None:
        path = self.root / LOCK
        try:
            if int(path.read_text().strip()) == os.getpid():
                path.unlink()
        except (OSError, ValueError):
            pass

    def point_file(self, index: int) -> Path:
        return self.points / f"p{index:03d}.toml"

    def write_points(self, study: Study) -> None:
        """Each point's whole scenario, which ``ger-abm run`` runs as is."""
        import tomli_w

        for pt in study.points:
            path = self.point_file(pt.index)
            text = (f"# Point {pt.index} of study {study.name!r} ({study.source.name}): "
                    f"{json.dumps(pt.params, default=str)}\n"
                    f"# Its base: {study.base}\n" + tomli_w.dumps(pt.raw))  # fmt: skip
            if not path.is_file() or path.read_text() != text:
                _atomic_write(path, lambda p, t=text: p.write_text(t))

    # ------------------------------------------------------------------ tasks

    def finished(self) -> set[str]:
        return {p.stem for p in self.tasks.glob("p*-s*.parquet")}

    def write_row(self, study: Study, task: Task, result: dict[str, Any]) -> None:
        """The task's row, as one Parquet file (``result`` from :func:`run_task`)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from ger_abm import __version__
        from ger_abm.sweep.task import flatten

        params = study.points[task.point].params
        row: dict[str, Any] = {"task": task.key, "point": task.point, "seed": task.seed}
        row.update({k: _column_value(study, k, v) for k, v in params.items()})
        row.update({"task_wall_s": result["task_wall_s"], "worker": result["worker"],
                    "ger_abm_version": __version__})  # fmt: skip
        for k, v in flatten(result["summary"]).items():
            if k not in row:
                row[k] = v
        table = pa.Table.from_pylist([row])
        _atomic_write(self.tasks / f"{task.key}.parquet", lambda p: pq.write_table(table, p))
        (self.failed / f"{task.key}.json").unlink(missing_ok=True)

    def write_failure(self, task: Task, error: str) -> None:
        info = {"task": task.key, "point": task.point, "seed": task.seed, "error": error,
                "at_utc": datetime.now(UTC).isoformat(timespec="seconds")}  # fmt: skip
        _atomic_write(self.failed / f"{task.key}.json",
                      lambda p: p.write_text(json.dumps(info, indent=2) + "\n"))  # fmt: skip

    def failures(self) -> list[dict[str, Any]]:
        out = []
        for p in sorted(self.failed.glob("p*-s*.json")):
            try:
                out.append(json.loads(p.read_text()))
            except (OSError, ValueError):
                continue
        return out

    def read_table(self) -> Any:
        """Every finished task's row, in (point, seed) order (a pyarrow Table)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted(self.tasks.glob("p*-s*.parquet"))
        if not files:
            return pa.table({"task": pa.array([], pa.string())})
        tables = [pq.read_table(f) for f in files]
        table = concat_rows(tables)
        return table.sort_by([("point", "ascending"), ("seed", "ascending")])

    def write_results(self) -> Any:
        import pyarrow.parquet as pq

        table = self.read_table()
        _atomic_write(self.root / "results.parquet", lambda p: pq.write_table(table, p))
        return table


def concat_rows(tables: list[Any]) -> Any:
    """The tasks' one-row tables as one: missing columns null, numbers widened
    (int to float); a column whose types still clash between tasks (a number in one, text
    in another) becomes JSON text in all, so that no row is ever dropped."""
    import pyarrow as pa

    try:
        return pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        pass
    kinds: dict[str, set[str]] = {}
    for t in tables:
        for f in t.schema:
            if not pa.types.is_null(f.type):
                kinds.setdefault(f.name, set()).add(_kind(f.type))
    clash = {name for name, k in kinds.items() if len(k) > 1}

    def as_text(t: Any) -> Any:
        for name in clash & set(t.column_names):
            values = [None if v is None else json.dumps(v) for v in t[name].to_pylist()]
            t = t.set_column(t.column_names.index(name), name, pa.array(values, pa.string()))
        return t

    return pa.concat_tables([as_text(t) for t in tables], promote_options="permissive")


def _kind(t: Any) -> str:
    import pyarrow as pa

    if pa.types.is_integer(t) or pa.types.is_floating(t):
        return "number"
    return str(t)


# ---------------------------------------------------------------------- over seeds


def t_quantile(n: int) -> float:
    """Student's t 97.5 % quantile with n - 1 degrees of freedom (nan for n < 2)."""
    if n < 2:
        return math.nan
    from scipy import stats

    return float(stats.t.ppf(0.975, n - 1))


def aggregate(study: Study, table: Any, metrics: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One row per point: its parameters, the seeds that finished, and per metric the mean,
    the 95 % confidence interval's half-width (Student's t over the seeds) and the count."""
    rows = table.to_pylist()
    names = metrics or study.metrics or _numeric_columns(table, study)
    out = []
    for pt in study.points:
        mine = [r for r in rows if r.get("point") == pt.index]
        agg: dict[str, Any] = {"point": pt.index}
        agg.update({k: _param_value(v) for k, v in pt.params.items()})
        agg["seeds"] = len(mine)
        for m in names:
            vals = [get_path(r, m) for r in mine]
            x = np.array([float(v) for v in vals if _finite(v) or isinstance(v, bool)])
            n = x.size
            mean = float(x.mean()) if n else math.nan
            half = float(t_quantile(n) * x.std(ddof=1) / math.sqrt(n)) if n >= 2 else math.nan
            agg[f"{m}:mean"], agg[f"{m}:ci95"], agg[f"{m}:n"] = mean, half, n
        out.append(agg)
    return out


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _numeric_columns(table: Any, study: Study) -> tuple[str, ...]:
    """Every numeric column that is a result: not the task's identity, a parameter or a
    wall time."""
    import pyarrow as pa

    from ger_abm.sweep.task import is_wall_field

    skip = {"point", "seed", "task_wall_s", *study.parameters}
    return tuple(f.name for f in table.schema
                 if (pa.types.is_floating(f.type) or pa.types.is_integer(f.type)
                     or pa.types.is_boolean(f.type))
                 and f.name not in skip and not is_wall_field(f.name))  # fmt: skip


def non_numeric(table: Any, metrics: tuple[str, ...]) -> list[str]:
    """The metrics that are in the table but have no number (or bool) in any row."""
    rows = table.to_pylist()
    return [m for m in metrics if m in table.column_names
            and not any(_finite(r.get(m)) or isinstance(r.get(m), bool) for r in rows)]  # fmt: skip


def read_rows(root: str | Path) -> Any:
    """A sweep folder's finished rows as one pyarrow Table, also while it runs (the tasks'
    files one by one, their column types reconciled): ``read_rows(DIR).to_pandas()``."""
    return SweepDir(Path(root)).read_table()


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def markdown(study: Study, agg: list[dict[str, Any]], metrics: tuple[str, ...] | None = None) -> str:
    """The table over seeds as markdown: a row per point, ``mean ± ci95`` per metric."""
    names = metrics or study.metrics or tuple(
        k[: -len(":mean")] for k in (agg[0] if agg else {}) if k.endswith(":mean"))
    head = [*study.parameters, "seeds", *names]
    lines = [f"{study.title or study.name}: mean ± 95 % confidence interval over seeds "
             f"(Student's t), {len(study.seeds)} seed{'s' if len(study.seeds) != 1 else ''} "
             "a point", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for a in agg:
        cells = [_fmt(a[p]) for p in study.parameters] + [str(a["seeds"])]
        for m in names:
            mean, half = a[f"{m}:mean"], a[f"{m}:ci95"]
            cells.append(_fmt(mean) + ("" if math.isnan(half) else f" ± {half:.2g}"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(sdir: SweepDir, study: Study, agg: list[dict[str, Any]]) -> None:
    import csv

    text = markdown(study, agg)
    _atomic_write(sdir.root / "summary.md", lambda p: p.write_text(text))
    keys = list(agg[0]) if agg else ["point"]

    def write_csv(p: Path) -> None:
        with p.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(agg)

    _atomic_write(sdir.root / "summary.csv", write_csv)
