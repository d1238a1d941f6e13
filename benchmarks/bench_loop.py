"""The compiled loop on a long paper run: this tree against an earlier commit, side by side.

    python benchmarks/bench_loop.py [--t-final 1000] [--baseline b943752] [--repeat 1]

Each run is its own child process: the paper scenario over ``--t-final``
seconds through the compiled loop (DP5, rtol = atol = 1e-12, the event log and
the 1 ms grid samples: what ``etdac simulate --record events`` runs), after a
0.05 s warm-up run that builds or loads the compiled model.  The baseline is
the package as it was at ``--baseline`` (extracted with ``git archive`` into a
temporary folder, laid out as the installed package, and imported from there;
its compiled model is built in the child, once per cache).  Runs alternate
baseline, this tree, baseline, ... so a change of machine load hits both.

Printed per run: the loop's wall time (the C call, ``stats.wall_time``), the
CPU time of the simulating thread, steps and jumps; then the ratios of the
medians, and how far the two event sequences agree (they part once round-off
differences are amplified by the closed loop: docs/simulator.md).  The load average is
printed at start and end: report it with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: The last commit before the loop work of issue 13 item 4 (lazy samples, one indicator per bracket, -O2).
DEFAULT_BASELINE = "b943752"
#: Where each top-level folder of the repository goes in the installed package (pyproject's package-dir).
LAYOUT = {"etdac": "etdac", "model": "etdac/model", "integrators": "etdac/integrators",
          "verification": "etdac/verification", "reports": "etdac/reports"}


def _child(T: float, events_out: str) -> None:
    import numpy as np

    import etdac
    from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    try:
        from etdac.integrators.settings import Recording
        settings = SolverSettings(backend=Backend.NATIVE, recording=Recording(Record.EVENTS, sample_dt=1e-3))
    except ImportError:  # a baseline from before the settings were grouped (3700c98)
        settings = SolverSettings(backend=Backend.NATIVE, record=Record.EVENTS, sample_dt=1e-3)
    simulate(build_closed_loop(paper_scenario().with_t_final(0.05)).system, settings)  # build or load
    system = build_closed_loop(paper_scenario().with_t_final(T)).system
    c0 = time.thread_time()
    sol = simulate(system, settings)
    cpu = time.thread_time() - c0
    log = sol.jumps
    np.savez(events_out, t=log.t, offsets=log.offsets, guards=log.guards)
    print(json.dumps({"package": etdac.__file__, "loop_wall": sol.stats.wall_time, "cpu": cpu,
                      "steps": sol.stats.steps, "jumps": sol.stats.jumps, "t_end": sol.t_end,
                      "termination": sol.termination.name}))


def _baseline_tree(rev: str, dest: Path) -> Path:
    """The package at ``rev`` laid out as installed, under ``dest``; returns the folder to import from."""
    archive = dest / "src.tar"
    with open(archive, "wb") as fh:
        subprocess.run(["git", "-C", str(REPO), "archive", rev], stdout=fh, check=True)
    src = dest / "src"
    with tarfile.open(archive) as tar:
        tar.extractall(src, filter="data")
    pkg = dest / "pkg"
    for top, where in LAYOUT.items():
        if (src / top).is_dir():
            shutil.copytree(src / top, pkg / where, dirs_exist_ok=True)
    return pkg


def _run(T: float, pythonpath: Path | None, events_out: Path) -> dict:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    proc = subprocess.run([sys.executable, __file__, "--child", str(T), str(events_out)], capture_output=True,
                          text=True, env=env, check=False, cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        raise RuntimeError(f"child failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _agreement(a: Path, b: Path) -> dict:
    """How far two event logs agree: the identical prefix (same agents in the same jumps, its length and the
    time of its last jump [s]) and, on it, the first time the two times differ by more than 1e-12 and 1e-9 s."""
    import numpy as np
    A, B = np.load(a), np.load(b)
    n = 0
    for k in range(min(A["t"].size, B["t"].size)):
        fa = A["guards"][A["offsets"][k]:A["offsets"][k + 1]]
        fb = B["guards"][B["offsets"][k]:B["offsets"][k + 1]]
        if fa.size != fb.size or (fa != fb).any():
            break
        n += 1
    d = np.abs(A["t"][:n] - B["t"][:n])
    out = {"prefix": n, "prefix_until": float(A["t"][n - 1]) if n else 0.0}
    for tol in (1e-12, 1e-9):
        over = np.flatnonzero(d > tol)
        out[tol] = float(A["t"][over[0]]) if over.size else out["prefix_until"]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--t-final", type=float, default=1000.0)
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision to compare against")
    p.add_argument("--repeat", type=int, default=1, help="runs of each (alternating)")
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        _child(float(a.child[0]), a.child[1])
        return 0
    load = os.getloadavg()
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)")
    rows: dict[str, list[dict]] = {"baseline": [], "this tree": []}
    with tempfile.TemporaryDirectory(prefix="bench_loop_") as tmp:
        pkg = _baseline_tree(a.baseline, Path(tmp))
        ev = {"baseline": Path(tmp, "baseline.npz"), "this tree": Path(tmp, "new.npz")}
        for _ in range(a.repeat):
            for name, path in (("baseline", pkg), ("this tree", None)):
                r = _run(a.t_final, path, ev[name])
                rows[name].append(r)
                print(f"{name:9s} ({a.baseline if path else 'HEAD'}): loop {r['loop_wall']:.2f} s wall, "
                      f"{r['cpu']:.2f} s CPU; {r['steps']} steps, {r['jumps']} jumps, t_end {r['t_end']:g} s "
                      f"({r['termination']}); load {os.getloadavg()[0]:.2f}  [{r['package']}]")
        agree = _agreement(ev["baseline"], ev["this tree"])
    med = {k: {f: statistics.median(r[f] for r in v) for f in ("loop_wall", "cpu")} for k, v in rows.items()}
    print(f"paper scenario, {a.t_final:g} s, medians of {a.repeat}: baseline loop {med['baseline']['loop_wall']:.2f} s "
          f"wall / {med['baseline']['cpu']:.2f} s CPU, this tree {med['this tree']['loop_wall']:.2f} s wall / "
          f"{med['this tree']['cpu']:.2f} s CPU")
    print(f"ratio baseline / this tree: loop wall {med['baseline']['loop_wall'] / med['this tree']['loop_wall']:.2f}, "
          f"CPU {med['baseline']['cpu'] / med['this tree']['cpu']:.2f}")
    print(f"event logs: the same agents in the same order for the first {agree['prefix']} jumps (until "
          f"t = {agree['prefix_until']:.4f} s); jump times within 1e-12 s until t = {agree[1e-12]:.4f} s, within "
          f"1e-9 s until t = {agree[1e-9]:.4f} s (the closed loop amplifies round-off: docs/simulator.md)")
    load = os.getloadavg()
    print(f"load average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
