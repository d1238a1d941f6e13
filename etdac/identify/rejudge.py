"""Re-judge the paper's limit claims on the networks that fit Table 2: the long-horizon streaming verification.

What ``etdac paper`` runs for its long-horizon section
(:func:`etdac.streaming.simulate_verified` on the compiled loop, the event
log and a 0.1 s grid kept, the checks' default windows), here on the best
candidates of a ranking and on the base scenario's graph, one Dask task
each; their verdicts of ``thm1.convergence``, ``thm1.gain_convergence`` and
``thm2.uniform_over_time`` go to ``DIR/rejudge.json`` (drawn by the report).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from ..run import atomic_write
from .report import REJUDGE, best_per_candidate, fit_numbers
from .search import read_ranking

CHECKS = ("thm1.convergence", "thm1.gain_convergence", "thm2.uniform_over_time")
#: Folder of the verdicts already computed, one file per scenario and code (a rerun reuses them).
CACHE = "rejudge"
#: The sources a verdict depends on (not the commands or the report).
SOURCES = {"packages": ("etdac.model", "etdac.integrators", "etdac.verification"),
           "files": (("etdac", "run.py"), ("etdac", "streaming.py"))}


def _cache_key(scenario: dict) -> str:
    import hashlib
    from ..model.scenario import scenario_from_dict
    from ..sweep.codeid import code_digest
    text = json.dumps({"scenario": scenario_from_dict(scenario).content_hash(), "code": code_digest(**SOURCES)},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _finite(obj):
    """JSON-safe: non-finite floats (a rank correlation of a constant row) to None."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def judge(scenario: dict) -> dict:
    """Simulate and verify one scenario (file form) in streaming mode; the limit verdicts and their reasons."""
    from ..integrators.settings import Record, Recording, SolverSettings
    from ..model.scenario import scenario_from_dict
    from ..streaming import simulate_verified
    w0, c0 = time.perf_counter(), time.process_time()
    sc = scenario_from_dict(scenario)
    run, report = simulate_verified(sc, SolverSettings(recording=Recording(Record.EVENTS, sample_dt=0.1)))
    out = {"verdicts": {}, "reasons": {}, "t_end_s": float(run.solution.t_end)}
    for cid in CHECKS:
        c = report.get(cid)
        out["verdicts"][cid] = c.status.value
        out["reasons"][cid] = c.reason
    out["wall_s"], out["cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    return out


def rejudge(ident, out: Path, *, top: int = 5, t_final: float = 300.0, seed: int = 0, workers: int | None = None,
            client=None, extra: tuple = (), base: bool = False, cached_only: bool = False) -> dict:
    """Verify the ``top`` best candidates of ``out``'s ranking (and the candidates ``extra``, and with ``base``
    the base graph) at ``t_final`` on seed ``seed``.  ``cached_only``: only those already in ``DIR/rejudge``
    (the others are listed as not run)."""
    per = best_per_candidate(read_ranking(out))
    by_id = {c.cid: c for c in ident.candidates}
    chosen = per[:top] + [r for r in per if r["candidate_id"] in extra and r not in per[:top]]
    chosen += [r for r in per if base and r["is_base_graph"] and r not in chosen]
    jobs = [(r, ident.scenario_dict(by_id[r["candidate_id"]], seed, t_final)) for r in chosen]
    w0 = time.perf_counter()
    cache = out / CACHE
    cache.mkdir(exist_ok=True)
    keys = [_cache_key(d) for _, d in jobs]
    results: list = [None] * len(jobs)
    for k, key in enumerate(keys):
        try:
            results[k] = json.loads((cache / f"{key}.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
    todo = [k for k, r in enumerate(results) if r is None]
    not_run = [jobs[k][0]["candidate_id"] for k in todo] if cached_only else []
    if cached_only:
        keep = [k for k in range(len(jobs)) if results[k] is not None]
        jobs, keys, results, todo = [jobs[k] for k in keep], [keys[k] for k in keep], [results[k] for k in keep], []
    if todo and client is not None:
        for k, res in zip(todo, client.gather([client.submit(judge, jobs[k][1], pure=False) for k in todo])):
            results[k] = res
            atomic_write(cache / f"{keys[k]}.json", json.dumps(_finite(res)) + "\n")
    elif todo:
        from ..sweep.execute import dask_client
        with dask_client(None, workers, 1) as cl:
            futures = {cl.submit(judge, jobs[k][1], pure=False): k for k in todo}
            from distributed import as_completed
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                atomic_write(cache / f"{keys[k]}.json", json.dumps(_finite(results[k])) + "\n")
    rows = []
    for (r, _), res in zip(jobs, results):
        fit = fit_numbers(r["total_mean"], ident.target.total)
        rank = per.index(r) + 1
        name = f"#{rank} {r['candidate_id']}" + (" (rings)" if r["is_base_graph"] else "")
        rows.append({"name": name, "candidate_id": r["candidate_id"], "rank": rank, "fits": fit["fits"],
                     "fit": fit, "distance": r["distance"], **res})
    fitting = [x for x in rows if x["fits"]]
    group, what = (fitting, "every re-judged network that fits") if fitting else (
        rows[:top], f"the {top} best candidates (none meets the fit thresholds)")
    conclusions = []
    for cid in CHECKS:
        seen = sorted({x["verdicts"][cid] for x in group})
        conclusions.append(f"{cid}: " + (f"the same verdict ({seen[0]}) on {what}" if len(seen) == 1
                                         else f"differs on {what} ({', '.join(seen)})"))
    doc = {"what": f"Long-horizon streaming verification ({t_final:g} s, seed {seed}, as etdac paper's long-horizon "
                   f"stage) of the best candidates; 'fits' = the Table 2 totals meet rank "
                   "correlation >= 0.85, median |log ratio| <= 0.3, largest <= 0.6.",
           "checks": list(CHECKS), "rows": rows, "conclusions": conclusions,
           "fitting": [x["name"] for x in fitting], "wall_s": time.perf_counter() - w0, "t_final_s": t_final,
           "not_run": not_run}
    atomic_write(out / REJUDGE, json.dumps(_finite(doc), indent=1, allow_nan=False) + "\n")
    return doc
