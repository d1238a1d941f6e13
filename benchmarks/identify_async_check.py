"""Does the asynchronous kernel give the compiled loop's Table 2, statistically?  (etdac identify runs on it.)

Event times are chaotic after ~0.4 s (two loops with different step
sequences, both to rtol 1e-12, part there), so totals, min and low are
compared as distributions over seeds: per graph and agent, the mean over
``S`` seeds of each loop and the standard error of their difference.  The
compiled loop's low_i is the verifier's (Gauss-Lobatto sups); the async
one's is etdac.identify.table2's (jump states and a 1e-3 s grid).

    python benchmarks/identify_async_check.py [SEEDS]
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from etdac.identify.table2 import table2_from_events
from etdac.integrators.settings import Backend, Record, SolverSettings
from etdac.model.scenario import scenario_from_dict
from etdac.run import run_scenario
from etdac.verification import verify

ROOT = Path(__file__).resolve().parents[1]
CROSS = [[2, 7], [4, 5]]
GRAPHS = {
    "rings": ([[1, 2], [2, 3], [3, 4], [1, 4]], [[5, 6], [6, 7], [7, 8], [5, 8]]),
    "complete": ([[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]], [[5, 6], [5, 7], [5, 8], [6, 7], [6, 8], [7, 8]]),
    "paths": ([[1, 2], [2, 3], [3, 4]], [[5, 6], [6, 7], [7, 8]]),
    "stars": ([[1, 2], [1, 3], [1, 4]], [[5, 6], [5, 7], [5, 8]]),
}


def scenario(graph, seed):
    d = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
    a, b = GRAPHS[graph]
    d["topology"] = [{"from": 0.0, "edges": a + b + CROSS}, {"from": 6.0, "edges": a + b}]
    d["seed"] = seed
    return scenario_from_dict(d)


def main(seeds: int) -> dict:
    s = SolverSettings()
    out = {}
    for g in GRAPHS:
        res = {"async": [], "native": []}
        wall = {"async": 0.0, "native": 0.0}
        for seed in range(seeds):
            sc = scenario(g, seed)
            w = time.perf_counter()
            a = run_scenario(sc, dataclasses.replace(s, backend=Backend.ASYNC).with_recording(Record.EVENTS, sample_dt=1e-3))
            wall["async"] += time.perf_counter() - w
            t = table2_from_events(a.solution, sc)
            res["async"].append([list(t.total), list(t.min), list(t.low)])
            w = time.perf_counter()
            r = run_scenario(sc, dataclasses.replace(s, backend=Backend.NATIVE).with_recording(Record.DENSE))
            rep = verify(r.solution, r.closed_loop)
            wall["native"] += time.perf_counter() - w
            res["native"].append([[x.total for x in rep.table2], [x.min for x in rep.table2],
                                  [x.low for x in rep.table2]])
        A, N = np.array(res["async"], dtype=float), np.array(res["native"], dtype=float)  # seeds x 3 x agents
        diff = A.mean(0) - N.mean(0)
        se = np.sqrt(A.var(0, ddof=1) / seeds + N.var(0, ddof=1) / seeds)
        z = np.where(se > 0, diff / np.where(se > 0, se, 1), np.where(diff == 0, 0.0, np.inf))
        rel = diff / N.mean(0)
        out[g] = {"mean_async": A.mean(0).tolist(), "mean_native": N.mean(0).tolist(),
                  "z": z.tolist(), "rel": rel.tolist(), "wall_s": wall,
                  "max_abs_z": {row: float(np.abs(z[k]).max()) for k, row in enumerate(("total", "min", "low"))},
                  "max_abs_rel": {row: float(np.abs(rel[k]).max()) for k, row in enumerate(("total", "min", "low"))}}
        print(g, json.dumps({"max|z|": out[g]["max_abs_z"], "max|rel|": out[g]["max_abs_rel"], "wall_s": wall}),
              flush=True)
    return out


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    result = main(n)
    Path("/tmp/h17_async_check.json").write_text(json.dumps(result, indent=1))
