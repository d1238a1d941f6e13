"""Scale: wall time per event against the number of agents (issue 5, goal 2).

For each size ``n`` (``--sizes``) a scenario is generated with
:func:`etdac.model.generate.generate_scenario` (paper-like parameters, ring
lattice or random geometric graph of average degree ``--degree``) and
simulated over a short horizon by each method:

* ``global/<backend>``: :func:`etdac.integrators.hybrid.simulate` on the global
  closed loop (``--backend``, default native: CasADi-generated C compiled with
  gcc), plus the Python loop for ``--python-sizes``;
* ``async``: :func:`etdac.integrators.async_dac.simulate_async` (the
  event-driven integrator), when that module can be imported.

Every measurement runs in its own subprocess, so ``ru_maxrss`` is the peak
resident memory of that run alone (``peak MB``); ``child MB`` is the largest
peak of that run's own subprocesses (the C compiler when it builds; a process
forked late from a large parent also reports the parent's size, so read it
as an upper bound).  ``cold`` is the start-up (scenario, model,
compiled code) with an empty ``ETDAC_CACHE``; ``warm`` a second start-up with
the cache the cold run filled.  ``wall`` is the simulate call alone,
``per event`` is wall / broadcasts (agent firings after t = 0; the n initial
broadcasts at t = 0 are not counted), ``ratio`` is per event over the same
method's value at n = 100, and the goal is ``ratio <= 2``.

Sizes whose start-up or run would exceed ``--max-build`` / ``--max-run``
seconds by extrapolation from the smaller sizes (a power law through the last
two measured sizes) are skipped with the estimate, and every subprocess has a
hard time limit, so the benchmark never hangs.  The global model is one
expression graph over all agents: its generated C grows linearly with n
(about 14 MB for n = 100) and gcc's time and memory grow faster, hence
``--cflags`` (default ``-O0``, write ``--cflags=-O1``; measured here: n = 100 at ``-O1`` ran > 15 min
and > 8 GB before we stopped it, at ``-O0`` about 70 s and 3 GB).

Usage::

    python benchmarks/bench_scale.py [--sizes 10,100,1000,10000] [--graph ring-lattice]
        [--t-final 0.05] [--t-final-at 10000=0.005] [--backend native] [--python-sizes 10,100]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

_REFERENCE_N = 100
_GOAL_RATIO = 2.0


# --------------------------------------------------------------------------
# Child: one measured run, printed as one JSON line
# --------------------------------------------------------------------------
def _scenario(args):
    from etdac.model.generate import GraphKind, generate_scenario
    from etdac.model.scenario import scenario_from_dict
    data = generate_scenario(args.child, graph=GraphKind(args.graph), degree=args.degree, seed=args.seed,
                             t_final=args.t_final)
    return scenario_from_dict(data)


def _settings(backend: str):
    from etdac.integrators.settings import Backend, Record, Recording, SolverSettings
    return SolverSettings(backend=Backend(backend), recording=Recording(Record.EVENTS))


def _run_global(args, out: dict) -> object:
    from etdac.integrators.compiled import compile_system
    from etdac.integrators.hybrid import Backend, resolve_backend, simulate
    from etdac.model.closed_loop import build_closed_loop
    t0 = time.perf_counter()
    sc = _scenario(args)
    t1 = time.perf_counter()
    cl = build_closed_loop(sc)
    settings = _settings(args.backend)
    cs = compile_system(cl.system, settings.tableau, settings.events.n_samples)
    t2 = time.perf_counter()
    if resolve_backend(settings.backend) is Backend.NATIVE:
        from etdac.integrators.native import native_model
        native_model(cs)  # generate C and compile (or load from the cache)
    t3 = time.perf_counter()
    out.update(edges=len(sc.edges), t_scenario=t1 - t0, t_model=t2 - t1, t_native=t3 - t2, build=t3 - t0)
    if args.build_only:
        return None
    w0 = time.perf_counter()
    sol = simulate(cl.system, settings)
    out["wall_outer"] = time.perf_counter() - w0
    return sol


def _run_async(args, out: dict) -> object:
    from etdac.integrators.async_dac import simulate_async
    t0 = time.perf_counter()
    sc = _scenario(args)
    t1 = time.perf_counter()
    out.update(edges=len(sc.edges), t_scenario=t1 - t0)
    sol = simulate_async(sc, _settings("native"))
    total = time.perf_counter() - t1
    # simulate_async builds its arrays (and, cold, its C kernel) inside the call
    out.update(build=out["t_scenario"] + total - sol.stats.wall_time, wall_outer=total)
    return sol


def child_main(args) -> None:
    out: dict = {"n": args.child, "method": args.method}
    sol = (_run_async if args.method == "async" else _run_global)(args, out)
    if sol is not None:
        out.update(jumps=len(sol.jumps), broadcasts=sum(len(j.guards) for j in sol.jumps),
                   steps=int(sol.stats.steps), wall=float(sol.stats.wall_time),
                   termination=sol.termination.value, t_end=float(sol.t_end))
    out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["cc_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print("RESULT " + json.dumps(out), flush=True)


# --------------------------------------------------------------------------
# Parent: schedule sizes, extrapolate, print the table
# --------------------------------------------------------------------------
@dataclass
class Row:
    """One (method, n) line of the table."""

    method: str
    n: int
    t_final: float
    cold: dict | None = None
    warm: dict | None = None
    skipped: str | None = None
    notes: list = field(default_factory=list)

    @property
    def per_event(self) -> float | None:
        c = self.cold
        if not c or "wall" not in c or not c.get("broadcasts"):
            return None
        return c["wall"] / c["broadcasts"]


def _spawn(args, method: str, backend: str, n: int, t_final: float, cache: str, build_only: bool,
           limit: float) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--child", str(n), "--method", method,
           "--backend", backend, "--graph", args.graph, "--degree", str(args.degree), "--seed", str(args.seed),
           "--t-final", repr(t_final)] + (["--build-only"] if build_only else [])
    env = dict(os.environ, ETDAC_CACHE=cache)
    if args.cflags:
        env["ETDAC_CFLAGS"] = args.cflags
    t0 = time.perf_counter()
    # a new session, so that a timeout also ends the compiler the child started
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=limit)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"error": f"timed out after {limit:.0f} s", "elapsed": time.perf_counter() - t0}
    for line in stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    tail = (stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": f"exit {proc.returncode}: {tail[:200]}"}


def _power_law(points: list[tuple[int, float]], n: int, exponent: float) -> float:
    """Extrapolate ``y(n)`` through the last two points (or one point and ``exponent``)."""
    if len(points) >= 2:
        (n1, y1), (n2, y2) = points[-2], points[-1]
        if y1 > 0 and y2 > 0 and n2 != n1:
            exponent = max(math.log(y2 / y1) / math.log(n2 / n1), 1.0)
    n0, y0 = points[-1]
    return y0 * (n / n0) ** exponent


@dataclass
class Method:
    """A method column: name, child arguments and what it has measured so far."""

    name: str
    kind: str
    backend: str
    sizes: list
    run_exponent: float
    builds: list = field(default_factory=list)
    runs: list = field(default_factory=list)  # (n, wall / t_final)


def _predict(m: Method, n: int, t_final: float, args) -> str | None:
    """Why size ``n`` would be skipped, or None."""
    if len(m.builds) >= 2:
        build = _power_law(m.builds, n, 1.0)
        if build > args.max_build:
            return f"skipped: build would take ~{build / 60:.0f} min by extrapolation (limit {args.max_build:g} s)"
    if m.runs:
        run = _power_law(m.runs, n, m.run_exponent) * t_final
        if run > args.max_run:
            return (f"skipped: simulating {t_final:g} s would take ~{run / 60:.0f} min by extrapolation "
                    f"(limit {args.max_run:g} s; lower --t-final-at {n}=...)")
    return None


def _measure(m: Method, n: int, t_final: float, args) -> Row:
    row = Row(m.name, n, t_final)
    row.skipped = _predict(m, n, t_final, args)
    if row.skipped:
        return row
    cache = tempfile.mkdtemp(prefix="etdac-bench-cache-")
    try:
        row.cold = _spawn(args, m.kind, m.backend, n, t_final, cache, False, args.max_build + args.max_run)
        if "error" in row.cold:
            row.skipped = f"failed: {row.cold['error']}"
            if "elapsed" in row.cold:  # a lower bound is still evidence for the next size
                m.builds.append((n, row.cold["elapsed"]))
            return row
        row.warm = _spawn(args, m.kind, m.backend, n, t_final, cache, m.kind == "global", args.max_build)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    m.builds.append((n, row.cold["build"]))
    if row.cold.get("broadcasts"):
        m.runs.append((n, row.cold["wall"] / t_final))
    return row


def _fmt(v, spec: str, missing: str = "-") -> str:
    return missing if v is None else format(v, spec)


def _table(rows: list[Row]) -> str:
    head = (f"{'method':<15} {'n':>6} {'edges':>6} {'T [s]':>7} {'jumps':>7} {'bcasts':>7} {'steps':>8} "
            f"{'cold [s]':>9} {'warm [s]':>9} {'wall [s]':>9} {'per event':>10} {'ratio':>6} "
            f"{'peak MB':>8} {'child MB':>8}  goal")
    lines = [head, "-" * len(head)]
    ref = {r.method: r.per_event for r in rows if r.n == _REFERENCE_N and r.per_event}
    for r in rows:
        if r.skipped:
            lines.append(f"{r.method:<15} {r.n:>6} {'':>6} {r.t_final:>7g}  {r.skipped}")
            continue
        c, w = r.cold, r.warm or {}
        pe = r.per_event
        ratio = pe / ref[r.method] if pe and r.method in ref else None
        goal = "-" if ratio is None else ("ok" if ratio <= _GOAL_RATIO else "FAIL")
        term = "" if c.get("termination") == "reached t_final" else f"  ({c.get('termination')})"
        lines.append(
            f"{r.method:<15} {r.n:>6} {c['edges']:>6} {r.t_final:>7g} {c.get('jumps', 0):>7} "
            f"{c.get('broadcasts', 0):>7} {c.get('steps', 0):>8} {c['build']:>9.2f} "
            f"{_fmt(w.get('build'), '9.2f', '-'):>9} {c.get('wall', 0):>9.3f} "
            f"{_fmt(pe and pe * 1e6, '8.1f'):>8}us {_fmt(ratio, '6.2f'):>6} {c['peak_mb']:>8.0f} "
            f"{c['cc_mb']:>8.0f}  {goal}{term}")
    return "\n".join(lines)


def _methods(args) -> list[Method]:
    methods = [Method(f"global/{args.backend}", "global", args.backend, args.sizes, 2.0)]
    if args.backend != "python" and args.python_sizes:
        methods.append(Method("global/python", "global", "python", args.python_sizes, 2.0))
    try:
        import etdac.integrators.async_dac as async_dac
        if hasattr(async_dac, "simulate_async"):
            methods.append(Method("async", "async", "native", args.sizes, 1.0))
        else:
            print("async: etdac.integrators.async_dac has no simulate_async; column unavailable")
    except ImportError as err:
        print(f"async: unavailable (import etdac.integrators.async_dac failed: {err})")
    return methods


def _csv_ints(text: str) -> list[int]:
    return sorted({int(v) for v in text.split(",") if v.strip()})


def _t_final_at(items: list[str]) -> dict[int, float]:
    out = {}
    for item in items:
        n, _, t = item.partition("=")
        out[int(n)] = float(t)
    return out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=_csv_ints, default=[10, 100, 1000, 10000], help="comma-separated n")
    ap.add_argument("--graph", choices=("ring-lattice", "random-geometric"), default="ring-lattice")
    ap.add_argument("--degree", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-final", type=float, default=0.05, help="horizon [s] (default 0.05)")
    ap.add_argument("--t-final-at", action="append", default=[], metavar="N=T",
                    help="horizon for one size, e.g. 10000=0.005 (repeatable)")
    ap.add_argument("--backend", choices=("native", "python", "auto"), default="native",
                    help="event loop of the global integrator (default native)")
    ap.add_argument("--python-sizes", type=_csv_ints, default=[10, 100],
                    help="sizes also run with the Python loop (default 10,100; empty to skip)")
    ap.add_argument("--no-async", action="store_true", help="skip the async column")
    ap.add_argument("--cflags", default="-O0", help="ETDAC_CFLAGS for the global native model (default -O0)")
    ap.add_argument("--max-build", type=float, default=600.0, help="start-up budget per run [s]")
    ap.add_argument("--max-run", type=float, default=600.0, help="simulate budget per run [s]")
    ap.add_argument("--json", metavar="FILE", help="also write the raw measurements as JSON")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--method", default="global", help=argparse.SUPPRESS)
    ap.add_argument("--build-only", action="store_true", help=argparse.SUPPRESS)
    return ap


def main() -> None:
    args = _parser().parse_args()
    if args.child is not None:
        child_main(args)
        return
    horizons = _t_final_at(args.t_final_at)
    methods = [m for m in _methods(args) if not (args.no_async and m.kind == "async")]
    print(f"graph {args.graph}, degree {args.degree}, seed {args.seed}, cflags {args.cflags!r}; "
          f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs", flush=True)
    rows = []
    for m in methods:
        for n in m.sizes:
            row = _measure(m, n, horizons.get(n, args.t_final), args)
            rows.append(row)
            print(f"  measured {m.name} n={n}: {row.skipped or 'done'}", file=sys.stderr, flush=True)
    print(_table(rows))
    _goal_summary(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump([r.__dict__ for r in rows], fh, indent=1)


def _goal_summary(rows: list[Row]) -> None:
    """One line per method: is the time per event within 2x of n = 100 at every measured size?"""
    for name in dict.fromkeys(r.method for r in rows):
        mine = [r for r in rows if r.method == name]
        ref = next((r.per_event for r in mine if r.n == _REFERENCE_N and r.per_event), None)
        if ref is None:
            print(f"goal 2 [{name}]: no n = {_REFERENCE_N} measurement, no verdict")
            continue
        ratios = {r.n: r.per_event / ref for r in mine if r.per_event}
        missing = [r.n for r in mine if r.skipped]
        worst = max(ratios.values())
        verdict = "met" if worst <= _GOAL_RATIO and not missing else "NOT met"
        extra = f"; not measured: n = {', '.join(map(str, missing))}" if missing else ""
        print(f"goal 2 [{name}]: time per event within {_GOAL_RATIO:g}x of n = {_REFERENCE_N}: {verdict} "
              f"for n = {', '.join(map(str, sorted(ratios)))} (worst ratio {worst:.2f}{extra})")


if __name__ == "__main__":
    main()
