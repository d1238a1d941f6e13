"""Whole-process time of the commands a user waits for, side by side with their targets (issues 13, 20).

    python benchmarks/bench_process.py                 # every target, best and median of 3 runs
    python benchmarks/bench_process.py --repeat 5 --only help events dense
    python benchmarks/bench_process.py --only dense dense-nosol verify-saved verify-replay   # the saved solution
    python benchmarks/bench_process.py --only events paper-full --ref /work/main   # against the previous tree

``--ref DIR`` runs every command also with the tree in DIR (its ``.venv``), the
two alternating run by run so that both see the same load, and prints the
ratio of their medians (previous / this: above 1 is faster now).

Each command runs as its own process (``python -m etdac.cli ...``) after one
warm-up run (so the compiled-model cache is warm, as a user's second run
is); wall time from ``perf_counter`` around the process, CPU time (user +
system, the process and the children it waited for, e.g. latexmk) and peak
resident memory from ``os.wait4``.  The machine's load average is printed
with every row: on a shared machine wall time is CPU time stretched by the
load, so compare CPU against the targets when the load is above the core
count.  ``paper`` also gives CPU and wall time per stage (simulate, write,
verify, report), measured in one process by timing the CLI's own stages.

Byte code: every process (this tree's and ``--ref``'s) runs with
``PYTHONPYCACHEPREFIX`` set to a folder of the scratch directory and without
``PYTHONDONTWRITEBYTECODE``, so the warm-up run compiles each module once, as
``pip install`` does for a user (it writes the ``.pyc`` files at install time)
and nothing is written into either tree.  A shell with
``PYTHONDONTWRITEBYTECODE=1`` and an editable install compiles every imported
module of etdac on every start instead (~0.2 s of ``simulate``'s CPU);
``--no-pyc`` measures that (the environment as it is).

No timed assertions anywhere: the numbers go to ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Case:
    """One command, its arguments (``{tmp}`` is the scratch folder) and its targets."""

    name: str
    argv: tuple[str, ...]
    wall_target: float | None
    rss_target_mb: float | None = None
    cpu_target: float | None = None


CASES = (
    Case("help", ("--help",), 0.4),
    # issue 20 item 6: <= 0.8 s on 2 idle cores (issue 13: 1.5 s); --force: each case writes its
    # folder again on every repeat (a complete run is not replaced without it)
    Case("events", ("simulate", "--out", "{tmp}/events", "--record", "events", "--quiet", "--force"), 0.8),
    Case("dense", ("simulate", "--out", "{tmp}/dense", "--quiet", "--force"), 3.0, 300.0),
    # the same without writing the dense solution (solution.npz, 114 MB): what saving it costs
    Case("dense-nosol", ("simulate", "--out", "{tmp}/dense-nosol", "--solution", "never", "--quiet", "--force"), 3.0, 300.0),
    # verify DIR from the saved solution, and by the replay path (no solution.npz)
    Case("verify-saved", ("verify", "{tmp}/dense", "--out", "{tmp}/v-saved"), None),
    Case("verify-replay", ("verify", "{tmp}/dense-nosol", "--out", "{tmp}/v-replay"), None),
    Case("async1k", ("simulate", "{tmp}/ring1k.toml", "--t-final", "0.2", "--backend", "async",
                     "--out", "{tmp}/a1k", "--quiet", "--force"), 6.0),
    Case("async10k", ("simulate", "{tmp}/ring10k.toml", "--t-final", "0.05", "--backend", "async",
                      "--out", "{tmp}/a10k", "--quiet", "--force"), 15.0),
    # issue 11: the 20 s run, without the long-horizon stage (measured on its own by bench_long.py)
    Case("paper", ("paper", "--out", "{tmp}/paper", "--long-horizon", "0", "--quiet", "--force"), None, None, 15.0),
    # issue 20 item 6: the whole default job, the 20 s run and the 300 s streaming-verified one, <= 30 s wall
    Case("paper-full", ("paper", "--out", "{tmp}/paper-full", "--quiet", "--force"), 30.0),
)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.1f}/{five:.1f}"


#: Environment of the measured processes (:func:`main` sets the byte-code cache, unless --no-pyc).
ENV: dict = dict(os.environ)


def run_once(argv: list[str], python: str = sys.executable) -> dict:
    """Wall, CPU (self + waited-for children) and peak RSS of one process."""
    if python != sys.executable:
        # the previous tree does not know --force, and refuses to re-make some of what it wrote itself
        # (issue 19 item 11): it writes a folder of its own, made afresh each time
        argv = [a for a in argv if a != "--force"]
        if "--out" in argv:
            k = argv.index("--out") + 1
            argv[k] += "-ref"
            shutil.rmtree(argv[k], ignore_errors=True)
    w0 = time.perf_counter()
    # -P: not the working directory first on sys.path, or both trees would import the etdac found there
    proc = subprocess.Popen([python, "-P", "-m", "etdac.cli", *argv],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - w0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):  # paper exits 3 when a required check fails; it still did all the work
        raise RuntimeError(f"{' '.join(argv)} exited {code}: {err.strip()[-400:]}")
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024.0}


_STAGE_PROBE = r"""
import json, os, sys, time
from etdac import progress
from etdac.cli import main

cpu, wall = {}, {}
def _cpu():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system
_stage, _sim = progress.Stages.stage, progress.Stages.simulation
def timed(inner):
    def wrapper(self, *args):
        import contextlib
        name = args[0] if inner is _stage else "simulate"
        @contextlib.contextmanager
        def cm():
            c0, w0 = _cpu(), time.perf_counter()
            with inner(self, *args) as value:
                yield value
            cpu[name] = cpu.get(name, 0.0) + _cpu() - c0
            wall[name] = wall.get(name, 0.0) + time.perf_counter() - w0
        return cm()
    return wrapper
progress.Stages.stage, progress.Stages.simulation = timed(_stage), timed(_sim)
c0, w0 = _cpu(), time.perf_counter()
code = main(sys.argv[1:])
print(json.dumps({"cpu": cpu, "wall": wall, "total_cpu": _cpu() - c0, "total_wall": time.perf_counter() - w0}))
"""


def paper_stages(tmp: str) -> dict:
    """CPU and wall seconds per stage of ``etdac paper``, the imports included in the total."""
    out = subprocess.run([sys.executable, "-c", _STAGE_PROBE, "paper", "--out", f"{tmp}/paper-stages", "--long-horizon", "0", "--quiet",
                          "--force"],
                         capture_output=True, text=True, check=False, env=ENV)
    if out.returncode not in (0, 3):
        raise RuntimeError(f"paper exited {out.returncode}: {out.stderr.strip()[-400:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def prepare(tmp: str, names: set[str]) -> None:
    for name, folder, extra in (("verify-saved", "dense", ()), ("verify-replay", "dense-nosol", ("--solution", "never"))):
        if name in names:  # the folders the verify cases read
            subprocess.run([sys.executable, "-m", "etdac.cli", "simulate", "--out", f"{tmp}/{folder}", *extra,
                            "--quiet", "--force"], check=True, stdout=subprocess.DEVNULL)
    for n, name in ((1000, "async1k"), (10000, "async10k")):
        if name in names:
            subprocess.run([sys.executable, "-m", "etdac.cli", "scenario", "generate", "--agents", str(n),
                            "--graph", "ring-lattice", "--degree", "6", "--out", f"{tmp}/ring{n // 1000}k.toml"],
                           check=True, stdout=subprocess.DEVNULL)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per command after one warm-up (default 3)")
    ap.add_argument("--only", nargs="+", choices=[c.name for c in CASES], help="a subset of the commands")
    ap.add_argument("--ref", metavar="DIR", help="also run every command with the tree in DIR (DIR/.venv/bin/python), "
                                                 "alternating with this one, e.g. /work/main")
    ap.add_argument("--no-pyc", action="store_true", help="keep the environment's byte-code setting "
                                                            "(PYTHONDONTWRITEBYTECODE=1: every module compiled on every start)")
    args = ap.parse_args()
    ref = None
    if args.ref:
        ref = str(Path(args.ref, ".venv", "bin", "python"))
        if not os.access(ref, os.X_OK):
            ap.error(f"--ref: {ref} is not an executable interpreter (the tree needs its own .venv)")
    cases = [c for c in CASES if not args.only or c.name in args.only]
    print(f"{os.cpu_count()} cores; python {sys.version.split()[0]}; ETDAC_CACHE={os.environ.get('ETDAC_CACHE', '~/.cache/etdac')}")
    with tempfile.TemporaryDirectory(prefix="etdac-bench-") as tmp:
        if not args.no_pyc:
            ENV.pop("PYTHONDONTWRITEBYTECODE", None)
            ENV["PYTHONPYCACHEPREFIX"] = str(Path(tmp, "pycache"))
        said = os.environ.get("PYTHONDONTWRITEBYTECODE", "")
        print("byte code: " + (f"as the environment says (PYTHONDONTWRITEBYTECODE={said!r})" if args.no_pyc
                               else "compiled by the warm-up run (PYTHONPYCACHEPREFIX in the scratch folder)"))
        print(f"{'command':<13} {'target':>14} {'wall best':>10} {'wall med':>9} {'CPU med':>8} {'peak RSS':>9}  "
              f"{'load 1/5 min':>12}  met (wall | CPU)")
        prepare(tmp, {c.name for c in cases})
        for c in cases:
            argv = [a.replace("{tmp}", tmp) for a in c.argv]
            run_once(argv)  # warm-up: compiled-model cache and page cache
            if ref:
                run_once(argv, ref)
            before = load()
            runs, ref_runs = [], []
            for _ in range(args.repeat):   # alternating, so that both trees see the same load
                if ref:
                    ref_runs.append(run_once(argv, ref))
                runs.append(run_once(argv))
            walls, cpus = [r["wall"] for r in runs], [r["cpu"] for r in runs]
            rss = max(r["rss_mb"] for r in runs)
            target = []
            if c.wall_target is not None:
                target.append(f"<= {c.wall_target:g} s")
            if c.cpu_target is not None:
                target.append(f"CPU <= {c.cpu_target:g} s")
            if c.rss_target_mb is not None:
                target.append(f"{c.rss_target_mb:g} MB")
            limit = c.wall_target if c.wall_target is not None else c.cpu_target
            met_wall = "-" if c.wall_target is None else ("yes" if min(walls) <= c.wall_target else "no")
            met_cpu = "-" if limit is None else ("yes" if statistics.median(cpus) <= limit else "no")
            if c.rss_target_mb is not None and rss > c.rss_target_mb:
                met_wall, met_cpu = met_wall + " (RSS no)", met_cpu + " (RSS no)"
            print(f"{c.name:<13} {', '.join(target):>14} {min(walls):9.2f}s {statistics.median(walls):8.2f}s "
                  f"{statistics.median(cpus):7.2f}s {rss:7.0f}MB  {before + ' -> ' + load():>12}  "
                  f"{met_wall} | {met_cpu}")
            if ref_runs:
                rw, rc = statistics.median(r["wall"] for r in ref_runs), statistics.median(r["cpu"] for r in ref_runs)
                print(f"{'  previous':<13} {'':>14} {min(r['wall'] for r in ref_runs):9.2f}s {rw:8.2f}s {rc:7.2f}s "
                      f"{max(r['rss_mb'] for r in ref_runs):7.0f}MB  previous / this: wall "
                      f"{rw / statistics.median(walls):.2f}x, CPU {rc / statistics.median(cpus):.2f}x")
            sys.stdout.flush()
        if "paper" in {c.name for c in cases}:
            st = paper_stages(tmp)
            print(f"\netdac paper by stage (one run, load {load()}): CPU / wall [s]")
            for name in st["cpu"]:
                print(f"  {name:<9} {st['cpu'][name]:6.2f} / {st['wall'][name]:6.2f}")
            rest_cpu = st["total_cpu"] - sum(st["cpu"].values())
            rest_wall = st["total_wall"] - sum(st["wall"].values())
            print(f"  {'other':<9} {rest_cpu:6.2f} / {rest_wall:6.2f}   (argument parsing, scenario, imports "
                  "after the interpreter start)")
            print(f"  {'total':<9} {st['total_cpu']:6.2f} / {st['total_wall']:6.2f}   (in process; add ~0.1 s "
                  "of interpreter start-up)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
