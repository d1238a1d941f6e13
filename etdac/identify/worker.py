"""What a Dask worker does with one identify run: simulate one candidate on one seed -> Table 2 per horizon.

The run is plain data (:class:`~etdac.identify.spec.IdentifyRun`); the
worker resolves the scenario and simulates it on the loop the solver dict
names (:data:`etdac.identify.spec.BACKEND`: the asynchronous kernel, whose
one library serves every graph), keeping the event log, the states at the
jumps and a ``sample_dt`` grid, which is all Table 2 needs
(:mod:`.table2`).  Table 2 is taken on the prefix of the run up to each
horizon of ``unknowns.t_final``: one run serves every horizon.
"""

from __future__ import annotations

import json
import os
import time

from .table2 import table2_at

#: The source files that determine a row: the model and the integrators, the run, this worker and Table 2
#: (not the commands or the report, so editing those keeps the rows; :func:`etdac.sweep.codeid.code_digest`).
SOURCES = {"packages": ("etdac.model", "etdac.integrators"),
           "files": (("etdac", "run.py"), ("etdac.identify", "worker.py"), ("etdac.identify", "table2.py"),
                     ("etdac.identify", "graphs.py"))}


def identify_code() -> str:
    """Digest of :data:`SOURCES`: part of every run key, and checked by the worker."""
    from ..sweep.codeid import code_digest
    return code_digest(**SOURCES)


#: Row status (the sweep's): reached t_final / ended early (storm, step underflow).
OK, ENDED_EARLY = "ok", "ended_early"


def identify_execute(run) -> dict:
    """Simulate one candidate on one seed and return its row (raises on internal failures, for Dask to retry)."""
    from ..sweep.worker import check_code, simulate_task
    check_code(run.code, identify_code())
    sc, res, w0, c0 = simulate_task(run.scenario, run.solver)
    sol = res.solution
    row = {"key": run.key, "point": run.point, "seed": run.seed, "cid": run.cid,
           "status": OK if sol.termination.success else ENDED_EARLY, "termination": sol.termination.name,
           "message": "" if sol.termination.success else sol.termination.value,
           "t_end": float(sol.t_end), "backend": res.settings.backend.value, "jumps": int(len(sol.jumps))}
    if sol.termination.success:
        tables = {str(h): t.as_row() for h, t in zip(run.horizons, table2_at(sol, sc, run.horizons))}
        row["table2_json"] = json.dumps(tables, allow_nan=True)
        row.update(tables[str(run.horizons[-1])])
    row["wall_s"] = time.perf_counter() - w0
    row["cpu_s"] = time.process_time() - c0
    row["worker_pid"] = os.getpid()
    return row
