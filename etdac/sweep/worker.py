"""What a Dask worker does with one run: rebuild, simulate, (verify), measure -> one row.

The task is plain data (:class:`~etdac.sweep.spec.RunSpec`): the resolved
scenario in file form and the solver settings as a dict.  A verified run is
simulated and verified in one streaming pass (memory flat with the horizon);
every run that reaches t_final gets the window-trend columns.  The worker
rebuilds the closed loop from it; nothing CasADi is pickled.  The compiled
model comes from the worker machine's cache (``$ETDAC_CACHE``), so a structure
is built by gcc once per machine, not once per run.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .spec import RunSpec

#: Row status: the run reached t_final / ended early (storm, step underflow) / raised or lost its worker.
OK, ENDED_EARLY, ERROR = "ok", "ended_early", "error"


def _interval_stats(sol, n: int) -> tuple[list, list, list]:
    total, mins, means = [], [], []
    for i in range(n):
        gaps = np.diff(np.concatenate([[sol.t_start], sol.event_times(i)]))
        total.append(int(gaps.size))
        mins.append(float(gaps.min()) if gaps.size else math.nan)
        means.append(float(gaps.mean()) if gaps.size else math.nan)
    return total, mins, means


def error_summary(run, window: float) -> tuple[float, float, int]:
    """Max and RMS of ``|x_tilde|`` over the grid samples of the final ``window`` fraction of the horizon.

    ``x_tilde_i = x_i - rbar_i`` (the estimation error of Theorem 1, against the
    average of agent i's component), evaluated by the closed loop's own output
    Functions on the solver's grid samples (``sample_dt``).
    """
    sol, cl, sc = run.solution, run.closed_loop, run.scenario
    t0 = sol.t_end - window * (sol.t_end - sol.t_start)
    sel = sol.samples_t >= t0
    t, X = sol.samples_t[sel], sol.samples_x.reshape(sol.samples_t.size, -1)[sel]
    if t.size == 0:
        return math.nan, math.nan, 0
    phase = np.array([sc.phase_at(min(tt, sc.t_final)) for tt in t])
    xt = np.zeros((t.size, sc.n_agents))
    for k in np.unique(phase):
        m = phase == k
        xt[m] = cl.evaluate_outputs(int(k), t[m], X[m])["xtilde"]
    a = np.abs(xt)
    return float(a.max()), float(np.sqrt(np.mean(a ** 2))), int(t.size)


def _checks(report) -> dict:
    row = {}
    for c in report.checks:
        cid = c.id.replace(".", "_")
        row[f"check_{cid}_status"] = c.status.value
        row[f"check_{cid}_margin"] = math.nan if c.margin is None else float(c.margin)
    return row


def simulate_and_verify(sc, settings, window_s: float):
    """``(run, report)``: simulated and, in one streaming pass, verified (memory flat with the horizon).

    The compiled loop runs in 1 s segments, each verified at the Gauss-Lobatto
    nodes of its steps and dropped (:func:`etdac.streaming.simulate_verified`,
    what ``etdac verify SCENARIO.toml`` does); the run keeps its event log and
    grid samples only.  Without the compiled loop (``backend = "python"``, no C
    compiler) the run is simulated with dense output and verified whole.
    """
    from ..integrators.settings import Backend, Record
    from ..model.errors import InputError
    from ..run import run_scenario
    from ..streaming import simulate_verified
    from ..verification import VerifySettings, verify
    vs = VerifySettings(window_s=window_s)
    if settings.backend is not Backend.PYTHON:
        try:
            return simulate_verified(sc, settings, vs)
        except InputError as err:
            if err.field != "--backend":  # only "needs the compiled loop" falls back
                raise
    run = run_scenario(sc, settings.with_recording(Record.DENSE))
    return run, verify(run.solution, run.closed_loop, settings=vs)


def window_evidence(run, window_s: float):
    """The windows and limit verdicts of an unverified run, from its event log and grid samples.

    The same :class:`~etdac.verification.StreamVerifier` as ``etdac verify``
    on an event-log run (``windows.source == "grid"``): per-window max
    ``|x_tilde|`` on the ``sample_dt`` grid, exact broadcast counts and
    intervals from the event log.
    """
    from ..model.closed_loop import build_closed_loop
    from ..verification import StreamVerifier, VerifySettings
    v = StreamVerifier(run.closed_loop or build_closed_loop(run.scenario), VerifySettings(window_s=window_s))
    v.feed(run.solution)
    return v.report()


#: the limit checks whose verdicts are columns (``verdict_<id>``)
LIMIT_CHECKS = ("thm1.convergence", "thm1.gain_convergence", "thm2.uniform_over_time")


def trend_columns(report) -> dict:
    """Window-trend columns of a row from a verification report (units in the names; see store.UNITS).

    ``trend_xt_max_slope_per_s`` (with ``_lo``/``_hi``, the 95 % CI) is the
    Theil-Sen slope of the per-window ``max_i |x_tilde_i|`` over the windows
    the limit checks judge (after the last topology switch and its transient:
    :func:`etdac.verification.asymptotic.judged_windows`), NaN with fewer than
    3 of them; ``rate_final_window_per_agent_s`` is the broadcast rate in the
    last window the run covers at least half of (:func:`~etdac.verification.trend.fit`
    is the one slope estimator).
    """
    from ..verification.trend import fit
    ws = report.windows
    sel = np.array(report.get("thm1.convergence").judged_windows, dtype=int)
    out = {"window_s": float(ws.width) if ws is not None else math.nan,
           "windows_source": ws.source if ws is not None else "", "windows_judged": int(sel.size)}
    slope = lo = hi = math.nan
    if ws is not None and sel.size:
        _, s, ci = fit(ws.mid[sel], np.nanmax(ws.xt_max[sel], axis=1), report.settings.get("confidence", 0.95))
        if s is not None:
            slope, (lo, hi) = s, ci
    out.update(trend_xt_max_slope_per_s=slope, trend_xt_max_slope_lo_per_s=lo, trend_xt_max_slope_hi_per_s=hi)
    full = np.flatnonzero(ws.covered >= ws.width / 2) if ws is not None else np.zeros(0, int)
    out["rate_final_window_per_agent_s"] = float(np.mean(ws.rate[full[-1]])) if full.size else math.nan
    out["xt_max_final_window"] = float(np.nanmax(ws.xt_max[full[-1]])) if full.size else math.nan
    for cid in LIMIT_CHECKS:
        out[f"verdict_{cid.replace('.', '_')}"] = report.get(cid).status.value
    return out


def check_code(expected: str, here: str) -> None:
    """Refuse a run keyed by other code than this worker runs: its row would be reused by every rerun."""
    if expected != here:
        raise RuntimeError(f"this worker runs other etdac code (source digest {here}) than the client "
                           f"({expected or 'none'}): start the workers from the same etdac checkout")


def simulate_task(scenario: dict, solver: dict):
    """``(scenario, Run, wall0, cpu0)`` of one task's run (identify's candidates, table1's runs)."""
    from ..integrators.settings import SolverSettings
    from ..model.scenario import scenario_from_dict
    from ..run import run_scenario
    w0, c0 = time.perf_counter(), time.process_time()
    sc = scenario_from_dict(scenario)
    return sc, run_scenario(sc, SolverSettings.from_dict(solver)), w0, c0


def execute(spec: RunSpec) -> dict:
    """Run one sweep point on this process and return its row (raises on internal failures, for Dask to retry)."""
    from ..integrators.settings import SolverSettings
    from ..model.scenario import scenario_from_dict
    from ..run import run_scenario
    from .codeid import code_digest
    check_code(spec.code, code_digest())
    w0, c0 = time.perf_counter(), time.process_time()
    sc = scenario_from_dict(spec.scenario)
    settings = SolverSettings.from_dict(spec.solver)
    if spec.verify:
        run, report = simulate_and_verify(sc, settings, spec.window_s)
    else:
        run, report = run_scenario(sc, settings), None
    sol = run.solution
    from ..integrators.budget import ended
    n = sc.n_agents
    total, mins, means = _interval_stats(sol, n)
    horizon = sol.t_end - sol.t_start
    err_max, err_rms, err_n = error_summary(run, spec.error_window)
    row = {
        "key": spec.key, "point": spec.point, "seed": spec.seed,
        "status": OK if sol.termination.success else ENDED_EARLY,
        "termination": sol.termination.name,
        "message": "" if sol.termination.success else ended(sol),
        "t_end": float(sol.t_end), "backend": run.settings.backend.value,
        "jumps": int(len(sol.jumps)), "steps": int(sol.stats.steps),
        "total_i": total, "min_i": mins, "mean_interval_i": means,
        "broadcasts_per_agent": float(np.mean(total)),
        "broadcasts_per_agent_s": float(np.mean(total) / horizon) if horizon > 0 else math.nan,
        "min_interval": float(np.nanmin(mins)) if not all(math.isnan(m) for m in mins) else math.nan,
        "mean_interval": float(np.nanmean(means)) if not all(math.isnan(m) for m in means) else math.nan,
        "err_final_max": err_max, "err_final_rms": err_rms, "err_final_samples": err_n,
        "low_i": [math.nan] * n, "verified": False,
    }
    if sol.termination.success:
        if report is not None:
            if report.paper_bounds:   # low_i is the paper's law's bound (33): NaN for another mechanism
                row["low_i"] = [float(r.low) for r in report.table2]
            row["verified"] = True
            row.update(_checks(report))
        row.update(trend_columns(report if report is not None else window_evidence(run, spec.window_s)))
    row["wall_s"] = time.perf_counter() - w0
    row["cpu_s"] = time.process_time() - c0  # this process's CPU: wall_s / cpu_s > 1 means a shared core
    row["worker_pid"] = os.getpid()
    return row


def error_row(spec: RunSpec, message: str) -> dict:
    """The row of a run that raised or lost its worker after every retry."""
    return {"key": spec.key, "point": spec.point, "seed": spec.seed, "status": ERROR, "termination": "ERROR",
            "message": " ".join(message.split())[:2000], "verified": False}
