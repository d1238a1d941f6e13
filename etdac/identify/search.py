"""The search: successive halving over the candidates on the sweep's Dask engine, then the ranking.

Round ``r`` runs every candidate still in the search on seeds
``0 .. rounds[r] - 1`` (the seeds of earlier rounds are already in the
table), scores every candidate x horizon by its mean distance over those
seeds, and keeps the best ``keep`` fraction of the candidates (by their best
horizon) for the next round.  The runs go through
:func:`etdac.sweep.execute.run_sweep` into ``DIR/runs`` (a sweep folder:
resume, retries, error rows and the progress bar are the sweep's), so a rerun
finds every run's row and computes nothing; the halving is deterministic in
the rows, so the rerun takes the same rounds.

The ranking (``DIR/ranking.parquet``) has one row per candidate x horizon,
over all the seeds it was run on, the last round's candidates first.  Two candidates are *equivalent* when their
mean distances differ by less than twice the standard error of the
difference (:func:`equivalent_to_best`).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..run import atomic_write
from ..sweep.execute import dask_client, run_sweep
from ..sweep.spec import Sweep
from ..sweep.store import read_table
from .distance import ROWS
from .spec import Identify
from .worker import identify_execute

RUNS = "runs"
RANKING = "ranking.parquet"
SUMMARY = "identify.json"


@dataclass(frozen=True)
class RoundLog:
    """One round of the halving: seeds per candidate, candidates in it, runs it needed and computed."""

    seeds: int
    candidates: int
    runs: int
    computed: int
    wall_s: float


@dataclass(frozen=True)
class SearchOutcome:
    """What one invocation of ``etdac identify`` did."""

    rounds: tuple
    runs: int            # distinct runs of all rounds
    flat_runs: int       # what every candidate on the last round's seeds would have needed
    computed: int
    errors: int
    wall_s: float
    workers: int


def _edges_text(edges) -> str:
    return " ".join(f"{a}-{b}" for a, b in edges)


def score(ident: Identify, rows: list[dict]) -> dict:
    """``{(cid, horizon): {"d": [...], row: [...], "tables": [...], "seeds": [...]}}`` from the rows."""
    out: dict = {}
    for r in rows:
        tables = json.loads(r["table2_json"]) if r.get("status") == "ok" and r.get("table2_json") else None
        for h in ident.horizons:
            acc = out.setdefault((r["cid"], h), {"d": [], **{k: [] for k in ROWS}, "tables": [], "seeds": []})
            acc["seeds"].append(int(r["seed"]))
            if tables is None:
                acc["d"].append(math.inf)
                for k in ROWS:
                    acc[k].append(math.inf)
                continue
            t = tables[str(h)]
            tab = {"total": t["total_i"], "min": [math.nan if v is None else v for v in t["min_i"]],
                   "low": t["low_i"]}
            parts = ident.distance.parts(ident.target, tab)
            acc["d"].append(ident.distance.combine(parts))
            for k in ROWS:
                acc[k].append(parts[k])
            acc["tables"].append(tab)
    return out


def _stats(v: list) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if not np.isfinite(a).all():
        return math.inf, math.nan, math.nan
    sd = float(a.std(ddof=1)) if a.size > 1 else math.nan
    return float(a.mean()), sd, sd / math.sqrt(a.size) if a.size > 1 else math.nan


def _best_by_candidate(scores: dict) -> dict:
    best: dict = {}
    for (cid, _h), acc in scores.items():
        m = _stats(acc["d"])[0]
        best[cid] = min(best.get(cid, math.inf), m)
    return best


def _rows(ident: Identify, keys: set, folder: Path) -> list[dict]:
    table = read_table(folder)
    if table is None:
        return []
    return [r for r in table.to_pylist() if r["key"] in keys]


def run_identify(ident: Identify, source_text: str, out: Path, *, scheduler: str | None = None,
                 workers: int | None = None, progress: bool = False, log=print) -> SearchOutcome:
    """Run the halving rounds of ``ident`` into ``out`` and write the ranking; returns what was done."""
    folder = out / RUNS
    w0 = time.perf_counter()
    active = list(ident.candidates)
    runs: dict = {}
    logs, computed, errors, n_workers = [], 0, 0, 0
    with contextlib.ExitStack() as stack:
        client = None
        for r, n_seeds in enumerate(ident.rounds):
            r0 = time.perf_counter()
            these = [ident.run(c, s) for c in active for s in range(n_seeds)]
            runs.update((x.key, x) for x in these)
            sweep = Sweep(ident.name, ident.source, (), tuple(range(n_seeds)), ident.solver, False, ident.retries,
                          tuple(runs.values()), ident.notes)
            have = {row["key"] for row in _rows(ident, set(runs), folder)} if folder.exists() else set()
            if client is None and any(x.key not in have for x in these):
                client = stack.enter_context(dask_client(scheduler, workers, ident.retries))
            res = run_sweep(sweep, source_text, folder, client=client, progress=progress, task=identify_execute,
                            log=lambda m, r=r: log(f"round {r + 1}/{len(ident.rounds)} ({n_seeds} seeds): {m}"))
            computed += res.computed
            errors += res.errors
            n_workers = max(n_workers, res.workers)
            logs.append(RoundLog(n_seeds, len(active), len(these), res.computed, time.perf_counter() - r0))
            if r + 1 < len(ident.rounds):
                best = _best_by_candidate(score(ident, _rows(ident, {x.key for x in these}, folder)))
                k = max(1, math.ceil(ident.keep * len(active)))
                active = sorted(active, key=lambda c: (best.get(c.cid, math.inf), c.point))[:k]
    rows = _rows(ident, set(runs), folder)
    write_ranking(ident, score(ident, rows), out)
    outcome = SearchOutcome(tuple(logs), len(runs), len(ident.candidates) * ident.rounds[-1], computed, errors,
                            time.perf_counter() - w0, n_workers)
    _write_summary(ident, outcome, out, rows)
    return outcome


def ranking_rows(ident: Identify, scores: dict) -> list[dict]:
    """One row per candidate x horizon: those of the last round first (most seeds), then each earlier round's,
    each by mean distance (ties by candidate order).

    A candidate dropped after one seed can have a lower single-seed distance than the survivors' means (the
    survivors were picked on their lucky first seeds and regress); ranking by round first keeps the
    successive-halving order: a candidate is only ranked above another on as many seeds.
    """
    by_id = {c.cid: c for c in ident.candidates}
    out = []
    for (cid, h), acc in scores.items():
        c = by_id[cid]
        d, sd, se = _stats(acc["d"])
        row = {"candidate_id": cid, "point": c.point, "t_final": float(h), "z_lo": c.z[0], "z_hi": c.z[1]}
        for k, (f, edges) in enumerate(c.phase_edges):
            row[f"edges_phase{k + 1}"] = _edges_text(edges)
            row[f"from_phase{k + 1}"] = float(f)
        for g, (m, e) in enumerate(zip(c.masks, c.group_edges)):
            row[f"group{g + 1}_mask"] = int(m)
            row[f"group{g + 1}_edges"] = _edges_text(e)
        row.update(distance=d, distance_sd=sd, distance_se=se)
        for k in ROWS:
            m_, s_, _ = _stats(acc[k])
            row[f"distance_{k}"], row[f"distance_{k}_sd"] = m_, s_
        tabs = acc["tables"]
        for k in ROWS:
            row[f"{k}_mean"] = (np.nanmean(np.array([t[k] for t in tabs], dtype=float), axis=0).tolist()
                                if tabs else [math.nan] * len(ident.target.total))
        row["seeds_run"] = len(acc["seeds"])
        row["seeds"] = sorted(acc["seeds"])
        row["is_base_graph"] = ident.base_edges is not None and tuple(c.group_edges) == tuple(ident.base_edges)
        out.append(row)
    out.sort(key=lambda r: (-r["seeds_run"], r["distance"], r["point"], r["t_final"]))
    for k, r in enumerate(out):
        r["rank"] = k + 1
    return out


#: units of the ranking's columns (Parquet field metadata ``unit``)
UNITS = {"t_final": "s", "z_lo": "reference units", "z_hi": "reference units", "total_mean": "count per agent",
         "min_mean": "s per agent", "low_mean": "s per agent", "seeds_run": "count"}


def write_ranking(ident: Identify, scores: dict, out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    rows = ranking_rows(ident, scores)
    table = pa.Table.from_pylist(rows)
    fields = [f.with_metadata({"unit": UNITS.get(f.name, "distance: squared log ratio" if f.name.startswith(
        "distance") else "")}) for f in table.schema]
    table = table.cast(pa.schema(fields))
    buf = io.BytesIO()
    pq.write_table(table, buf)
    (out / RANKING).parent.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{RANKING}.tmp"
    tmp.write_bytes(buf.getvalue())
    tmp.replace(out / RANKING)


def read_ranking(out: Path) -> list[dict]:
    import pyarrow.parquet as pq
    return pq.read_table(out / RANKING).to_pylist()


def equivalent_to_best(rows: list[dict], z: float = 2.0) -> list[dict]:
    """The candidates whose mean distance is within ``z`` standard errors of the difference from the best's.

    Only candidates run on at least 2 seeds take part (one seed has no spread).
    """
    multi = [r for r in rows if r["seeds_run"] > 1 and math.isfinite(r["distance"])]
    if not multi:
        return []
    best = min(multi, key=lambda r: r["distance"])
    out = []
    for r in multi:
        se = math.sqrt((best["distance_se"] or 0) ** 2 + (r["distance_se"] or 0) ** 2)
        if r["distance"] - best["distance"] <= z * se:
            out.append(r)
    return sorted(out, key=lambda r: r["distance"])


def _write_summary(ident: Identify, res: SearchOutcome, out: Path, rows: list) -> None:
    """``DIR/identify.json``: this invocation's rounds, and every earlier invocation's (a rerun keeps them)."""
    import os
    try:
        earlier = json.loads((out / SUMMARY).read_text(encoding="utf-8")).get("invocations", [])
    except (OSError, ValueError, AttributeError):
        earlier = []
    this = {"rounds": [r.__dict__ for r in res.rounds], "computed": res.computed, "wall_s": res.wall_s,
            "workers": res.workers, "load_1min_at_end": os.getloadavg()[0], "at": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                             time.gmtime())}
    doc = {"invocations": (earlier if isinstance(earlier, list) else [])[-50:] + [this], "name": ident.name, "source": ident.source, "rounds": [r.__dict__ for r in res.rounds],
           "runs": res.runs, "flat_runs": res.flat_runs, "computed": res.computed, "errors": res.errors,
           "wall_s": res.wall_s, "workers": res.workers, "candidates": len(ident.candidates),
           "horizons_s": list(ident.horizons), "weights": dict(zip(ROWS, ident.distance.weights)),
           "keep": ident.keep,
           # what the rows cost where they were computed (any invocation): CPU of the worker processes
           "cpu_s_of_rows": float(sum(r.get("cpu_s") or 0.0 for r in rows)),
           "wall_s_of_rows": float(sum(r.get("wall_s") or 0.0 for r in rows))}
    atomic_write(out / SUMMARY, json.dumps(doc, indent=1, allow_nan=False) + "\n")
