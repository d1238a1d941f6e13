"""Paper scenario: our simulator against the baselines, side by side in one process.

Runs, on the paper's Section IV scenario over ``--t-final`` seconds:

* ours: ``etdac.integrators.hybrid.simulate`` at rtol = atol = 1e-12, compiled
  loop (native) with DP5 (keeping the event log only, as the baselines do, and
  keeping every step's dense output) and DOP853, and the Python loop; the
  native rows are warm (the compiled model is built and cached first, cold
  build time printed separately) and the best of three;
* scipy: ``solve_ivp(DOP853)`` restarted at each event, same tolerances;
* cvode: SUNDIALS CVODE (Adams) with root finding on the guards, restarted at
  each event, same NumPy model and tolerances (scikit-sundae, the optional
  ``bench`` extra: ``pip install -e .[bench]``; skipped with a message when
  missing);
* euler: forward Euler, dt = 1e-4 s, trigger checked at samples (the paper's method);
* reference: scipy at rtol = atol = 1e-13 (the tight-tolerance reference).

Prints wall times, the ratios, and for each run the agreement of its event
sequence with the reference: the length of the identical prefix (same agents
in the same order), the largest event-time difference on it, and the first
time a difference exceeds 1e-8 s.  The closed loop amplifies event-time
perturbations (docs/simulator.md, "Sensitivity of event times"), so agreement is
reported as a function of time rather than as one number.

Usage::

    python benchmarks/bench_paper.py [--t-final 2] [--skip-reference]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from etdac.integrators.baselines import cvode_event_restart, euler_fixed_step, scipy_event_restart
from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
from etdac.integrators.settings import Recording, StepControl
from etdac.integrators.tableau import DOP853, DP5
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario


def _sequence(jumps) -> list[tuple[float, tuple[int, ...]]]:
    return [(float(t), tuple(int(a) for a in ag)) for t, ag in jumps]


def agreement(run: list, ref: list) -> dict:
    """Identical prefix, largest time difference on it, first time above 1e-8 s."""
    n = 0
    diffs = []
    for (ta, aa), (tb, ab) in zip(run, ref):
        if aa != ab:
            break
        n += 1
        diffs.append(abs(ta - tb))
    d = np.array(diffs)
    over = np.nonzero(d > 1e-8)[0]
    return {
        "prefix": n, "events_run": len(run), "events_ref": len(ref),
        "max_dt": float(d.max()) if d.size else float("nan"),
        "max_dt_below_1e-8_until": float(run[over[0]][0]) if over.size else float(run[n - 1][0]) if n else 0.0,
    }


def first_events(run: list, ref: list, n_agents: int, k: int = 5) -> float:
    """Largest difference of each agent's first ``k`` event times (robust to reordering)."""
    worst = 0.0
    for i in range(n_agents):
        a = [t for t, ag in run if i in ag][:k]
        b = [t for t, ag in ref if i in ag][:k]
        m = min(len(a), len(b))
        if m:
            worst = max(worst, float(np.max(np.abs(np.array(a[:m]) - np.array(b[:m])))))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--t-final", type=float, default=2.0)
    ap.add_argument("--skip-reference", action="store_true", help="skip the rtol=1e-13 scipy reference")
    ap.add_argument("--skip-scipy", action="store_true", help="skip the rtol=1e-12 scipy baseline")
    ap.add_argument("--skip-python", action="store_true", help="skip our Python loop")
    ap.add_argument("--skip-cvode", action="store_true", help="skip the SUNDIALS CVODE baseline")
    args = ap.parse_args()
    sc = paper_scenario().with_t_final(args.t_final)

    cl = build_closed_loop(sc)
    runs = {}
    # "events" keeps what the baselines keep (the event log and the final
    # state): the like-for-like row the ratios use; "dense" also keeps every
    # step's dense output, as `etdac simulate` does for verification.
    for name, tab, rec in (("ours-DP5", DP5, Record.EVENTS), ("ours-DP5-dense", DP5, Record.DENSE),
                           ("ours-DOP853", DOP853, Record.DENSE)):
        st = SolverSettings(tableau=tab, backend=Backend.NATIVE, steps=StepControl(rtol=1e-12, atol=1e-12),
                            recording=Recording(rec))
        w0 = time.perf_counter()
        simulate(cl.system, st)  # build (or load) the compiled model
        cold = time.perf_counter() - w0
        walls = []
        for _ in range(3):  # best of three: the runs take tenths of a second
            w0 = time.perf_counter()
            sol = simulate(cl.system, st)
            walls.append(time.perf_counter() - w0)
        runs[name] = (min(walls), _sequence((r.t, r.guards) for r in sol.jumps))
        print(f"{name}: first call (build or load of the compiled model + run) {cold:.2f} s")
    if not args.skip_python:
        w0 = time.perf_counter()
        py = simulate(cl.system, SolverSettings(backend=Backend.PYTHON, steps=StepControl(rtol=1e-12, atol=1e-12)))
        runs["ours-python"] = (time.perf_counter() - w0, _sequence((r.t, r.guards) for r in py.jumps))
    ours_wall = runs["ours-DP5"][0]
    if not args.skip_scipy:
        b = scipy_event_restart(sc, rtol=1e-12, atol=1e-12)
        runs["scipy"] = (b.wall_time, _sequence(b.jumps))
    if not args.skip_cvode:
        try:
            import sksundae  # noqa: F401
        except ImportError:
            print("cvode: skipped, scikit-sundae is not installed (pip install -e .[bench])")
        else:
            b = cvode_event_restart(sc, rtol=1e-12, atol=1e-12)
            runs["cvode"] = (b.wall_time, _sequence(b.jumps))
            print(f"cvode: {b.info['restarts']} restarts, {b.info['nfev']} right-hand-side evaluations")
    e = euler_fixed_step(sc, dt=1e-4)
    runs["euler"] = (e.wall_time, _sequence(e.jumps))
    ref = None
    if not args.skip_reference:
        r = scipy_event_restart(sc, rtol=1e-13, atol=1e-13)
        ref = _sequence(r.jumps)
        runs["reference"] = (r.wall_time, ref)

    print(f"paper scenario, t_final = {args.t_final:g} s; ratios are against ours-DP5 (native, warm, best of 3, "
          "event log only like the baselines; -dense rows also keep every step's dense output)")
    print(f"{'run':12s} {'wall [s]':>10s} {'x ours':>8s} {'jumps':>7s} {'prefix':>7s} {'max|dt| [s]':>12s} "
          f"{'<=1e-8 until [s]':>17s} {'first-5 |dt| [s]':>17s}")
    for name, (wall, seq) in runs.items():
        row = f"{name:12s} {wall:10.3f} {wall / ours_wall:8.2f} {len(seq):7d}"
        if ref is not None and name != "reference":
            a = agreement(seq, ref)
            row += (f" {a['prefix']:7d} {a['max_dt']:12.3e} {a['max_dt_below_1e-8_until']:17.4f}"
                    f" {first_events(seq, ref, sc.n_agents):17.3e}")
        print(row)
    for base in ("scipy", "cvode", "euler"):
        if base in runs:
            print(f"ratio {base}/ours-DP5 = {runs[base][0] / ours_wall:.1f}")


if __name__ == "__main__":
    main()
