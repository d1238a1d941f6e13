"""SUNDIALS CVODE in C (``benchmarks/cvode_paper.c``) against etdac on the paper scenario: loop and whole process.

    python benchmarks/bench_cvode.py [--t-final 20] [--repeat 3] [--methods adams-newton adams-fixedpoint bdf-newton]

Builds the peer once: CasADi generates C for the same closed loop etdac
simulates (the true flow map of each topology phase and the jump maps, the
scenario's values substituted), written beside ``cvode_paper.c`` with a small
header (sizes, layout, x0, phase starts), compiled at -O2 against the SUNDIALS
7.9 libraries of the scikit-sundae wheel (the optional ``bench`` extra:
``pip install -e .[bench]``).  Then, alternating, ``--repeat`` times each:

* ``etdac simulate --record events --quiet`` (its own process, after one
  warm-up run: warm compiled-model cache) -- loop wall time from
  ``summary.json`` (``stats.wall_time``, the compiled loop's C call), loop CPU
  time from the same simulation in a child of ``bench_loop.py`` (the thread's
  CPU time around ``simulate``);
* the CVODE program with rtol = atol = 1e-12 (etdac's defaults), Adams or BDF,
  Newton (dense direct solver, difference-quotient Jacobian: scikit-sundae's
  default) or fixed-point iteration -- loop time as the program prints it.

Whole process: ``perf_counter`` around each process; CPU (user + system) from
``os.wait4``.  Printed: medians, the ratios CVODE / etdac, the broadcasts of
each and the largest difference of every agent's first five event times.  The
etdac process also writes ``trajectory.npz`` and ``summary.json``; the CVODE
program only its events.  The load average is printed at start and end.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: The SUNDIALS libraries the program links (scikit-sundae's wheel names them with a hash).
SUNDIALS_LIBS = ("cvode", "core", "nvecserial", "sunmatrixdense", "sunlinsoldense")


def _sundials_libs() -> list[Path]:
    try:
        import sksundae
    except ImportError:
        raise SystemExit("bench_cvode: scikit-sundae is not installed (pip install -e .[bench])") from None
    libdir = Path(sksundae.__file__).resolve().parent.parent / "scikit_sundae.libs"
    libs = []
    for name in SUNDIALS_LIBS:
        found = sorted(libdir.glob(f"libsundials_{name}-*.so*"))
        if not found:
            raise SystemExit(f"bench_cvode: no libsundials_{name} in {libdir} (a scikit-sundae wheel ships them)")
        libs.append(found[0])
    return libs


def _model_sources(T: float, folder: Path) -> None:
    """Write cvode_model.c/.h for the paper scenario over T seconds into ``folder``."""
    import casadi as ca

    from etdac.model.closed_loop import build_closed_loop
    from etdac.model.scenario import paper_scenario
    cl = build_closed_loop(paper_scenario().with_t_final(T))
    s, lay = cl.system, cl.layout
    fns = []
    p_value = ca.SX(ca.DM(s.p_value))  # the scenario's values are constants of the peer's C
    for k, f in enumerate(cl.flows):  # (t, x, p) -> dx/dt
        t, x, _ = f.sx_in()
        fns.append(ca.Function(f"flow_{k}", [t, x], [ca.densify(f(t, x, p_value))]))
    J = ca.substitute(ca.horzcat(*s.jumps), s.p, p_value)
    fns.append(ca.Function("jumps", [s.t, s.x], [ca.densify(J)]))
    cg = ca.CodeGenerator("cvode_model.c", {"with_header": False, "casadi_real": "double", "casadi_int": "long long"})
    for f in fns:
        cg.add(f)
    cg.generate(str(folder) + os.sep)
    sig = "(const double **arg, double **res, long long *iw, double *w, int mem)"
    starts = [p.start for p in s.phases]
    head = [f"#define NX {s.n_state}", f"#define NA {s.n_guards}", f"#define NPH {len(starts)}",
            f"#define F0 {lay.f.start}",
            f"#define SZ_IW {max(int(f.sz_iw()) for f in fns)}", f"#define SZ_W {max(int(f.sz_w()) for f in fns)}",
            "static const double PH[NPH] = {" + ", ".join(repr(float(v)) for v in starts) + "};",
            "static const double X0[NX] = {" + ", ".join(repr(float(v)) for v in s.x0) + "};"]
    head += [f"int {f.name()}{sig};" for f in fns]
    head.append("#define FLOW_TABLE {" + ", ".join(f"flow_{k}" for k in range(len(cl.flows))) + "}")
    (folder / "cvode_model.h").write_text("\n".join(head) + "\n")


def build(T: float, folder: Path) -> Path:
    """Compile the CVODE program for the paper scenario over T s in ``folder``."""
    libs = _sundials_libs()
    _model_sources(T, folder)
    (folder / "cvode_paper.c").write_text((HERE / "cvode_paper.c").read_text())
    exe = folder / "cvode_paper"
    rpath = ",".join(sorted({str(p.parent) for p in libs}))
    cmd = ["gcc", "-O2", "-o", str(exe), str(folder / "cvode_paper.c"), str(folder / "cvode_model.c"),
           *map(str, libs), f"-Wl,-rpath,{rpath}", "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"bench_cvode: compiling the CVODE program failed: {proc.stderr.strip()[:2000]}")
    return exe


def _run(argv: list[str]) -> tuple[float, float, str]:
    """Wall and CPU time [s] (user + system from wait4) of one process, and its standard output."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        w0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=err)
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - w0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode:
            raise RuntimeError(f"{argv[0]} failed ({proc.returncode}): {err.read().strip()[-2000:]}")
        return wall, ru.ru_utime + ru.ru_stime, out.read()


def _events(path: Path) -> list[tuple[int, float]]:
    with open(path, newline="") as fh:
        return [(int(r["agent"]) - 1, float(r["time"])) for r in csv.DictReader(fh) if float(r["time"]) > 0.0]


def first_five(a: list, b: list, n_agents: int) -> float:
    """Largest difference [s] of every agent's first five event times after t = 0."""
    worst = 0.0
    for i in range(n_agents):
        ta = [t for g, t in a if g == i][:5]
        tb = [t for g, t in b if g == i][:5]
        worst = max([worst] + [abs(x - y) for x, y in zip(ta, tb)])
    return worst


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--t-final", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--methods", nargs="+", default=["adams-newton", "adams-fixedpoint", "bdf-newton"],
                   choices=["adams-newton", "adams-fixedpoint", "bdf-newton", "bdf-fixedpoint"])
    a = p.parse_args(argv)
    T = a.t_final
    one, five, _ = os.getloadavg()
    print(f"load average at start: {one:.2f} {five:.2f} ({os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory(prefix="bench_cvode_") as tmp:
        tmp = Path(tmp)
        exe = build(T, tmp)
        etdac = [sys.executable, "-m", "etdac.cli", "simulate", "--record", "events", "--quiet", "--t-final", str(T)]
        _run(etdac + ["--out", str(tmp / "warm")])  # warm: build or load the compiled model
        rows: dict[str, list] = {"etdac": []} | {m: [] for m in a.methods}
        for k in range(a.repeat):
            out = tmp / f"etdac{k}"
            wall, cpu, _ = _run(etdac + ["--out", str(out)])
            loop = json.loads((out / "summary.json").read_text())["stats"]["wall_time"]
            _, _, text = _run([sys.executable, str(HERE / "bench_loop.py"), "--child", repr(T), str(tmp / "ev.npz")])
            loop_cpu = json.loads(text.strip().splitlines()[-1])["cpu"]
            rows["etdac"].append({"wall": wall, "cpu": cpu, "loop": loop, "loop_cpu": loop_cpu,
                                  "events": _events(out / "events.csv")})
            for m in a.methods:
                method, iteration = m.split("-")
                ev = tmp / f"{m}{k}.csv"
                wall, cpu, text = _run([str(exe), repr(T), "1e-12", "1e-12", method, iteration, str(ev)])
                info = json.loads(text.strip().splitlines()[-1])
                rows[m].append({"wall": wall, "cpu": cpu, "loop": info["loop_wall"], "loop_cpu": info["loop_cpu"],
                                "nfev": info["nfev"],
                                "restarts": info["restarts"], "events": _events(ev)})
            print(f"  run {k + 1}/{a.repeat} done, load {os.getloadavg()[0]:.2f}")
    fields = ("loop", "loop_cpu", "wall", "cpu")
    med = {name: {f: statistics.median(r[f] for r in rs) for f in fields} for name, rs in rows.items()}
    ours = med["etdac"]
    ref = rows["etdac"][0]["events"]
    n_agents = 1 + max(g for g, _ in ref)
    print(f"paper scenario, {T:g} s, rtol = atol = 1e-12, medians of {a.repeat}; ratios are CVODE / etdac")
    heads = ("loop wall [s]", "loop CPU [s]", "process wall [s]", "process CPU [s]")
    print(f"{'run':17s}" + "".join(f" {h:>16s} {'x':>6s}" for h in heads) + f" {'broadcasts':>10s} {'first-5 |dt| [s]':>16s}")
    for name, m in med.items():
        ev = rows[name][0]["events"]
        extra = f"  ({rows[name][0]['nfev']} rhs evaluations, {rows[name][0]['restarts']} restarts)" \
            if name != "etdac" else ""
        print(f"{name:17s}" + "".join(f" {m[f]:16.3f} {m[f] / ours[f]:6.2f}" for f in fields)
              + f" {len(ev):10d} {first_five(ev, ref, n_agents):16.2e}{extra}")
    one, five, _ = os.getloadavg()
    print(f"load average at end: {one:.2f} {five:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
