"""Running a sweep on Dask distributed: a LocalCluster by default, or an existing scheduler.

The runs not yet in the table are submitted as independent tasks (the run
key is the Dask key, so a resubmitted run is the same task); rows are
written in Parquet parts as the futures complete.  A task that raises is
retried ``retries`` times by Dask; a task whose worker dies is rescheduled by
the scheduler up to ``distributed.scheduler.allowed-failures`` times (set to
``retries + 1`` on our LocalCluster); after that the run becomes an error
row, never a missing one.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..model.errors import InputError
from .spec import RunSpec, Sweep
from .store import ResultStore, value_columns, write_csv
from .worker import ERROR, error_row, execute


@dataclass(frozen=True)
class SweepOutcome:
    """What one invocation of a sweep did."""

    total: int          # runs in the sweep
    skipped: int        # already in the table
    computed: int       # rows written by this invocation
    errors: int         # of which error rows
    wall_s: float
    workers: int
    dashboard: str | None


class Progress:
    """``k / N runs`` on one line of stderr; silent when stderr is not a terminal or ``CI`` is set."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.done, self.t0 = total, enabled, 0, time.perf_counter()

    def update(self, errors: int) -> None:
        self.done += 1
        if self.enabled:
            frac = self.done / max(self.total, 1)
            sys.stderr.write(f"\r  [{'#' * int(30 * frac):<30}] {self.done}/{self.total} runs, {errors} errors "
                             f"({time.perf_counter() - self.t0:6.1f} s)")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.done:
            sys.stderr.write("\n")


def progress_wanted(quiet: bool) -> bool:
    return not quiet and sys.stderr.isatty() and not os.environ.get("CI")


def check_scheduler(address: str) -> str:
    """A scheduler address must be ``tcp://HOST:PORT`` (or ``tls://``); anything else is bad input."""
    import re
    if not re.fullmatch(r"(tcp|tls)://[A-Za-z0-9.\-\[\]:]+:[0-9]{1,5}", address or ""):
        raise InputError("--scheduler", f"{address!r} is not an address of the form tcp://HOST:PORT",
                         "give the address dask scheduler printed, e.g. tcp://127.0.0.1:8786")
    return address


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None, retries: int):
    """A ``distributed.Client``: to ``scheduler`` or to a new LocalCluster (one process per worker, one thread each)."""
    import dask
    from distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            client = Client(check_scheduler(scheduler), timeout="20s")
        except OSError as err:
            raise InputError("--scheduler", f"cannot connect to {scheduler}: {' '.join(str(err).split())[:200]}",
                             "start it with `dask scheduler` and check the address") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.scheduler.allowed-failures": retries + 1}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        try:
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


def _dashboard(client) -> str | None:
    try:
        return client.dashboard_link
    except Exception:  # noqa: BLE001 - no bokeh: the dashboard is simply not served
        return None


def _row(spec: RunSpec, row: dict) -> dict:
    return {**row, **value_columns(spec.values)}


def run_sweep(sweep: Sweep, source_text: str, out: Path, *, scheduler: str | None = None,
              workers: int | None = None, retry_errors: bool = False, csv: bool = False,
              progress: bool = False, client=None, log=print, task=execute) -> SweepOutcome:
    """Compute every run of ``sweep`` not yet in ``out``'s table; returns what was done.

    KeyboardInterrupt: rows already received are written, pending tasks are
    cancelled and the cluster is shut down before the interrupt propagates.
    ``client``: an existing ``distributed.Client`` to use (and leave open)
    instead of connecting to ``scheduler`` or starting a LocalCluster.
    ``task``: what a worker does with one run (default the sweep's
    :func:`~.worker.execute`; ``etdac identify`` passes its own), returning the row.
    """
    store = ResultStore(out)
    store.prepare(sweep, source_text)
    done = store.keys(include_errors=not retry_errors)
    # seed-major order: the first tasks the workers pick up are different parameter points (a worker
    # that needs a model another one is building waits on the cache's build lock, then loads it)
    seed_rank = {s: k for k, s in enumerate(sweep.seeds)}
    todo = sorted((r for r in sweep.runs if r.key not in done), key=lambda r: (seed_rank[r.seed], r.point))
    w0 = time.perf_counter()
    computed = errors = 0
    dashboard, n_workers = None, 0
    if todo:
        from distributed import as_completed
        with (contextlib.nullcontext(client) if client is not None
              else dask_client(scheduler, workers, sweep.retries)) as client:
            dashboard = _dashboard(client)
            n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
            log(f"sweep {sweep.name}: {len(todo)} of {len(sweep.runs)} runs to compute on {n_workers} workers"
                + (f"; dashboard {dashboard}" if dashboard else ""))
            futures = {client.submit(task, spec, key=f"etdac-run-{spec.key}", retries=sweep.retries, pure=False):
                       spec for spec in todo}
            bar = Progress(len(todo), progress)
            try:
                for fut in as_completed(futures):
                    spec = futures[fut]
                    if fut.status == "finished":
                        row = fut.result()
                    else:
                        exc = fut.exception()
                        row = error_row(spec, f"{type(exc).__name__}: {exc}")
                    errors += row["status"] == ERROR
                    store.add(_row(spec, row))
                    computed += 1
                    bar.update(errors)
                    fut.release()
            finally:
                bar.close()
                store.flush()
                for fut in futures:
                    if not fut.done():
                        fut.cancel()
    else:
        log(f"sweep {sweep.name}: all {len(sweep.runs)} runs are in {out}; nothing to compute")
    store.compact()
    if csv:
        table = store.read()
        if table is not None:
            write_csv(table, out / "results.csv")
    return SweepOutcome(len(sweep.runs), len(sweep.runs) - len(todo), computed, errors,
                        time.perf_counter() - w0, n_workers, dashboard)
