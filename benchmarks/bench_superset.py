"""The graph as run-time data: per-step cost of the all-pairs superset against the exact graph.

    python benchmarks/bench_superset.py [--t-final 20] [--repeat 5] [--no-build]

Both runs are the paper scenario's graph (rings 1-2-3-4-1, 5-6-7-8-5 plus the
links 2-7 and 4-5 before 6 s) with the same gains and initial values: once
with ``[graph] superset = "all-pairs"`` (28 edges, 136 states, the phases'
``a_ij`` in ``p``) and once as its own structure (``Scenario.without_superset``:
10 edges, 64 states).  Each runs through the compiled loop (DP5, rtol = atol =
1e-12, the event log and the 1 ms grid samples: what ``etdac simulate --record
events`` runs), alternately, ``--repeat`` times, in this one process, so a
change of machine load hits both.

Printed per backend run: steps, the CPU time of the simulating thread per
step (``time.thread_time``; on a loaded machine the loop's wall time also
counts the time the thread waited for a core) and the loop's wall time per
step; then the ratio of the medians, superset / exact, which issue 17 asks to
stay within 2x, the ratio within each pair of adjacent runs, and the number of
operations of the generated step Function (independent of the load).  Unless ``--no-build``, also the cost of a *new* graph: the
per-graph build in an empty cache (code generation and the C compiler) against
``with_edges`` on the superset's already compiled library.  The load average is
printed at start and end: report it with the numbers.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

from etdac.integrators.compiled import compile_system
from etdac.integrators.hybrid import Backend, Record, SolverSettings, simulate
from etdac.integrators.settings import Recording
from etdac.model.closed_loop import build_closed_loop
from etdac.model.scenario import paper_scenario_data, scenario_from_dict

#: The ratio issue 17 allows (superset per-step cost / exact graph's).
LIMIT = 2.0


def scenarios(t_final: float):
    data = paper_scenario_data()
    data["graph"] = {"superset": "all-pairs"}
    superset = scenario_from_dict(data, source="bench").with_t_final(t_final)
    return superset, superset.without_superset()


def measure(system, settings) -> dict:
    c0 = time.thread_time()
    sol = simulate(system, settings)
    cpu = time.thread_time() - c0
    n = sol.stats.steps
    return {"steps": n, "jumps": sol.stats.jumps, "cpu_us": 1e6 * cpu / n, "wall_us": 1e6 * sol.stats.wall_time / n}


def new_graph_cost(superset, settings) -> dict:
    """Seconds from a new graph to its finished run: per-graph build in an empty cache, and on the superset."""
    complete = [(i, j) for g in (range(4), range(4, 8)) for i in g for j in g if i < j]
    phases = [complete + [(1, 6), (3, 4)], complete]
    out = {}
    w0 = time.perf_counter()
    simulate(build_closed_loop(superset.with_edges(phases)).system, settings)
    out["superset_s"] = time.perf_counter() - w0
    old = os.environ.get("ETDAC_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.chmod(tmp, 0o700)
        os.environ["ETDAC_CACHE"] = tmp
        try:
            w0 = time.perf_counter()
            simulate(build_closed_loop(superset.with_edges(phases).without_superset()).system, settings)
            out["per_graph_s"] = time.perf_counter() - w0
        finally:
            if old is None:
                os.environ.pop("ETDAC_CACHE")
            else:
                os.environ["ETDAC_CACHE"] = old
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--t-final", type=float, default=20.0, help="horizon [s] (default 20)")
    ap.add_argument("--repeat", type=int, default=5, help="runs of each, alternating (default 5)")
    ap.add_argument("--no-build", action="store_true", help="skip the new-graph build cost")
    args = ap.parse_args()
    print(f"load average at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    settings = SolverSettings(backend=Backend.NATIVE, recording=Recording(Record.EVENTS, sample_dt=1e-3))
    superset, exact = scenarios(args.t_final)
    systems = {"exact": build_closed_loop(exact).system, "superset": build_closed_loop(superset).system}
    print(f"states: exact {systems['exact'].n_state}, superset {systems['superset'].n_state}; "
          f"horizon {args.t_final:g} s")
    for name, system in systems.items():   # build or load, outside the timing
        simulate(system, settings)
    rows = {name: [] for name in systems}
    for rep in range(args.repeat):
        for name, system in systems.items():
            r = measure(system, settings)
            rows[name].append(r)
            print(f"  {name:9s} run {rep + 1}: {r['steps']} steps, {r['jumps']} jumps, "
                  f"CPU {r['cpu_us']:.2f} us/step, loop wall {r['wall_us']:.2f} us/step")
    med = {name: {k: statistics.median(r[k] for r in rs) for k in ("cpu_us", "wall_us")} for name, rs in rows.items()}
    for key, what in (("cpu_us", "CPU"), ("wall_us", "loop wall")):
        ratio = med["superset"][key] / med["exact"][key]
        print(f"median {what} per step: exact {med['exact'][key]:.2f} us, superset {med['superset'][key]:.2f} us, "
              f"ratio {ratio:.2f}x ({'within' if ratio <= LIMIT else 'ABOVE'} {LIMIT:g}x)")
    paired = [s["cpu_us"] / e["cpu_us"] for s, e in zip(rows["superset"], rows["exact"])]
    print(f"CPU ratio of each run pair (adjacent in time): median {statistics.median(paired):.2f}x, "
          f"range {min(paired):.2f}-{max(paired):.2f}x")
    spread = np.ptp([r["cpu_us"] for r in rows["superset"]]) / med["superset"]["cpu_us"]
    print(f"spread of the superset's CPU per step over runs: {100 * spread:.0f} %")
    ops = {name: compile_system(system, settings.tableau).steps[0].n_instructions() for name, system in systems.items()}
    print(f"operations of one step (phase 1, load-independent): exact {ops['exact']}, superset {ops['superset']}, "
          f"ratio {ops['superset'] / ops['exact']:.2f}x")
    if not args.no_build:
        cost = new_graph_cost(superset, settings)
        print(f"a new graph to its finished run: per-graph build {cost['per_graph_s']:.1f} s (empty cache: code "
              f"generation and C compiler), superset {cost['superset_s']:.2f} s (no compiler)")
    print(f"load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
