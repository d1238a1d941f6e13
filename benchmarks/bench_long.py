"""Streaming verification of long paper runs against the same simulation alone.

    python benchmarks/bench_long.py --t-final 300 1000 [--json long.json] [--out DIR]

For each horizon T, two child processes run the same segmented simulation
(compiled loop, 1 s segments, DP5, rtol = atol = 1e-12): *sim* drops every
segment after counting its events; *verify* feeds every segment to the
streaming verifier (every check, the proof steps (17)-(25) at the 5
Gauss-Lobatto nodes of every step, the windowed evidence) and writes
``verification.json`` and ``windows.npz`` to ``DIR/T``.  Printed per horizon:
wall time of each, their ratio (budget: <= 3), the verifying child's peak RSS
(budget: <= 1 GB) and the limit verdicts with their reasons.  Report the
machine load (``uptime``) with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path


def _child(mode: str, T: float, out: str) -> None:
    from etdac.integrators.hybrid import SolverSettings
    from etdac.integrators.segments import simulate_segments
    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    cl = build_closed_loop(paper_scenario().with_t_final(T))
    settings = SolverSettings()
    if mode == "sim":
        list(simulate_segments(cl.system, settings, 0.05))      # warm: build or load the compiled loop
        w0, c0 = time.perf_counter(), time.process_time()
        jumps = steps = 0
        for seg in simulate_segments(cl.system, settings, 1.0):
            jumps += len(seg.jumps)
            steps += seg.n_steps
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        print(json.dumps({"wall": wall, "cpu": cpu, "jumps": jumps, "steps": steps}))
        return
    from etdac.streaming import write_verification
    from etdac.verification import verify_stream
    from etdac.verification.kernel import check_kernel
    list(simulate_segments(cl.system, settings, 0.05))
    check_kernel(cl)                                             # warm: build or load the check kernel
    w0, c0 = time.perf_counter(), time.process_time()
    rep = verify_stream(cl, settings, segment=1.0)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    write_verification(Path(out), rep)
    limits = {cid: {"status": rep.get(cid).status.value, "reason": rep.get(cid).reason}
              for cid in ("thm1.convergence", "thm1.gain_convergence", "thm2.uniform_over_time")}
    print(json.dumps({"wall": wall, "cpu": cpu, "jumps": rep.run.jumps, "steps": rep.run.steps,
                      "statuses": {c.id: c.status.value for c in rep.checks}, "limits": limits}))


def _run_child(mode: str, T: float, out: Path) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = subprocess.run([sys.executable, __file__, "--child", mode, str(T), str(out)], capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} child failed: {proc.stderr.strip()[-2000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # ru_maxrss of RUSAGE_CHILDREN is the largest child so far (kB); children run one at a time
    res["peak_rss_mb"] = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--t-final", type=float, nargs="+", default=[300.0, 1000.0])
    p.add_argument("--out", default="out/bench_long")
    p.add_argument("--json", default=None)
    p.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        _child(a.child[0], float(a.child[1]), a.child[2])
        return 0
    load = os.getloadavg()
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)")
    rows = []
    for T in a.t_final:
        out = Path(a.out) / f"{T:g}"
        out.mkdir(parents=True, exist_ok=True)
        sim = _run_child("sim", T, out)
        ver = _run_child("verify", T, out)
        row = {"T": T, "sim_wall": sim["wall"], "verify_wall": ver["wall"], "ratio": ver["wall"] / sim["wall"],
               "sim_cpu": sim.get("cpu"), "verify_cpu": ver.get("cpu"),
               "peak_rss_mb": ver["peak_rss_mb"], "jumps": ver["jumps"], "steps": ver["steps"],
               "limits": ver["limits"], "statuses": ver["statuses"], "load_after": os.getloadavg()[0]}
        rows.append(row)
        print(f"T = {T:g} s: {row['steps']} steps, {row['jumps']} jumps; simulation alone {sim['wall']:.1f} s, "
              f"simulated + verified {ver['wall']:.1f} s, ratio {row['ratio']:.2f} (budget 3; CPU "
              f"{sim.get('cpu', float('nan')):.1f} s and {ver.get('cpu', float('nan')):.1f} s), peak RSS "
              f"{row['peak_rss_mb']:.0f} MB (budget 1024); load {row['load_after']:.2f}")
        for cid, v in row["limits"].items():
            print(f"  {cid}: {v['status']}  {v['reason']}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
