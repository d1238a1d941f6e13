"""A sweep on a hand-started Dask cluster on localhost: same rows as the LocalCluster, and a killed worker.

    python benchmarks/sweep_cluster.py --reference out/sweep [--sweep scenarios/sweep-fbar-delta.toml]

1. Starts ``dask scheduler`` and two ``dask worker`` processes (one thread each, no nanny, 127.0.0.1 only),
   runs ``etdac sweep --scheduler`` into a fresh folder and compares every row with the ``--reference``
   folder (a LocalCluster run of the same sweep): same keys, same numbers (all columns except the wall
   time and the worker's process id).
2. Into another fresh folder: starts the sweep, kills one worker process (SIGKILL) once a few rows are
   in the table, lets the sweep finish on the other worker, checks every run has a row, then reruns the
   sweep and checks that it computes nothing.

Prints one line per finding; exit code 0 when all hold.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
IGNORE = {"wall_s", "cpu_s", "worker_pid"}


def _rows(folder: Path) -> dict:
    from etdac.sweep.store import read_table
    t = read_table(folder)
    return {} if t is None else {r["key"]: r for r in t.to_pylist()}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def compare(ref: dict, got: dict) -> tuple[bool, str]:
    if set(ref) != set(got):
        return False, f"keys differ: {len(set(ref) - set(got))} only in the reference, {len(set(got) - set(ref))} only here"
    diffs = [(k, c) for k in ref for c in set(ref[k]) | set(got[k]) - IGNORE
             if c not in IGNORE and not _same(ref[k].get(c), got[k].get(c))]
    if diffs:
        return False, f"{len(diffs)} differing cells, e.g. {diffs[0]}"
    return True, f"{len(ref)} rows, identical keys and numbers (all columns but {', '.join(sorted(IGNORE))})"


class Cluster:
    """``dask scheduler`` + workers on 127.0.0.1, started and stopped by us (by process id)."""

    def __init__(self, workers: int, tmp: Path) -> None:
        self.tmp, self.procs, self.workers = tmp, [], []
        sched_file = tmp / "scheduler.json"
        log = open(tmp / "scheduler.log", "w")
        self.procs.append(subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                            "--dashboard-address", "127.0.0.1:0", "--scheduler-file",
                                            str(sched_file)], stdout=log, stderr=log))
        for _ in range(200):
            if sched_file.exists() and sched_file.stat().st_size > 0:
                break
            time.sleep(0.1)
        import json
        self.address = json.loads(sched_file.read_text())["address"]
        for k in range(workers):
            wlog = open(tmp / f"worker{k}.log", "w")
            p = subprocess.Popen([str(BIN / "dask"), "worker", "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                  "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)],
                                 stdout=wlog, stderr=wlog)
            self.procs.append(p)
            self.workers.append(p)
        from distributed import Client
        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(workers, timeout=60)

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _sweep_cmd(sweep: str, out: Path, address: str) -> list[str]:
    return [str(BIN / "etdac"), "sweep", sweep, "--out", str(out), "--scheduler", address, "--no-report", "--quiet"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", default="scenarios/sweep-fbar-delta.toml")
    ap.add_argument("--reference", required=True, help="folder of a LocalCluster run of the same sweep")
    ap.add_argument("--kill-after-rows", type=int, default=20, help="kill a worker once this many rows are written")
    args = ap.parse_args()
    ref = _rows(Path(args.reference))
    tmp = Path(tempfile.mkdtemp(prefix="etdac-sweep-cluster."))
    ok = True
    print(f"load before: {os.getloadavg()}")
    cluster = Cluster(2, tmp)
    try:
        print(f"scheduler {cluster.address}, workers pids {[p.pid for p in cluster.workers]}")
        t0 = time.perf_counter()
        subprocess.run(_sweep_cmd(args.sweep, tmp / "ext", cluster.address), check=True)
        same, msg = compare(ref, _rows(tmp / "ext"))
        ok &= same
        print(f"[{'ok' if same else 'FAIL'}] external scheduler vs LocalCluster: {msg} ({time.perf_counter() - t0:.0f} s)")

        t0 = time.perf_counter()
        proc = subprocess.Popen(_sweep_cmd(args.sweep, tmp / "kill", cluster.address))
        victim = cluster.workers[0]
        while proc.poll() is None and len(_rows(tmp / "kill")) < args.kill_after_rows:
            time.sleep(0.5)
        n_at_kill = len(_rows(tmp / "kill"))
        os.kill(victim.pid, signal.SIGKILL)
        print(f"killed worker pid {victim.pid} (SIGKILL) with {n_at_kill} rows in the table")
        rc = proc.wait()
        got = _rows(tmp / "kill")
        status = {s: sum(r["status"] == s for r in got.values()) for s in ("ok", "ended_early", "error")}
        complete = set(got) == set(ref) and rc == 0
        ok &= complete
        print(f"[{'ok' if complete else 'FAIL'}] after the kill: exit {rc}, {len(got)} rows of {len(ref)}, "
              f"status {status} ({time.perf_counter() - t0:.0f} s)")
        same, msg = compare(ref, got)
        ok &= same
        print(f"[{'ok' if same else 'FAIL'}] killed-worker sweep vs LocalCluster: {msg}")
        again = subprocess.run(_sweep_cmd(args.sweep, tmp / "kill", cluster.address), capture_output=True, text=True)
        nothing = "0 computed" in again.stdout and again.returncode == 0
        ok &= nothing
        print(f"[{'ok' if nothing else 'FAIL'}] rerun: {again.stdout.strip().splitlines()[-1]}")
    finally:
        cluster.stop()
        print(f"load after: {os.getloadavg()}")
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
