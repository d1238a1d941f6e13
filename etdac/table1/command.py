"""Run a table1 plan on the sweep's Dask engine and write ``DIR/table1.json`` (and ``DIR/table1-run.json``).

The runs go through :func:`etdac.sweep.execute.run_sweep` into ``DIR/runs``
(a sweep folder: resume, retries, error rows and the progress bar are the
sweep's), with :func:`~etdac.table1.worker.table1_execute` as the task.  The
locality analysis is symbolic and runs here, on the client, once per
mechanism.  ``table1.json`` has exactly the issue's form; what the run was
(horizons, seeds, rules, wall time, load) is in ``table1-run.json``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from ..run import atomic_write
from ..sweep.execute import run_sweep
from ..sweep.spec import Sweep
from ..sweep.store import read_table
from .judge import INIT_FACTOR, PROPERTIES, Property, Verdict, entry, measured
from .plan import STORM_EVENTS, STORM_WINDOW, WINDOW_S, ZERO_ERROR_MIN_T, Kind, Table1Plan
from .worker import table1_execute

RUNS, TABLE, META = "runs", "table1.json", "table1-run.json"


@dataclass(frozen=True)
class Outcome:
    """What one invocation did."""

    document: dict
    runs: int
    computed: int
    errors: int
    wall_s: float
    workers: int


def rows_of(plan: Table1Plan, out: Path) -> list:
    """The rows of ``plan``'s runs found in ``out/runs``."""
    table = read_table(out / RUNS) if (out / RUNS).exists() else None
    keys = {r.key for r in plan.runs}
    return [r for r in table.to_pylist() if r["key"] in keys] if table is not None else []


def _errored(mech, rows: list) -> dict:
    """The entry of a mechanism some of whose runs are error rows (raised after every retry)."""
    from ..model.mechanisms import builtin
    bad = next(r for r in rows if r["status"] == "error")
    why = Property(Verdict.INCONCLUSIVE, f"a run failed after every retry: {bad['message']}").to_json()
    main = [r for r in rows if r["kind"] == Kind.MAIN.value and r["status"] != "error"]
    props = {k: why for k in PROPERTIES}
    return {"id": builtin(mech).id, "properties": props, "measured": measured(main) if main else {}}


def table1_document(plan: Table1Plan, rows: list) -> dict:
    """``{"mechanisms": [...]}`` from the rows (one entry per mechanism, in the plan's order)."""
    from ..model.closed_loop import build_closed_loop
    from ..model.mechanisms import builtin
    from ..model.scenario import scenario_from_dict
    out = []
    for mech in plan.mechanisms:
        mine = [r for r in rows if r["mechanism"] == mech]
        if len(mine) < len([r for r in plan.runs if r.mechanism == mech]) or any(r["status"] == "error" for r in mine):
            out.append(_errored(mech, mine) if mine else {"id": mech, "properties": {
                k: Property(Verdict.INCONCLUSIVE, "no rows: the runs were not computed").to_json()
                for k in PROPERTIES}, "measured": {}})
            continue
        cl = build_closed_loop(scenario_from_dict(plan.of(mech, Kind.MAIN)[0].scenario))
        out.append(entry(builtin(mech), mine, cl, plan.t_final, plan.init_t_final))
    return {"mechanisms": out}


def run_table1(plan: Table1Plan, out: Path, *, scheduler: str | None = None, workers: int | None = None,
               progress: bool = False, log=print) -> Outcome:
    """Compute the plan's runs not yet in ``out/runs``, judge them, write ``table1.json`` and ``table1-run.json``."""
    w0 = time.perf_counter()
    seeds = tuple(range(max(plan.seeds, plan.init_draws, 1)))
    sweep = Sweep(plan.name, plan.source, (), seeds, plan.solver, False, 1, plan.runs, ())
    res = run_sweep(sweep, json.dumps({"table1": plan.source}), out / RUNS, scheduler=scheduler, workers=workers,
                    progress=progress, task=table1_execute, log=log)
    rows = rows_of(plan, out)
    doc = table1_document(plan, rows)
    atomic_write(out / TABLE, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    wall = time.perf_counter() - w0
    meta = {"scenario": plan.source, "mechanisms": list(plan.mechanisms), "seeds": plan.seeds,
            "t_final_s": plan.t_final, "init_t_final_s": plan.init_t_final, "init_draws_per_kind": plan.init_draws,
            "window_s": WINDOW_S, "zero_error_min_t_s": ZERO_ERROR_MIN_T, "init_band_factor": INIT_FACTOR,
            "storm_rule": f"more than {STORM_EVENTS} jumps within {STORM_WINDOW:g} s end a run",
            "solver": plan.solver.as_dict(), "runs": len(plan.runs), "computed": res.computed, "errors": res.errors,
            "workers": res.workers, "wall_s": wall, "load_1min_at_end": os.getloadavg()[0],
            "cpu_s_of_rows": float(sum(r.get("cpu_s") or 0.0 for r in rows)),
            "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:   # a rerun (--force) keeps what the earlier invocations computed and how long they took
        earlier = json.loads((out / META).read_text(encoding="utf-8")).get("invocations", [])
    except (OSError, ValueError, AttributeError):
        earlier = []
    this = {k: meta[k] for k in ("computed", "errors", "workers", "wall_s", "load_1min_at_end", "at")}
    meta["invocations"] = (earlier if isinstance(earlier, list) else [])[-50:] + [this]
    atomic_write(out / META, json.dumps(meta, indent=1, allow_nan=False) + "\n")
    return Outcome(doc, len(plan.runs), res.computed, res.errors, wall, res.workers)
