"""What a Dask worker does with one table1 run: simulate, take the windows and the limit rules -> one row.

The run is plain data (:class:`~etdac.table1.plan.Table1Run`).  The worker
simulates it on the loop :func:`etdac.run.run_scenario` chooses (the compiled
loop for every built-in), keeping the event log and the grid samples, and
feeds the run to the same :class:`~etdac.verification.StreamVerifier` as
``etdac verify`` on an event-log run (:func:`etdac.sweep.worker.window_evidence`):
per-window max ``|x_tilde|`` on the grid, exact broadcast counts and intervals
from the event log, and the rules of ``thm1.convergence`` and
``thm2.uniform_over_time`` (:mod:`etdac.verification.asymptotic`).  Nothing
there uses the paper's proof kernel, so it serves every mechanism.  The row
keeps the window series reduced over the agents (max ``|x_tilde|``, min
interval, mean rate), the two verdicts with their reasons, and what a run that
ended early ended on.  Every scalar column is finite in every row (a column
that is null in a whole part would get another type than in the next part):
what may be undefined lives in the window lists (the global minimum interval
is the minimum of ``w_min_interval``).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

#: The source files that determine a row (not the command, the judge or the report: editing those keeps rows).
SOURCES = {"packages": ("etdac.model", "etdac.integrators", "etdac.verification"),
           "files": (("etdac", "run.py"), ("etdac.table1", "worker.py"), ("etdac.sweep", "worker.py"))}

#: Row status (the sweep's): reached t_final / ended early (storm, budget).
OK, ENDED_EARLY = "ok", "ended_early"


def table1_code() -> str:
    """Digest of :data:`SOURCES`: part of every run key, and checked by the worker."""
    from ..sweep.codeid import code_digest
    return code_digest(**SOURCES)


def _floats(a) -> list:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(a, dtype=float)]


def _reduce(rows: np.ndarray, how) -> np.ndarray:
    """Per window over the agents, NaN where every agent is NaN (no warning)."""
    ok = np.isfinite(rows).any(1)
    out = np.full(rows.shape[0], np.nan)
    if ok.any():
        out[ok] = how(rows[ok], axis=1)
    return out


def storm_tail(sol, jumps: int) -> tuple[int, float]:
    """``(N, span)``: the last ``N = min(jumps, 1000)`` jumps took ``span`` seconds (an early end's evidence)."""
    from ..integrators.solution import EventLog
    log = sol.jumps
    t = log.t if isinstance(log, EventLog) else np.array([r.t for r in log], dtype=float)
    if t.size == 0:
        return 0, 0.0
    tail = t[-1000:]
    return int(tail.size), float(tail[-1] - tail[0])


def table1_execute(run) -> dict:
    """Simulate one run and return its row (raises on internal failures, for Dask to retry)."""
    from ..integrators.budget import ended
    from ..run import broadcasts
    from ..sweep.worker import check_code, simulate_task, window_evidence
    check_code(run.code, table1_code())
    sc, res, w0, c0 = simulate_task(run.scenario, run.solver)
    sol = res.solution
    n = sc.n_agents
    agents, _ = broadcasts(sol, n)
    rep = window_evidence(res, run.window_s)
    ws = rep.windows
    conv, uot = rep.get("thm1.convergence"), rep.get("thm2.uniform_over_time")
    tail_n, tail_span = storm_tail(sol, len(sol.jumps))
    row = {"key": run.key, "point": run.point, "seed": run.seed, "mechanism": run.mechanism, "kind": run.kind,
           "draw": run.draw, "status": OK if sol.termination.success else ENDED_EARLY,
           "termination": sol.termination.name, "message": "" if sol.termination.success else ended(sol),
           "t_final": float(sc.t_final), "t_end": float(sol.t_end), "jumps": int(len(sol.jumps)),
           "broadcasts": int(agents.size - n), "backend": res.settings.backend.value,
           "z0_sum": math.fsum(sc.z0), "c0_min": float(min(sc.c0)), "c_hat0_min": float(min(sc.c_hat0)),
           "tail_jumps": tail_n, "tail_span_s": tail_span,
           "w_start": _floats(ws.start), "w_covered": _floats(ws.covered),
           "w_xt_max": _floats(_reduce(ws.xt_max, np.nanmax)),
           "w_min_interval": _floats(_reduce(ws.min_interval, np.nanmin)),
           "w_rate": _floats(ws.rate.mean(1)), "w_judged": [int(k) for k in conv.details.get("windows_judged", [])],
           "conv_status": conv.status.value, "conv_reason": conv.reason,
           "uot_status": uot.status.value, "uot_reason": uot.reason}
    row["wall_s"] = time.perf_counter() - w0
    row["cpu_s"] = time.process_time() - c0
    row["worker_pid"] = os.getpid()
    return row
