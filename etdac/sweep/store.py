"""The sweep's result table: Parquet parts written as runs finish, never a half-written file.

Layout of a sweep folder::

    DIR/sweep.json          what was swept (name, axes, the runs' keys and values); written first
    DIR/parts/part-*.parquet  one row per finished run, appended in parts (atomic rename each)
    DIR/results.csv         with ``--csv``: the table with per-agent lists spread into columns

Every part is written to a hidden temporary name and renamed into place, so
an interrupted sweep (Ctrl-C, a killed process) leaves only complete parts;
rerunning the sweep reads their keys and computes the rest.  When a key
appears twice (an error row retried later with ``--retry-errors``) the
last ``ok`` row wins.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import stat
import time
from pathlib import Path

from ..model.errors import InputError
from ..run import atomic_write
from .spec import Sweep

PARTS = "parts"
#: columns every row has (error rows leave the measurements null)
REQUIRED = ("key", "point", "seed", "status", "termination", "message")
_LIST_COLUMNS = ("total_i", "min_i", "mean_interval_i", "low_i")
#: Unit of every measured column, kept in the Parquet schema as field metadata ``unit`` (and in
#: ``sweep.json``); "reference units" are those of r_i(t), x_i, x_tilde_i.
UNITS = {
    "t_end": "s", "wall_s": "s", "cpu_s": "s", "jumps": "count", "steps": "count",
    "total_i": "count per agent", "min_i": "s per agent", "mean_interval_i": "s per agent", "low_i": "s per agent",
    "broadcasts_per_agent": "count", "broadcasts_per_agent_s": "1/s (broadcasts per agent per s)",
    "min_interval": "s", "mean_interval": "s",
    "err_final_max": "reference units", "err_final_rms": "reference units", "err_final_samples": "count",
    "window_s": "s", "windows_judged": "count", "windows_source": "nodes (Gauss-Lobatto) | grid (sample_dt)",
    "trend_xt_max_slope_per_s": "reference units per s", "trend_xt_max_slope_lo_per_s": "reference units per s",
    "trend_xt_max_slope_hi_per_s": "reference units per s",
    "rate_final_window_per_agent_s": "1/s (broadcasts per agent per s)", "xt_max_final_window": "reference units",
    "verdict_thm1_convergence": "pass | fail | inconclusive", "verdict_thm1_gain_convergence": "pass | fail | inconclusive",
    "verdict_thm2_uniform_over_time": "pass | fail | inconclusive",
}


def unit_of(column: str) -> str | None:
    """The unit of a column (``check_*_margin`` in the check's own units: see verification.json)."""
    if column in UNITS:
        return UNITS[column]
    if column.startswith("check_") and column.endswith("_margin"):
        return "the check's units (s for thm2.*, V units for thm1/proof steps)"
    return None


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq
    return pa, pq


def value_columns(values: tuple) -> dict:
    """Swept values as columns ``p_<axis>`` (per-agent values as lists)."""
    return {f"p_{name}": (list(v) if isinstance(v, tuple) else float(v)) for name, v in values}


def _clean(row: dict) -> dict:
    """Non-finite floats to null (Parquet and CSV readers disagree on NaN)."""
    out = {}
    for k, v in row.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        elif isinstance(v, list):
            v = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
        out[k] = v
    return out


def _schema(rows: list[dict]):
    """A schema for ``rows``: every column any row has, types from the first non-null value."""
    pa, _ = _pa()
    seen: dict = {}
    for r in rows:
        for k, v in r.items():
            if v is not None and k not in seen:
                seen[k] = v
            seen.setdefault(k, None)
    fields = []
    for k, v in seen.items():
        if isinstance(v, bool):
            t = pa.bool_()
        elif isinstance(v, int):
            t = pa.int64()
        elif isinstance(v, float):
            t = pa.float64()
        elif isinstance(v, list):
            t = pa.list_(pa.int64() if v and all(isinstance(x, int) for x in v) and k == "total_i" else pa.float64())
        else:
            t = pa.string()
        unit = unit_of(k)
        fields.append(pa.field(k, t, metadata={"unit": unit} if unit else None))
    return pa.schema(fields)


class ResultStore:
    """Read and append the result table of one sweep folder."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.dir = Path(out)
        self.parts = self.dir / PARTS
        self._buffer: list[dict] = []
        self._last_flush = time.monotonic()
        self._counter = 0

    # -- setup ----------------------------------------------------------------
    def prepare(self, sweep: Sweep, source_text: str) -> None:
        """Create the folder (or check it holds this sweep) and write ``sweep.json``."""
        meta_path = self.dir / "sweep.json"
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError("--out", f"{str(self.dir)!r} exists and is not a folder", "give a folder path")
        if meta_path.exists():
            old = read_meta(self.dir)
            if old.get("name") != sweep.name:
                raise InputError("--out", f"{str(self.dir)!r} holds the sweep {old.get('name')!r}, not {sweep.name!r}",
                                 "choose another --out")
        self.parts.mkdir(parents=True, exist_ok=True)
        for stale in self.parts.glob(".part-*"):  # temporaries of an interrupted write
            stale.unlink(missing_ok=True)
        meta = {"name": sweep.name, "source": sweep.source, "sweep_toml": source_text,
                "axes": [{"name": a.name, "sampled": a.sampled,
                          "scale": a.scale.value, "lo": a.lo, "hi": a.hi} for a in sweep.axes],
                "seeds": list(sweep.seeds), "verify": sweep.verify, "solver": sweep.solver.as_dict(),
                "runs": [{"key": r.key, "point": r.point, "seed": r.seed,
                          **value_columns(r.values)} for r in sweep.runs],
                "notes": list(sweep.notes), "units": UNITS}
        atomic_write(meta_path, json.dumps(meta, indent=1, allow_nan=False) + "\n")

    # -- reading ----------------------------------------------------------------
    def part_files(self) -> list[Path]:
        return sorted(p for p in self.parts.glob("part-*.parquet")) if self.parts.is_dir() else []

    def read(self):
        """All rows as one pyarrow Table (deduplicated by key, ``ok`` rows preferred), or None."""
        return read_table(self.dir)

    def keys(self, include_errors: bool = True) -> set:
        table = self.read()
        if table is None:
            return set()
        keys = table.column("key").to_pylist()
        status = table.column("status").to_pylist()
        return {k for k, s in zip(keys, status) if include_errors or s != "error"}

    # -- writing ----------------------------------------------------------------
    def add(self, row: dict, every: int = 16, seconds: float = 5.0) -> None:
        """Buffer a row; write a part when ``every`` rows or ``seconds`` have accumulated."""
        self._buffer.append(_clean(row))
        if len(self._buffer) >= every or time.monotonic() - self._last_flush >= seconds:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered rows as one part (atomic); nothing when the buffer is empty."""
        if not self._buffer:
            return None
        path = self._write(self._buffer)
        self._buffer = []
        self._last_flush = time.monotonic()
        return path

    def _write(self, rows: list[dict]) -> Path:
        pa, pq = _pa()
        table = pa.Table.from_pylist(rows, schema=_schema(rows))
        buf = io.BytesIO()
        pq.write_table(table, buf)
        self._counter += 1
        path = self.parts / f"part-{time.time_ns():020d}-{os.getpid()}-{self._counter:05d}.parquet"
        _atomic_hidden(path, buf.getvalue())
        return path

    def compact(self) -> None:
        """Merge all parts into one (the new part is in place before the old ones go)."""
        old = self.part_files()
        if len(old) <= 1:
            return
        table = self.read()
        pa, pq = _pa()
        buf = io.BytesIO()
        pq.write_table(table, buf)
        self._counter += 1
        path = self.parts / f"part-{time.time_ns():020d}-{os.getpid()}-{self._counter:05d}.parquet"
        _atomic_hidden(path, buf.getvalue())
        for p in old:
            p.unlink(missing_ok=True)


def _atomic_hidden(path: Path, data: bytes) -> None:
    """Like :func:`etdac.run.atomic_write`, with the temporary named ``.part-*`` so readers skip it."""
    tmp = path.parent / f".{path.name}.tmp"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


#: Largest sweep.json read (200 000 runs of a few per-agent values are ~100 MB).
MAX_META_BYTES = 512 << 20


def read_meta(folder: Path) -> dict:
    """``sweep.json`` of a sweep folder, every field the report reads checked (the folder may come from elsewhere)."""
    p = Path(folder) / "sweep.json"
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputError(str(folder), "is not a sweep folder (no sweep.json)", "give the --out folder of etdac sweep") from None
    except OSError as err:
        raise InputError(str(p), f"cannot be read: {err.strerror}", "rerun the sweep") from None
    try:
        with os.fdopen(fd, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_META_BYTES:
                raise InputError(str(p), f"is not a regular file of at most {MAX_META_BYTES >> 20} MiB", "rerun the sweep")
            meta = json.loads(fh.read(MAX_META_BYTES + 1).decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        if isinstance(err, InputError):
            raise
        raise InputError(str(p), f"cannot be read: {' '.join(str(err).split())[:200]}", "rerun the sweep") from None
    problem = _meta_problem(meta)
    if problem:
        raise InputError(f"{p}: {problem[0]}", problem[1], "rerun the sweep (the file was changed)")
    return meta


def _meta_problem(meta) -> tuple[str, str] | None:
    """(field, problem) of the first field of ``sweep.json`` that is not what :meth:`SweepStore.prepare` writes."""
    def is_num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)
    if not (isinstance(meta, dict) and isinstance(meta.get("name"), str) and isinstance(meta.get("runs"), list)):
        return "", "is not a sweep description (an object with a name and runs)"
    for field, ok, what in (("source", lambda v: isinstance(v, str), "a string"),
                            ("verify", lambda v: isinstance(v, bool), "true or false"),
                            ("seeds", lambda v: isinstance(v, list) and all(map(is_int, v)), "a list of integers"),
                            ("notes", lambda v: isinstance(v, list) and all(isinstance(n, str) for n in v),
                             "a list of strings"),
                            ("axes", lambda v: isinstance(v, list), "a list")):
        if field in meta and not ok(meta[field]):
            return field, f"must be {what}"
    for k, r in enumerate(meta["runs"], 1):
        if not (isinstance(r, dict) and isinstance(r.get("key"), str) and is_int(r.get("point"))
                and is_int(r.get("seed"))):
            return f"runs[{k}]", "must be an object with a string key and integer point and seed"
    for k, a in enumerate(meta.get("axes", []), 1):
        if not (isinstance(a, dict) and isinstance(a.get("name"), str) and isinstance(a.get("sampled"), bool)
                and a.get("scale") in ("linear", "log")):
            return f"axes[{k}]", "must be an object with a name, sampled = true/false and scale linear or log"
        if a["sampled"] and not (is_num(a.get("lo")) and is_num(a.get("hi"))):
            return f"axes[{k}]", "a sampled axis needs numbers lo and hi"
    return None


def read_table(folder: Path):
    """Rows of all parts of ``folder`` (None when there are none); deduplicated by key, ``ok`` rows first."""
    pa, pq = _pa()
    parts = sorted((Path(folder) / PARTS).glob("part-*.parquet")) if (Path(folder) / PARTS).is_dir() else []
    tables = []
    for p in parts:
        try:
            t = pq.read_table(p)
        except (OSError, pa.ArrowException) as err:
            raise InputError(str(p), f"is not a readable Parquet part ({' '.join(str(err).split())[:120]})",
                             "delete it; rerunning the sweep recomputes its runs") from None
        missing = [c for c in REQUIRED if c not in t.column_names]
        if missing:
            raise InputError(str(p), f"lacks the columns {', '.join(missing)}", "delete it and rerun the sweep")
        tables.append(t)
    if not tables:
        return None
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except pa.ArrowException as err:  # parts whose columns cannot be unified: not all written by etdac
        raise InputError(str(Path(folder) / PARTS), f"holds parts that do not fit together ({' '.join(str(err).split())[:120]})",
                         "delete the parts folder and rerun the sweep") from None
    rows = table.to_pylist()
    best: dict = {}
    for k, r in enumerate(rows):
        prev = best.get(r["key"])
        if prev is None or rows[prev]["status"] == "error" or r["status"] != "error":
            best[r["key"]] = k
    keep = sorted(best.values(), key=lambda k: (rows[k]["point"], rows[k]["seed"]))
    return table.take(pa.array(keep, type=pa.int64()))


def write_csv(table, path: Path) -> None:
    """The table as CSV; per-agent lists spread into ``<column>_<agent>`` (agents from 1)."""
    names = table.column_names
    rows = table.to_pylist()
    width = {c: max((len(r[c]) for r in rows if isinstance(r.get(c), list)), default=0) for c in names}
    header = []
    for c in names:
        header += [f"{c}_{a + 1}" for a in range(width[c])] if width[c] else [c]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        line = []
        for c in names:
            v = r.get(c)
            if width[c]:
                v = list(v) if isinstance(v, list) else []
                line += [("" if x is None else repr(x) if isinstance(x, float) else x) for x in v]
                line += [""] * (width[c] - len(v))
            else:
                line.append("" if v is None else repr(v) if isinstance(v, float) else v)
        w.writerow(line)
    atomic_write(path, buf.getvalue())
