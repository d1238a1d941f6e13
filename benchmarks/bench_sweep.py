"""Sweep throughput: the example sweep on a LocalCluster of 1 and of 2 worker processes, side by side.

    python benchmarks/bench_sweep.py [--sweep scenarios/sweep-fbar-delta.toml] [--workers 1 2]

Every run's compiled model is built first (a warm-up sweep into a scratch folder, so the timed
sweeps measure runs, not gcc: a machine builds each model once and keeps it in ``$ETDAC_CACHE``).
Then, for each worker count, a fresh folder, a fresh LocalCluster (one thread per worker), and the
wall time from submitting the runs to the last row written (cluster start-up reported apart).
Prints runs per second, the speed-up over the first worker count, the compiled models in the cache,
and the 1-minute load average before and after each measurement (the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def _so_count() -> int:
    from etdac.integrators.native import cache_dir
    return len(list(Path(cache_dir()).glob("*.so")))


def main() -> int:
    from etdac.sweep.execute import dask_client, run_sweep
    from etdac.sweep.spec import load_sweep
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", default="scenarios/sweep-fbar-delta.toml")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=1, help="measurements per worker count (best is reported)")
    ap.add_argument("--skip-warmup", action="store_true", help="the compile cache is known to be warm")
    args = ap.parse_args()
    sweep = load_sweep(args.sweep)
    text = Path(args.sweep).read_text(encoding="utf-8")
    tmp = Path(tempfile.mkdtemp(prefix="etdac-bench-sweep."))
    quiet = lambda *_: None  # noqa: E731
    try:
        before = _so_count()
        t0 = time.perf_counter()
        if not args.skip_warmup:
            run_sweep(sweep, text, tmp / "warm", workers=max(args.workers), log=quiet)
            print(f"warm-up: {len(sweep.runs)} runs, compiled models in the cache {before} -> {_so_count()} "
                  f"({time.perf_counter() - t0:.0f} s)")
        results = {}
        for n in args.workers:
            best = None
            for k in range(args.repeat):
                load0 = os.getloadavg()[0]
                s0 = time.perf_counter()
                with dask_client(None, n, sweep.retries) as client:
                    start = time.perf_counter() - s0
                    w0 = time.perf_counter()
                    res = run_sweep(sweep, text, tmp / f"w{n}-{k}", client=client, log=quiet)
                    wall = time.perf_counter() - w0
                load1 = os.getloadavg()[0]
                assert res.computed == len(sweep.runs) and res.errors == 0, res
                from etdac.sweep.store import read_table
                cpu = sum(r["cpu_s"] for r in read_table(tmp / f"w{n}-{k}").to_pylist())
                print(f"   CPU in the workers {cpu:.1f} s = {cpu / wall:.2f} cores busy on average")
                print(f"{n} worker(s), try {k + 1}: {wall:7.1f} s for {res.computed} runs = "
                      f"{res.computed / wall:6.3f} runs/s (cluster start {start:.1f} s; load {load0:.2f} -> {load1:.2f})")
                best = wall if best is None else min(best, wall)
            results[n] = best
        base = args.workers[0]
        for n in args.workers:
            print(f"workers {n}: best {results[n]:.1f} s, {len(sweep.runs) / results[n]:.3f} runs/s, "
                  f"speed-up over {base}: {results[base] / results[n]:.2f}x")
        print(f"cpu count {os.cpu_count()}, compiled models in the cache after: {_so_count()}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
